"""The BEV guard: pedestrians and red stop lines just ahead of the bumper, along the plan."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cat_gym.presets import bev_ego_offset_px
from cat_gym.sensors import BevRenderer
from cat_gym.world.kinematics import EGO_LENGTH_M, EGO_WIDTH_M
from cat_gym.world.state import LIGHT_GREEN, LIGHT_RED
from policies.controller import WaypointController
from policies.bev_guard import (PEDESTRIAN_ZONE, BevGuard, Corridor, PedestrianZone, corridor_slices, path_coordinates,
                               path_poses)

from town_fixture import snapshot, straight_town

SIZE, PPM = 96, 2.5  # the cpu teacher's BEV
BUMPER = 0.5 * EGO_LENGTH_M
STRAIGHT = np.stack([np.arange(1.0, 11.0), np.zeros(10)], axis=1)


@pytest.fixture(scope="module")
def renderer():
    return BevRenderer(straight_town(), size_px=SIZE, pixels_per_meter=PPM, ego_offset_px=bev_ego_offset_px(SIZE))


def route_ahead(x0=50.0, y=-1.75, n=80):
    return np.stack([x0 + np.arange(n, dtype=np.float64), np.full(n, y)], axis=1)


def test_corridor_slices_hold_the_pixels_whose_centres_lie_in_the_rectangle():
    offset = bev_ego_offset_px(SIZE)
    rows, cols = corridor_slices(SIZE, PPM, offset, 2.0, 4.0, 1.0)
    centre_row, centre_col = SIZE - offset - 0.5, SIZE / 2 - 0.5
    r, c = np.mgrid[0:SIZE, 0:SIZE]
    x, y = (centre_row - r) / PPM, (centre_col - c) / PPM
    expected = (x >= 2.0) & (x <= 4.0) & (np.abs(y) <= 1.0)
    got = np.zeros((SIZE, SIZE), bool)
    got[rows, cols] = True
    np.testing.assert_array_equal(got, expected)
    with pytest.raises(ValueError, match="empty corridor"):
        corridor_slices(SIZE, PPM, offset, 4.0, 2.0, 1.0)


def test_path_coordinates_follow_the_plan_and_run_straight_without_one():
    points = np.array([[3.0, 0.5], [3.0, -2.0], [12.0, 0.0]])
    arc, off = path_coordinates(points, STRAIGHT, reach_m=5.0)
    np.testing.assert_allclose(arc, [3.0, 3.0, 10.0])
    np.testing.assert_allclose(off, [0.5, 2.0, 2.0])  # the plan ends at (10, 0), 2 m short of the last point
    for plan in (None, np.zeros((10, 2))):  # no plan, or one that stands: straight ahead, as far as asked
        arc, off = path_coordinates(points, plan, reach_m=15.0)
        np.testing.assert_allclose(arc, [3.0, 3.0, 12.0])
        np.testing.assert_allclose(off, [0.5, 2.0, 0.0])
    angle = np.linspace(0.1, 1.0, 10)  # a left turn of radius 5 m
    left = np.stack([5.0 * np.sin(angle), 5.0 - 5.0 * np.cos(angle)], axis=1)
    on_the_turn = np.array([5.0 * np.sin(0.6), 5.0 - 5.0 * np.cos(0.6)])
    arc, off = path_coordinates(on_the_turn[None], left, reach_m=5.0)
    assert abs(arc[0] - 3.0) < 0.05 and off[0] < 0.05  # 0.6 rad x 5 m along the bend, on it
    arc, off = path_coordinates(np.array([[3.0, 0.0]]), left, reach_m=5.0)
    assert off[0] > 0.8  # straight ahead is off a tight left plan


def test_a_pedestrian_just_ahead_in_the_lane_asks_for_a_stop(renderer):
    guard = BevGuard("full", SIZE, PPM)
    ego = (50.0, -1.75, 0.0)
    for dx, dy, expected in ((BUMPER + 1.5, 0.0, "pedestrian"),  # 1.5 m beyond the bumper
                             (BUMPER + 2.5, 1.2, "pedestrian"),  # its drawn box (0.8 m) reaches the corridor
                             (BUMPER + 6.0, 0.0, None),  # farther ahead
                             (BUMPER + 1.0, 3.5, None),  # the next lane
                             (0.0, -2.5, None),  # beside the ego
                             (-BUMPER - 1.0, 0.0, None)):  # behind
        bev = renderer.render([snapshot(ego=ego, pedestrians=[(ego[0] + dx, ego[1] + dy, 0.0, 0.0)])], route_ahead())
        assert guard(bev, STRAIGHT) == expected, (dx, dy)
        assert guard(bev) == expected, (dx, dy)  # no plan: straight ahead
    no_pedestrians = BevGuard("full", SIZE, PPM, pedestrians=None, pedestrians_beside=None)
    bev = renderer.render([snapshot(ego=ego, pedestrians=[(ego[0] + BUMPER + 1.5, ego[1], 0.0, 0.0)])], route_ahead())
    assert no_pedestrians(bev, STRAIGHT) is None
    # (the zone for pedestrians beside the ego, watched by default, sweeps the box 2 m along the plan: it sees this one too)
    assert BevGuard("full", SIZE, PPM, pedestrians=None)(bev, STRAIGHT) == "pedestrian_beside"


def test_the_guard_reads_the_channels_of_any_preset():
    ego = (50.0, -1.75, 0.0)
    history = [snapshot(ego=ego, pedestrians=[(ego[0] + BUMPER + 1.0, ego[1], 0.0, 0.0)])]
    for preset in ("basic", "history", "forecast"):
        bev = BevRenderer(straight_town(), size_px=SIZE, pixels_per_meter=PPM, ego_offset_px=bev_ego_offset_px(SIZE),
                          channels=preset).render(history, route_ahead())
        assert BevGuard(preset, SIZE, PPM)(bev, STRAIGHT) == "pedestrian", preset


def test_the_corridor_bends_with_the_plan(renderer):
    guard = BevGuard("full", SIZE, PPM)
    ego = (50.0, -1.75, 0.0)
    angle = np.linspace(0.15, 1.5, 10)
    right = np.stack([6.0 * np.sin(angle), -(6.0 - 6.0 * np.cos(angle))], axis=1)  # a right turn of radius 6 m
    front_right = (BUMPER + 0.3, -2.6)  # where the turning bumper goes, outside the straight corridor
    bev = renderer.render([snapshot(ego=ego, pedestrians=[(ego[0] + front_right[0], ego[1] + front_right[1], 0.0, 0.0)])], route_ahead())
    assert guard(bev, STRAIGHT) is None
    assert guard(bev, right) == "pedestrian"


def test_a_red_stop_line_just_ahead_asks_for_a_stop(renderer):
    guard = BevGuard("full", SIZE, PPM)
    line_x = 100.0  # the test town's stop lines, lanes y = -1.75 (light 0) and -5.25 (light 1)
    for gap, states, expected in ((1.5, (LIGHT_RED, LIGHT_RED), "red_light"),  # stopped 1.5 m before a red line
                                  (-0.1, (LIGHT_RED, LIGHT_RED), "red_light"),  # crept onto it, not over
                                  (-0.9, (LIGHT_RED, LIGHT_RED), None),  # over it already: stopping there helps nothing
                                  (1.5, (LIGHT_GREEN, LIGHT_RED), None),  # its own light is green, the next lane's red
                                  (8.0, (LIGHT_RED, LIGHT_RED), None)):  # still far off
        ego = (line_x - 0.5 - BUMPER - gap, -1.75, 0.0)  # the line is 1 m thick
        bev = renderer.render([snapshot(ego=ego, light_state=states)], route_ahead(ego[0]))
        assert guard(bev, STRAIGHT) == expected, (gap, states)
    assert BevGuard("full", SIZE, PPM, red_lights=None)(bev, STRAIGHT) is None
    ego = (line_x - 0.5 - BUMPER - 1.5, -1.75, 0.0)
    off_route = renderer.render([snapshot(ego=ego, light_state=(LIGHT_RED, LIGHT_RED))], route_ahead(ego[0], y=1.75))
    assert guard(off_route, STRAIGHT) is None  # a red line the route does not cross (the route runs in another lane)
    anywhere = BevGuard("full", SIZE, PPM, red_lights=Corridor(ahead_m=3.5, half_width_m=0.5, back_m=-0.5, on_route=False))
    assert anywhere(off_route, STRAIGHT) == "red_light"
    basic = BevRenderer(straight_town(), size_px=SIZE, pixels_per_meter=PPM, ego_offset_px=bev_ego_offset_px(SIZE), channels="basic")
    assert BevGuard("basic", SIZE, PPM)(basic.render([snapshot(ego=ego, light_state=(LIGHT_RED, LIGHT_RED))], route_ahead(ego[0], y=1.75)),
                                        STRAIGHT) == "red_light"  # no route channel: every red line in the corridor counts


def test_a_vehicle_ahead_stops_only_a_creep(renderer):
    guard = BevGuard("full", SIZE, PPM, vehicles=Corridor(ahead_m=1.5, half_width_m=1.25))
    ego = (50.0, -1.75, 0.0)
    close = renderer.render([snapshot(ego=ego, vehicles=[(ego[0] + BUMPER + 1.0 + 2.25, ego[1], 0.0, 0.0)])], route_ahead())
    far = renderer.render([snapshot(ego=ego, vehicles=[(ego[0] + BUMPER + 3.0 + 2.25, ego[1], 0.0, 0.0)])], route_ahead())
    assert guard(close, STRAIGHT, creeping=True) == "vehicle"
    assert guard(close, STRAIGHT) is None and guard(far, STRAIGHT, creeping=True) is None
    assert BevGuard("full", SIZE, PPM)(close, STRAIGHT, creeping=True) is None  # not watched by default


def test_a_bicycle_within_stopping_distance_of_a_moving_ego_asks_for_a_brake(renderer):
    from policies.bev_guard import VEHICLE_AHEAD_CORRIDOR

    guard = BevGuard("full", SIZE, PPM, pedestrians=None, red_lights=None, vehicles_ahead=VEHICLE_AHEAD_CORRIDOR)
    ego = (50.0, -1.75, 0.0)

    def bicycle(gap_m, dy=0.0):  # 1.8 x 0.7 m, its rear gap_m beyond the bumper
        return renderer.render([snapshot(ego=ego, vehicles=[(ego[0] + BUMPER + gap_m + 0.9, ego[1] + dy, 0.0, 0.0, 0.0, 1.8, 0.7)])],
                               route_ahead())

    # at 8 m/s the corridor reaches 1 + 64 / 6 = 11.7 m beyond the bumper, at 2 m/s 1.7 m
    assert guard(bicycle(10.0), STRAIGHT, speed_mps=8.0) == "vehicle_ahead"
    assert guard(bicycle(13.0), STRAIGHT, speed_mps=8.0) is None
    assert guard(bicycle(10.0), STRAIGHT, speed_mps=2.0) is None and guard(bicycle(1.2), STRAIGHT, speed_mps=2.0) == "vehicle_ahead"
    assert guard(bicycle(0.5), STRAIGHT, speed_mps=0.5) == "vehicle_ahead"  # slow too (min_speed_mps 0 since results/teacher_slow_brake/)
    slow_only = BevGuard("full", SIZE, PPM, pedestrians=None, red_lights=None,
                         vehicles_ahead=dataclasses.replace(VEHICLE_AHEAD_CORRIDOR, min_speed_mps=1.0))
    assert slow_only(bicycle(0.5), STRAIGHT, speed_mps=0.5) is None  # as before: below 1 m/s the creep rule decided
    assert guard(bicycle(0.5), STRAIGHT, speed_mps=2.0, creeping=True) is None  # and while creeping
    assert guard(bicycle(5.0, dy=3.5), STRAIGHT, speed_mps=8.0) is None  # the next lane
    assert BevGuard("full", SIZE, PPM)(bicycle(5.0), STRAIGHT, speed_mps=8.0) == "vehicle_ahead"  # watched by default
    assert BevGuard("full", SIZE, PPM, vehicles_ahead=None)(bicycle(5.0), STRAIGHT, speed_mps=8.0) is None
    assert VEHICLE_AHEAD_CORRIDOR.reach_m(8.0) == pytest.approx(1.0 + 64.0 / 6.0)
    with pytest.raises(ValueError, match="decel_mps2"):
        Corridor(ahead_m=1.0, half_width_m=1.0, decel_mps2=-1.0)


def test_a_braking_ego_comes_to_a_stop_short_of_a_standing_bicycle_where_it_used_to_roll_into_it(renderer):
    """Longest6 (repetitions 0-1): the teacher's model, blind to bicycles, asked for 7 m/s
    all the way; the vehicles-ahead brake let go whenever the ego fell under its stopping
    curve, and under 1 m/s (``min_speed_mps`` 1.0 before ``results/teacher_slow_brake/``) for good: the throttle
    rolled it into a standing bicycle at 0.2-1.0 m/s. Here the guard and the controller
    drive a straight road (the env's longitudinal model) towards a bicycle 30 m ahead."""
    from policies.bev_guard import VEHICLE_AHEAD_CORRIDOR
    from cat_gym.world.kinematics import control_to_accel

    fast_plan = np.stack([np.arange(1, 11) * 7.0 * 0.25, np.zeros(10)], axis=1)  # 7 m/s
    bike_rear = 50.0 + BUMPER + 30.0

    def drive(corridor):
        guard = BevGuard("full", SIZE, PPM, pedestrians=None, red_lights=None, vehicles_ahead=corridor)
        controller = WaypointController()
        x, v = 50.0, 7.0
        for _ in range(150):  # 15 s, less than the creep rule's wait
            bev = renderer.render([snapshot(ego=(x, -1.75, 0.0), vehicles=[(bike_rear + 0.9, -1.75, 0.0, 0.0, 0.0, 1.8, 0.7)])],
                                  route_ahead(x))
            reason = guard(bev, STRAIGHT, creeping=controller.creeping(v), speed_mps=v)
            accel = float(controller.control(fast_plan, v, brake=reason is not None)[1])
            v = max(0.0, v + control_to_accel(max(accel, 0.0), max(-accel, 0.0), v) * 0.1)
            x += v * 0.1
            if x + BUMPER >= bike_rear:
                return "hit", v
        return bike_rear - x - BUMPER, v

    gap, v = drive(VEHICLE_AHEAD_CORRIDOR)
    assert gap != "hit" and 0.5 <= gap <= 1.5 and v == 0.0, (gap, v)  # stands about ahead_m (1 m) short
    old = dataclasses.replace(VEHICLE_AHEAD_CORRIDOR, min_speed_mps=1.0)
    outcome, v_hit = drive(old)  # the corridor as it was before results/teacher_slow_brake/
    assert outcome == "hit" and 0.0 < v_hit < 1.5, (outcome, v_hit)


def test_controller_says_when_it_will_creep():
    controller = WaypointController(creep_after_s=1.0, creep_for_s=0.5)
    stop = np.zeros((10, 2))
    assert not controller.creeping(0.0)
    ticks = 0
    while not controller.creeping(0.0):
        assert controller.control(stop, 0.0)[1] == -1.0
        ticks += 1
    assert ticks == 10  # 1 s standing at 10 Hz: the next call creeps
    assert controller.control(stop, 0.0)[1] > 0.0
    assert controller.creeping(1.0)  # 0.5 s of creep under way
    ticks = 0
    while controller.creeping(1.0):
        controller.control(stop, 1.0)
        ticks += 1
    assert ticks in (4, 5)  # over after 0.5 s (give or take a tick of float arithmetic), and moving: no wait under way
    assert controller.control(stop, 1.0)[1] == -1.0


def test_path_poses_lie_on_the_plan_facing_along_it():
    poses = path_poses(STRAIGHT, np.array([0.0, 2.5, 14.0]))
    np.testing.assert_allclose(poses, [[0.0, 0.0, 0.0], [2.5, 0.0, 0.0], [14.0, 0.0, 0.0]], atol=1e-12)  # extended straight
    bend = np.array([[1.0, 0.0], [2.0, 1.0], [2.0, 3.0]])
    poses = path_poses(bend, np.array([0.5, 1.0 + 0.5 * np.sqrt(2.0), 1.0 + np.sqrt(2.0) + 1.0]))
    np.testing.assert_allclose(poses, [[0.5, 0.0, 0.0], [1.5, 0.5, np.pi / 4], [2.0, 2.0, np.pi / 2]], atol=1e-12)
    np.testing.assert_allclose(path_poses(None, np.array([3.0])), [[3.0, 0.0, 0.0]])


def test_a_turn_that_would_sweep_the_side_into_a_pedestrian_asks_for_a_stop(renderer):
    """The teacher's pedestrian collisions on longest6 were turns at 1-3 m/s into a pedestrian
    waiting 0.5 m beside the flank: the car moves 15-20 degrees off its heading in a turn
    (the plan starts turned by that much), so its side slides into the turn."""
    guard = BevGuard("full", SIZE, PPM, pedestrians=None, red_lights=None, vehicles_ahead=None, pedestrians_beside=PEDESTRIAN_ZONE)
    ego = (50.0, -1.75, 0.0)

    def turn(right, slip_deg=17.0, radius=10.0):
        """A plan along a circle of ``radius`` that starts ``slip_deg`` off the ego's heading."""
        side = -1.0 if right else 1.0
        s = 2.0 * 0.25 * np.arange(1, 11)
        arc = np.stack([radius * np.sin(s / radius), side * radius * (1.0 - np.cos(s / radius))], axis=1)
        a = np.radians(side * slip_deg)
        return arc @ np.array([[np.cos(a), np.sin(a)], [-np.sin(a), np.cos(a)]])

    def bev(dx, gap_m):
        """A pedestrian standing ``gap_m`` (centre to flank) to the ego's right, ``dx`` ahead of its centre."""
        return renderer.render([snapshot(ego=ego, pedestrians=[(ego[0] + dx, ego[1] - 0.5 * EGO_WIDTH_M - gap_m, 0.0, 0.0)])], route_ahead())

    waiting = bev(-0.5, 0.65)  # where a pedestrian stops for the ego (its radius and 0.3 m from the box)
    assert guard(waiting, turn(right=True)) == "pedestrian_beside"  # the inside of a right turn sweeps into it
    assert guard(waiting, turn(right=False)) is None and guard(waiting, STRAIGHT) is None  # turning away, or passing it
    assert guard(bev(-0.5, 1.2), turn(right=True)) is None  # far enough
    corner = bev(BUMPER + 0.5, 0.45)  # beside the path just ahead of the front corner
    assert guard(corner, STRAIGHT) == "pedestrian_beside" and guard(corner, turn(right=False)) == "pedestrian_beside"
    assert BevGuard("full", SIZE, PPM)(waiting, turn(right=True)) == "pedestrian_beside"  # watched by default
    assert BevGuard("full", SIZE, PPM, pedestrians_beside=None)(waiting, turn(right=True)) is None
    with pytest.raises(ValueError, match="step_m"):
        PedestrianZone(step_m=0.0)
    with pytest.raises(ValueError, match="pedestrians_beside"):
        BevGuard("full", SIZE, PPM, pedestrians_beside={"sweep_m": 2.0})


def test_guard_checks_its_inputs():
    with pytest.raises(ValueError, match="bev_channels"):
        BevGuard("everything", SIZE, PPM)
    with pytest.raises(ValueError, match="ahead_m"):
        Corridor(ahead_m=-1.0, half_width_m=1.0)
    with pytest.raises(ValueError, match=r"ahead_m \+ back_m"):
        Corridor(ahead_m=1.0, half_width_m=1.0, back_m=-1.0)
    with pytest.raises(ValueError, match="on_route"):
        Corridor(ahead_m=1.0, half_width_m=1.0, on_route="yes")
    with pytest.raises(ValueError, match="bev must be"):
        BevGuard("full", SIZE, PPM)(np.zeros((21, 64, 64), np.uint8))
