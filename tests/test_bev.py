"""BEV renderer: geometry, channels, attention, presets, determinism, colours."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cat_gym.sensors import BEV_CHANNEL_PRESETS, BevRenderer, colorize_bev
from cat_gym.sensors.bev import bicycle_forecast
from cat_gym.sensors.bev_layout import LIGHT_VALUES
from cat_gym.sensors.bev_static import static_layers
from cat_gym.sensors.colorize import ATTENTION_RGB
from cat_gym.world.geometry import box_corners, world_to_ego
from cat_gym.world.kinematics import rollout, yaw_rate_to_steer
from cat_gym.world.state import LIGHT_GREEN, LIGHT_RED, LIGHT_YELLOW, PEDESTRIAN_RADIUS_M

from town_fixture import snapshot, straight_town

PPM = 5.0
SIZE = 192
EGO_U, EGO_V = SIZE / 2 - 0.5, SIZE - 40 - 0.5  # ego centre, pixel-centre coordinates
EGO = (50.0, -1.75, 0.0)  # eastbound inner lane, facing +x


@pytest.fixture(scope="module")
def town():
    return straight_town()


@pytest.fixture(scope="module")
def renderer(town):
    return BevRenderer(town)


def route_ahead(x0=50.0, y=-1.75, n=80):
    return np.stack([x0 + np.arange(n, dtype=np.float64), np.full(n, y)], axis=1)


def pixel_of(x, y, ego=EGO):
    """Expected (row, col) of a world point, from the documented BEV geometry."""
    ex, ey = world_to_ego(np.array([x, y]), *ego)
    return EGO_V - PPM * ex, EGO_U - PPM * ey


def extent(mask):
    rows, cols = np.nonzero(mask)
    return rows.min(), rows.max(), cols.min(), cols.max()


def centroid(mask):
    rows, cols = np.nonzero(mask)
    return rows.mean(), cols.mean()


def moving_history(n, make):
    """``n`` snapshots at 10 Hz, oldest first; ``make(t)`` builds the one at time t <= 0."""
    return [make(0.1 * (k - (n - 1))) for k in range(n)]


# -- shapes, presets, validation -------------------------------------------------------


@pytest.mark.parametrize("preset, channels", [("basic", 5), ("history", 15), ("forecast", 20), ("full", 21)])
def test_preset_shapes(town, preset, channels):
    bev_renderer = BevRenderer(town, channels=preset)
    bev = bev_renderer.render([snapshot()], route_ahead())
    assert bev_renderer.num_channels == channels
    assert bev.shape == (channels, SIZE, SIZE)
    assert bev.dtype == np.uint8


def test_presets_are_the_full_channels(town, renderer):
    history = moving_history(
        16,
        lambda t: snapshot(
            ego=(90.0 + 6.0 * t, -1.75, 0.0),
            ego_speed=6.0,
            vehicles=[(110.0 + 10.0 * t, -1.75, np.pi, 10.0), (95.0 + 8.0 * t, -5.25, 0.0, 8.0)],
            pedestrians=[(96.0, -9.0 + 1.2 * t, np.pi / 2, 1.2)],
            light_state=(LIGHT_RED if t > -0.6 else LIGHT_GREEN, LIGHT_YELLOW),
        ),
    )
    route = route_ahead(90.0)
    full = renderer.render(history, route)
    assert all(full[c].any() for c in range(21))
    for preset, indices in BEV_CHANNEL_PRESETS.items():
        part = BevRenderer(town, channels=preset).render(history, route)
        np.testing.assert_array_equal(part, full[list(indices)], err_msg=preset)


def test_rejects_bad_settings(town):
    with pytest.raises(ValueError, match="basic"):
        BevRenderer(town, channels="everything")
    with pytest.raises(ValueError):
        BevRenderer(town, pixels_per_meter=0.0)
    with pytest.raises(ValueError):
        BevRenderer(town, ego_offset_px=192)


def test_static_layers_are_shared(town):
    a, b = BevRenderer(town), BevRenderer(town, channels="basic")
    assert a._static is b._static is static_layers(town, PPM)
    other = straight_town()
    other.lane_width_m = other.lane_width_m * 0.5
    assert static_layers(other, PPM) is not a._static


def test_packed_static_codes_decode_to_the_layers(town):
    # the renderer warps one packed raster and unpacks it in the kernel
    layers = static_layers(town, PPM)
    packed = layers.packed
    np.testing.assert_array_equal((packed & 1) * 255, layers.road)
    np.testing.assert_array_equal((packed & 0xFE) | (packed >> 7), layers.lane_markings)


def test_every_output_byte_is_written(town):
    # the output is allocated uninitialised: no channel may keep what the memory held
    history = [snapshot(vehicles=[(70.0, -1.75, 0.0, 5.0)], pedestrians=[(65.0, -9.0, np.pi / 2, 1.0)])]
    for preset in BEV_CHANNEL_PRESETS:
        bev_renderer = BevRenderer(town, channels=preset)
        expected = bev_renderer.render(history, route_ahead())
        for fill in (0x00, 0xFF, 0x5A):
            junk = [np.full(expected.shape, fill, np.uint8) for _ in range(4)]
            del junk  # freed blocks of the output's size, full of `fill`, for np.empty to hand out
            np.testing.assert_array_equal(bev_renderer.render(history, route_ahead()), expected)


# -- static layers and route -------------------------------------------------------------


def test_road_under_ego_and_off_road(renderer):
    road = renderer.render([snapshot()], route_ahead())[0]
    assert (road[int(EGO_V) - 5 : int(EGO_V) + 5, int(EGO_U) - 5 : int(EGO_U) + 5] == 255).all()
    # the road spans y in [-7, 7]: 8.75 m to the left and 5.25 m to the right of the ego
    _, left = pixel_of(50.0, 7.0)
    _, right = pixel_of(50.0, -7.0)
    assert (road[:, int(left) + 2 : int(right) - 1] == 255).all()
    assert (road[:, : int(left) - 1] == 0).all() and (road[:, int(right) + 2 :] == 0).all()


def test_road_follows_ego_heading(town):
    # facing north the road (along x) runs left-right across the image
    road = BevRenderer(town).render([snapshot(ego=(50.0, -1.75, np.pi / 2))], route_ahead())[0]
    row_top, _ = pixel_of(50.0, 7.0, ego=(50.0, -1.75, np.pi / 2))
    row_bottom, _ = pixel_of(50.0, -7.0, ego=(50.0, -1.75, np.pi / 2))
    assert (road[int(row_top) + 2 : int(row_bottom) - 1, :] == 255).all()
    assert (road[: int(row_top) - 1, :] == 0).all()


def test_lane_markings(renderer):
    marks = renderer.render([snapshot()], route_ahead())[2]
    _, centre_line = pixel_of(50.0, 0.0)  # solid between the two directions
    _, lane_divider = pixel_of(50.0, -3.5)  # broken between the eastbound lanes
    solid = marks[:, int(round(centre_line)) - 1 : int(round(centre_line)) + 2].max(axis=1)
    assert (solid == 255).all()
    broken = marks[:, int(round(lane_divider)) - 1 : int(round(lane_divider)) + 2].max(axis=1)
    assert set(np.unique(broken)) == {0, 120}
    assert 0.35 < (broken == 120).mean() < 0.65  # 3 m painted every 6 m
    assert (marks[:, int(EGO_U) - 3 : int(EGO_U) + 4] == 0).all()  # nothing in the lane


def test_route_channel(renderer):
    route = renderer.render([snapshot()], route_ahead())[1]
    row, col = pixel_of(60.0, -1.75)
    assert route[int(row), int(col)] == 255
    _, col_side = pixel_of(60.0, 8.0)
    assert route[int(row), int(col_side)] == 0
    half_width_px = int(np.ceil(1.5 * PPM))
    assert (route[:, : int(EGO_U) - half_width_px - 1] == 0).all()
    assert (route[int(EGO_V) + half_width_px + 2 :, :] == 0).all()  # nothing behind the ego
    assert route[: int(EGO_V), int(EGO_U)].min() == 255  # continuous ahead


def _distance_to_polyline(points_px, rows, cols):
    best = np.full(rows.shape, np.inf)
    for a, b in zip(points_px[:-1], points_px[1:]):
        ab = b - a
        t = np.clip(((cols - a[0]) * ab[0] + (rows - a[1]) * ab[1]) / max(ab @ ab, 1e-12), 0.0, 1.0)
        best = np.minimum(best, np.hypot(cols - (a[0] + t * ab[0]), rows - (a[1] + t * ab[1])))
    return best


def test_route_follows_a_curve(renderer):
    # a U-turn of radius 8 m ahead: simplified polyline within a quarter pixel of the points
    angle = np.linspace(-np.pi / 2, np.pi / 2, 26)
    straight = np.stack([50.0 + np.arange(10.0), np.full(10, -1.75)], axis=1)
    arc = np.stack([60.0 + 8.0 * np.cos(angle), 6.25 + 8.0 * np.sin(angle)], axis=1)
    route_xy = np.concatenate([straight, arc, arc[-1] + np.stack([-np.arange(1.0, 12.0), np.zeros(11)], axis=1)])
    channel = renderer.render([snapshot()], route_xy)[1]
    ego = world_to_ego(route_xy, *EGO)
    points_px = np.stack([EGO_U - PPM * ego[:, 1], EGO_V - PPM * ego[:, 0]], axis=1)
    rows, cols = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64)
    distance = _distance_to_polyline(points_px, rows, cols)
    radius = 1.5 * PPM
    assert (channel[distance <= radius - 0.3] == 255).all()
    assert (channel[distance > radius + 0.3] == 0).all()


def test_other_geometry(town):
    bev_renderer = BevRenderer(town, size_px=96, pixels_per_meter=2.5, ego_offset_px=20, channels="basic")
    bev = bev_renderer.render([snapshot(vehicles=[(60.0, -5.25, 0.0, 0.0)])], route_ahead())
    assert bev.shape == (5, 96, 96)
    row, col = centroid(bev[2] == 255)  # channel 6 of the full BEV
    assert abs(row - (96 - 20 - 0.5 - 2.5 * 10.0)) < 0.6 and abs(col - (48 - 0.5 + 2.5 * 3.5)) < 0.6
    assert bev[0, 96 - 20, 48] == 255


# -- actors -------------------------------------------------------------------------------


def test_vehicle_ahead_in_current_channel_only(renderer):
    car = (60.0, -1.75, 0.0, 0.0)  # 10 m ahead, 4.5 x 2.0 m
    history = [snapshot() for _ in range(15)] + [snapshot(vehicles=[car])]
    bev = renderer.render(history, route_ahead())
    top, bottom, left, right = extent(bev[6] == 255)
    row, col = pixel_of(60.0, -1.75)
    assert abs(top - (row - 2.25 * PPM)) <= 1 and abs(bottom - (row + 2.25 * PPM)) <= 1
    assert abs(left - (col - 1.0 * PPM)) <= 1 and abs(right - (col + 1.0 * PPM)) <= 1
    assert not bev[3:6].any()
    # with a one-snapshot history every history frame is that snapshot
    short = renderer.render([snapshot(vehicles=[car])], route_ahead())
    for c in (3, 4, 5):
        np.testing.assert_array_equal(short[c], short[6])


def test_ego_is_not_drawn(renderer):
    bev = renderer.render([snapshot(ego_speed=5.0)] * 16, route_ahead())
    assert not bev[3:11].any() and not bev[15:].any()


def test_vehicle_history_positions(renderer):
    history = moving_history(16, lambda t: snapshot(vehicles=[(70.0 + 10.0 * t, -1.75, 0.0, 10.0)]))
    bev = renderer.render(history, route_ahead())
    for channel, t in zip((3, 4, 5, 6), (-1.5, -1.0, -0.5, 0.0)):
        row, col = pixel_of(70.0 + 10.0 * t, -1.75)
        got_row, got_col = centroid(bev[channel] == 255)
        assert abs(got_row - row) < 0.6 and abs(got_col - col) < 0.6, channel


def test_history_is_drawn_in_the_current_ego_frame(renderer):
    # the ego drove 9 m in 1.5 s past a parked car: older frames see it no differently
    history = moving_history(16, lambda t: snapshot(ego=(50.0 + 6.0 * t, -1.75, 0.0), ego_speed=6.0, vehicles=[(60.0, -5.25, 0.0, 0.0)]))
    bev = renderer.render(history, route_ahead())
    for channel in (3, 4, 5):
        np.testing.assert_array_equal(bev[channel], bev[6])


def test_pedestrian_channel(renderer):
    bev = renderer.render([snapshot(pedestrians=[(58.0, 9.0, 0.3, 1.0)])], route_ahead())
    row, col = pixel_of(58.0, 9.0)
    got_row, got_col = centroid(bev[10] == 255)
    assert abs(got_row - row) < 0.6 and abs(got_col - col) < 0.6
    top, bottom, left, right = extent(bev[10] == 255)
    half_px = max(0.8, 2 * PEDESTRIAN_RADIUS_M) * PPM
    assert bottom - top >= 2 * half_px - 1 and right - left >= 2 * half_px - 1
    assert not bev[3:7].any()


def test_overlapping_boxes_are_united(renderer):
    # boxes of 1.6 m, 0.8 m apart: one 2.4 x 1.6 m block without a hole
    pedestrians = [(58.0, 9.0, 0.0, 0.0), (58.8, 9.0, 0.0, 0.0)]
    mask = renderer.render([snapshot(pedestrians=pedestrians)], route_ahead())[10] == 255
    top, bottom, left, right = extent(mask)
    assert mask[top : bottom + 1, left : right + 1].all()
    assert bottom - top >= 2.4 * PPM - 1


def _reference_boxes(shape, boxes_xyyaw_lw, ego):
    """Pixels whose centres lie in each box, box by box, from geometry.box_corners."""
    image = np.zeros(shape, np.uint8)
    x, y, yaw, length, width = (np.asarray(v, np.float64) for v in boxes_xyyaw_lw)
    corners = world_to_ego(box_corners(x, y, yaw, length, width), *ego)
    pixels = np.stack([EGO_U - PPM * corners[..., 1], EGO_V - PPM * corners[..., 0]], axis=-1)  # (col, row)
    rows, cols = np.mgrid[0 : shape[0], 0 : shape[1]].astype(np.float64)
    for quad in pixels:
        side = []
        for a, b in zip(quad, np.roll(quad, -1, axis=0)):
            side.append((b[0] - a[0]) * (rows - a[1]) - (b[1] - a[1]) * (cols - a[0]))
        side = np.stack(side)
        image[(side >= 0).all(axis=0) | (side <= 0).all(axis=0)] = 255
    return image


def test_boxes_match_one_by_one_reference_everywhere(renderer):
    # many actors on and across the image borders, overlapping each other
    rng = np.random.default_rng(7)
    ego = (50.0, -1.75, 0.4)
    n_veh, n_ped = 60, 40
    veh = np.column_stack(
        [
            rng.uniform(20.0, 90.0, n_veh),
            rng.uniform(-30.0, 30.0, n_veh),
            rng.uniform(-np.pi, np.pi, n_veh),
            rng.uniform(0.0, 12.0, n_veh),
            rng.uniform(-0.5, 0.5, n_veh),
            rng.uniform(1.5, 12.0, n_veh),
            rng.uniform(0.6, 2.6, n_veh),
        ]
    )
    ped = np.column_stack(
        [rng.uniform(20.0, 90.0, n_ped), rng.uniform(-30.0, 30.0, n_ped), rng.uniform(-np.pi, np.pi, n_ped), rng.uniform(0.0, 2.0, n_ped)]
    )
    bev = renderer.render([snapshot(ego=ego, vehicles=veh, pedestrians=ped)], route_ahead())
    ref_veh = _reference_boxes(bev[6].shape, (veh[:, 0], veh[:, 1], veh[:, 2], veh[:, 5], veh[:, 6]), ego)
    np.testing.assert_array_equal(bev[6], ref_veh)
    side = 2 * max(0.8, 2 * PEDESTRIAN_RADIUS_M)
    ref_ped = _reference_boxes(bev[10].shape, (ped[:, 0], ped[:, 1], ped[:, 2], side, side), ego)
    np.testing.assert_array_equal(bev[10], ref_ped)
    # forecasts from highway-env's bicycle model, stepped tick by tick
    steer = yaw_rate_to_steer(veh[:, 4], veh[:, 3], veh[:, 5])
    states = rollout(veh[:, 0], veh[:, 1], veh[:, 2], veh[:, 3], steer, veh[:, 5], horizon_s=2.5, step_s=0.5)
    for k in range(5):
        ref = _reference_boxes(bev[15 + k].shape, (states[k, :, 0], states[k, :, 1], states[k, :, 2], veh[:, 5], veh[:, 6]), ego)
        np.testing.assert_array_equal(bev[15 + k], ref, err_msg=f"forecast {k}")


def test_box_on_the_image_edge_stays_in_its_channel(renderer):
    # centred on the top edge, then on the bottom edge: nothing spills into 5 or 7
    for x in (50.0 + 30.4, 50.0 - 8.0):
        history = [snapshot() for _ in range(15)] + [snapshot(vehicles=[(x, -1.75, 0.3, 0.0)])]
        bev = renderer.render(history, route_ahead())
        assert bev[6].any()
        assert not bev[3:6].any() and not bev[7:11].any()


@pytest.mark.parametrize("states, values", [((LIGHT_RED, LIGHT_YELLOW), (255, 170)), ((LIGHT_GREEN, LIGHT_RED), (80, 255))])
def test_stop_line_values(renderer, states, values):
    ego = (90.0, -1.75, 0.0)  # stop lines 10 m ahead
    bev = renderer.render([snapshot(ego=ego, light_state=states)], route_ahead(90.0))
    for lane_y, value in zip((-1.75, -5.25), values):
        row, col = pixel_of(100.0, lane_y, ego)
        assert bev[14, int(row), int(col)] == value
    assert set(np.unique(bev[14])) == {0, *values}
    top, bottom, _, _ = extent(bev[14] > 0)
    assert abs((bottom - top + 1) - 1.0 * PPM) <= 1.5  # about 1 m thick


def test_overlapping_stop_lines_show_the_most_severe_light(town):
    # two stop lines across the same lane, half a metre apart, so their 1 m boxes overlap
    crossing = dataclasses.replace(
        town,
        light_p0=np.array([[100.0, 0.0], [100.5, 0.0]]),
        light_p1=np.array([[100.0, -3.5], [100.5, -3.5]]),
    )
    ego = (90.0, -1.75, 0.0)
    row, col = pixel_of(100.25, -1.75, ego)
    for states in ((LIGHT_RED, LIGHT_GREEN), (LIGHT_GREEN, LIGHT_RED), (LIGHT_YELLOW, LIGHT_GREEN)):
        bev = BevRenderer(crossing).render([snapshot(ego=ego, light_state=states)], route_ahead(90.0))
        assert bev[14, int(round(row)), int(col)] == max(LIGHT_VALUES[s] for s in states)


def test_stop_line_history(renderer):
    ego = (90.0, -1.75, 0.0)
    history = moving_history(16, lambda t: snapshot(ego=ego, light_state=(LIGHT_GREEN if t < -0.75 else LIGHT_YELLOW, LIGHT_GREEN)))
    bev = renderer.render(history, route_ahead(90.0))
    row, col = pixel_of(100.0, -1.75, ego)
    assert [int(bev[c, int(row), int(col)]) for c in (11, 12, 13, 14)] == [80, 80, 170, 170]


def test_forecast_of_vehicle_at_10_mps(renderer):
    car = (45.0, -5.25, 0.0, 10.0)  # right lane, 5 m behind the ego centre
    bev = renderer.render([snapshot(vehicles=[car])], route_ahead())
    rows = []
    for k, t in enumerate((0.5, 1.0, 1.5, 2.0, 2.5)):
        row, col = pixel_of(45.0 + 10.0 * t, -5.25)
        got_row, got_col = centroid(bev[15 + k] == 255)
        assert abs(got_row - row) < 0.6 and abs(got_col - col) < 0.6
        rows.append(got_row)
    np.testing.assert_allclose(np.diff(rows), -5.0 * PPM, atol=1.0)  # 5 m further per 0.5 s


def test_compiled_rollout_matches_kinematics_rollout():
    rng = np.random.default_rng(3)
    n = 50
    x, y = rng.uniform(-100, 100, n), rng.uniform(-100, 100, n)
    yaw, speed = rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 20, n)
    steer, length = rng.uniform(-0.6, 0.6, n), rng.uniform(1.5, 12, n)
    states = bicycle_forecast(x, y, yaw, speed, steer, length, 25)
    reference = rollout(x, y, yaw, speed, steer, length, horizon_s=2.5, step_s=0.5)
    np.testing.assert_allclose(states[[5, 10, 15, 20, 25]], reference, atol=1e-9)
    np.testing.assert_array_equal(states[0], np.column_stack([x, y, yaw]))


# -- attention --------------------------------------------------------------------------------


def test_attention_marks_head_on_vehicle(renderer):
    oncoming = (75.0, -1.75, np.pi, 8.0)
    bev = renderer.render([snapshot(ego_speed=8.0, vehicles=[oncoming])], route_ahead())
    assert bev[20].any()
    np.testing.assert_array_equal(bev[20], bev[6])  # its current box


def test_attention_ignores_vehicles_behind_and_aside(renderer):
    others = [
        (40.0, -1.75, 0.0, 8.0),  # behind, same speed
        (70.0, 5.25, np.pi, 8.0),  # oncoming in the far westbound lane
        (55.0, -5.25, 0.0, 8.0),  # alongside in the right lane
    ]
    bev = renderer.render([snapshot(ego_speed=8.0, vehicles=others)], route_ahead())
    assert bev[6].any() and bev[15:20].any()
    assert not bev[20].any()


def test_attention_sweep_marks_stopped_vehicle_just_ahead(renderer):
    stopped = (58.0, -1.75, 0.0, 0.0)
    bev = renderer.render([snapshot(ego_speed=4.0, vehicles=[stopped])], route_ahead())
    np.testing.assert_array_equal(bev[20], bev[6])
    assert not renderer.render([snapshot(ego_speed=0.0, vehicles=[stopped])], route_ahead())[20].any()
    # at 20 m/s the ego's boxes at 0 and 0.5 s straddle a crosswise bicycle: only the sweep meets it
    bicycle = (56.5, -1.75, np.pi / 2, 0.0, 0.0, 1.8, 0.7)
    bev = renderer.render([snapshot(ego_speed=20.0, vehicles=[bicycle])], route_ahead())
    np.testing.assert_array_equal(bev[20], bev[6])
    assert bev[20].any()


def test_attention_marks_crossing_pedestrian_only(renderer):
    crossing = (60.0, -5.0, np.pi / 2, 1.5)
    strolling = (58.0, 9.0, 0.0, 1.5)
    bev = renderer.render([snapshot(ego_speed=8.0, pedestrians=[crossing, strolling])], route_ahead())
    row, col = pixel_of(60.0, -5.0)
    assert bev[20, int(row), int(col)] == 255
    row, col = pixel_of(58.0, 9.0)
    assert bev[10, int(row), int(col)] == 255 and bev[20, int(row), int(col)] == 0


def test_attention_marks_red_stop_line_on_the_ego_path(renderer):
    ego = (90.0, -1.75, 0.0)
    route = route_ahead(90.0)
    row, col = pixel_of(100.0, -1.75, ego)
    red_ahead = renderer.render([snapshot(ego=ego, ego_speed=8.0, light_state=(LIGHT_RED, LIGHT_RED))], route)
    assert red_ahead[20, int(row), int(col)] == 255
    _, col_other = pixel_of(100.0, -5.25, ego)
    assert red_ahead[20, int(row), int(col_other)] == 0  # the other lane's line is not on the path
    for states, speed in (((LIGHT_GREEN, LIGHT_RED), 8.0), ((LIGHT_YELLOW, LIGHT_GREEN), 8.0), ((LIGHT_RED, LIGHT_GREEN), 0.0)):
        assert not renderer.render([snapshot(ego=ego, ego_speed=speed, light_state=states)], route)[20].any()


# -- determinism and colours -------------------------------------------------------------------


def test_render_is_deterministic_and_stateless(town, renderer):
    def make(t):
        return snapshot(
            ego=(60.0 + 7.0 * t, -1.75, 0.02),
            ego_speed=7.0,
            vehicles=[(80.0 + 9.0 * t, -1.75, 0.0, 9.0, 0.05), (90.0 - 8.0 * t, 1.75, np.pi, 8.0)],
            pedestrians=[(70.0, -9.0 + t, np.pi / 2, 1.0)],
            light_state=(LIGHT_RED, LIGHT_GREEN),
        )

    history = moving_history(20, make)
    first = renderer.render(history, route_ahead(60.0))
    renderer.render([snapshot(vehicles=[(55.0, -1.75, 0.0, 3.0)])], route_ahead())
    again = renderer.render([h.copy() for h in history], route_ahead(60.0).copy())
    fresh = BevRenderer(town).render(history, route_ahead(60.0))
    np.testing.assert_array_equal(first, again)
    np.testing.assert_array_equal(first, fresh)


def test_colorize(renderer):
    bev = renderer.render([snapshot(ego_speed=8.0, vehicles=[(75.0, -1.75, np.pi, 8.0)])], route_ahead())
    image = colorize_bev(bev)
    assert image.shape == (SIZE, SIZE, 3) and image.dtype == np.uint8
    attention = bev[20] > 0
    assert attention.any()
    assert (image[attention] == ATTENTION_RGB).all()
    assert (image[(bev[0] == 0) & (bev[2] == 0) & (bev.sum(axis=0) == 0)] == 0).all()
    road_only = (bev[0] == 255) & (bev[1:].sum(axis=0) == 0)
    assert (image[road_only] == image[road_only][0]).all() and image[road_only][0].max() > 0
    with pytest.raises(ValueError):
        colorize_bev(bev[:5])
    basic = colorize_bev(bev[list(BEV_CHANNEL_PRESETS["basic"])], channels="basic")
    assert basic.shape == (SIZE, SIZE, 3)


def test_the_static_raster_cache_is_bounded(monkeypatch):
    """A process building BEVs at many resolutions (found fuzzing: workers grew past 5 GB) keeps only the
    rasters that fit STATIC_CACHE_BYTES, the most recently used."""
    from cat_gym.sensors import bev_static
    from cat_gym.world.towns import load_town

    town = load_town("Town02")
    monkeypatch.setattr(bev_static, "_STATIC_CACHE", type(bev_static._STATIC_CACHE)())
    first = bev_static.static_layers(town, 2.0)
    monkeypatch.setattr(bev_static, "STATIC_CACHE_BYTES", 3 * bev_static._layers_bytes(first))
    for ppm in (2.0, 2.5, 3.0, 3.5, 4.0, 2.0):
        bev_static.static_layers(town, ppm)
    total = sum(bev_static._layers_bytes(v) for v in bev_static._STATIC_CACHE.values())
    assert total <= bev_static.STATIC_CACHE_BYTES or len(bev_static._STATIC_CACHE) == 1
    assert list(bev_static._STATIC_CACHE)[-1][1] == 2.0, "the last one used is kept"
    assert bev_static.static_layers(town, 2.0) is bev_static._STATIC_CACHE[list(bev_static._STATIC_CACHE)[-1]]
