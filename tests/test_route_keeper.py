"""The route keeper: the aim point kept within a bound of the route read off the BEV."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cat_gym.presets import bev_ego_offset_px
from cat_gym.sensors import BevRenderer
from policies.controller import WaypointController, plan_speed_mps
from policies.route_keeper import RouteKeeper

from town_fixture import snapshot, straight_town

SIZE, PPM = 96, 2.5  # the cpu teacher's BEV
EGO = (50.0, -1.75, 0.0)  # lane 0's centre, heading +x
STRAIGHT = np.stack([np.arange(1.0, 11.0), np.zeros(10)], axis=1)  # 4 m/s straight ahead


@pytest.fixture(scope="module")
def renderer():
    return BevRenderer(straight_town(), size_px=SIZE, pixels_per_meter=PPM, ego_offset_px=bev_ego_offset_px(SIZE))


def straight_route(y: float = -1.75):
    return np.stack([EGO[0] - 2.0 + np.arange(60, dtype=np.float64), np.full(60, y)], axis=1)


def left_bend(radius: float = 10.0):
    """A route from the ego straight for 2 m, then a left quarter circle of ``radius`` (world frame)."""
    straight = np.stack([EGO[0] + np.arange(-2.0, 2.0), np.full(4, EGO[1])], axis=1)
    angle = np.linspace(0.0, 0.5 * np.pi, 40)
    bend = np.stack([EGO[0] + 2.0 + radius * np.sin(angle), EGO[1] + radius * (1.0 - np.cos(angle))], axis=1)
    return np.vstack([straight, bend])


def render(renderer, route):
    return renderer.render([snapshot(ego=EGO)], route)


def test_the_route_point_is_the_route_centre_where_it_crosses_the_aim_points_circle(renderer):
    keeper = RouteKeeper("full", SIZE, PPM)
    for lateral in (0.0, 1.0, -1.5):  # the route straight ahead, or beside the ego (y left)
        bev = render(renderer, straight_route(EGO[1] + lateral))
        for aim in ((5.0, 0.0), (3.0, 2.0), (8.0, -1.0)):
            got = keeper.route_point(bev, np.array(aim))
            expected_x = math.sqrt(math.hypot(*aim) ** 2 - lateral ** 2)  # on the aim's circle, at y = lateral
            np.testing.assert_allclose(got, [expected_x, lateral], atol=0.25, err_msg=f"{lateral} {aim}")
    bend = render(renderer, left_bend())
    angle = np.linspace(0.0, 0.5 * np.pi, 2000)
    arc = np.stack([2.0 + 10.0 * np.sin(angle), 10.0 * (1.0 - np.cos(angle))], axis=1)  # the bend, ego frame
    for theta in (0.3, 0.8):
        aim = np.array([2.0 + 10.0 * math.sin(theta), 10.0 * (1.0 - math.cos(theta)) + 1.5])  # 1.5 m inside the bend
        expected = arc[np.argmin(np.abs(np.hypot(*arc.T) - math.hypot(*aim)))]  # the bend on the aim's circle
        got = keeper.route_point(bend, aim)
        assert np.linalg.norm(got - expected) < 0.3, (theta, got, expected)
    assert keeper.route_point(render(renderer, np.zeros((0, 2))), np.array([5.0, 0.0])) is None  # no route drawn


def test_a_plan_inside_the_bend_is_moved_to_the_bound_and_one_on_the_route_is_left_alone(renderer):
    keeper = RouteKeeper("full", SIZE, PPM, max_offset_m=0.5)
    bev = render(renderer, straight_route())
    same, offset = keeper(bev, STRAIGHT, aim_index=3)
    np.testing.assert_array_equal(same, STRAIGHT)
    assert offset < 0.25
    left = STRAIGHT + np.array([0.0, 2.0])  # the whole plan 2 m left of the route
    moved, offset = keeper(bev, left, aim_index=3)
    assert abs(offset - 2.0) < 0.25
    np.testing.assert_array_equal(left, STRAIGHT + np.array([0.0, 2.0]))  # the input is not modified
    route_point = keeper.route_point(bev, left[3])  # about (4.47, 0): the route on the aim's circle
    assert abs(np.linalg.norm(moved[3] - route_point) - 0.5) < 1e-9  # the aim point moved to the bound
    assert abs(moved[3, 1] - 0.5) < 0.25
    np.testing.assert_allclose(moved[4:], moved[3] - STRAIGHT[3] + STRAIGHT[4:])  # later ones by all of it
    shares = (left[:3, 1] - moved[:3, 1]) / (left[3, 1] - moved[3, 1])
    np.testing.assert_allclose(shares, [0.25, 0.5, 0.75], atol=1e-9)  # earlier ones by a growing share
    assert abs(plan_speed_mps(moved) - plan_speed_mps(left)) < 0.2  # the speed it asks for hardly changes
    # the controller now steers right, back towards the route
    assert WaypointController().control(moved, 4.0)[0] > WaypointController().control(left, 4.0)[0]
    standing = np.zeros((10, 2)) + np.array([0.1, 0.0])
    kept, offset = keeper(bev, standing, aim_index=3)
    assert offset is None and np.array_equal(kept, standing)  # a standing plan is left alone
    with pytest.raises(ValueError, match="aim_index"):
        keeper(bev, STRAIGHT, aim_index=10)


def test_the_keeper_needs_a_route_channel_and_valid_bounds():
    with pytest.raises(ValueError, match="route channel"):
        RouteKeeper("basic", SIZE, PPM)
    with pytest.raises(ValueError, match="max_offset_m"):
        RouteKeeper("full", SIZE, PPM, max_offset_m=-1.0)
    with pytest.raises(ValueError, match="band_m"):
        RouteKeeper("full", SIZE, PPM, band_m=0.0)
    with pytest.raises(ValueError, match="bev_channels"):
        RouteKeeper("nope", SIZE, PPM)
    with pytest.raises(ValueError, match="bev must be"):
        RouteKeeper("full", SIZE, PPM).route_point(np.zeros((21, 64, 64), np.uint8), np.array([5.0, 0.0]))
