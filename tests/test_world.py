"""Towns, lane graph, routes, goals, traffic and pedestrians."""

import numpy as np
import pytest

from cat_gym.world.geometry import box_corners, boxes_overlap, segments_intersect
from cat_gym.world.routes import CHANGELANELEFT, CHANGELANERIGHT, LANEFOLLOW, GoalPlanner, plan_route, random_route, training_route
from cat_gym.world.state import LIGHT_RED
from cat_gym.world.town_builder import build_town
from cat_gym.world.towns import TOWN_NAMES, load_town, town_spec
from cat_gym.world.traffic_kernels import WHY_NAMES
from cat_gym.world.world import World


@pytest.mark.parametrize("name", TOWN_NAMES)
def test_town_is_connected_and_complete(name):
    town = load_town(name)
    assert town.num_lanes > 20
    # every lane leads somewhere: no dead ends
    assert (town.lane_successors[:, 0] >= 0).all()
    # successors start where their predecessor ends
    ends = town.lane_points[town.lane_start + town.lane_num_points - 1]
    starts = town.lane_points[town.lane_start]
    for lane in range(town.num_lanes):
        for nxt in town.lane_successors[lane]:
            if nxt >= 0:
                assert np.linalg.norm(ends[lane] - starts[nxt]) < 0.05
    # points are at most 0.5 m apart along each lane
    assert town.lane_step_m.max() <= 0.5 + 1e-9
    assert len(town.spawn_lane) > 30 and len(town.walk_p0) > 0


def test_towns_have_their_character():
    junctions = {n: len(load_town(n).junction_center) for n in TOWN_NAMES}
    lights = {n: len(load_town(n).light_lane) for n in TOWN_NAMES}
    lanes_per_road = {n: np.bincount(load_town(n).lane_road[load_town(n).lane_road >= 0]).max() for n in TOWN_NAMES}
    assert lanes_per_road["Town01"] == 1 and lanes_per_road["Town05"] == 2 and lanes_per_road["Town04"] == 3
    assert junctions["Town02"] < junctions["Town01"] < junctions["Town08"]
    assert lights["Town07"] < lights["Town01"]  # rural: few lights
    # the roundabout of Town03 is a one-way ring of arcs
    spec = town_spec("Town03")
    ring = [r for r in spec.roads if r.arc_center is not None]
    assert len(ring) == 4 and all(r.lanes_ba == 0 for r in ring)


def test_towns_are_deterministic():
    a = build_town(town_spec("Town02"))
    b = build_town(town_spec("Town02"))
    np.testing.assert_array_equal(a.lane_points, b.lane_points)
    np.testing.assert_array_equal(a.static_boxes, b.static_boxes)


def test_junction_connectors_classify_turns_and_find_conflicts():
    town = load_town("Town05")
    turns = town.lane_turn[town.lane_junction >= 0]
    assert set(np.unique(turns)) == {0, 1, 2}
    conflicted = (town.lane_conflicts[town.lane_junction >= 0] >= 0).any(axis=1)
    assert conflicted.mean() > 0.5


@pytest.mark.parametrize("name", ["Town01", "Town03", "Town05"])
def test_routes_dense_points_commands_and_goals(name):
    town = load_town(name)
    route = training_route(town, 5)
    step = np.linalg.norm(np.diff(route.points, axis=0), axis=1)
    assert np.allclose(step, 1.0, atol=0.05)
    g = route.goal_index
    assert g[0] == 0 and g[-1] == len(route.points) - 1
    assert np.diff(g).max() <= 50
    changes = np.nonzero(np.diff(route.command.astype(int)) != 0)[0] + 1
    assert set(changes) <= set(g)
    assert training_route(town, 5).points.tobytes() == route.points.tobytes()


def test_lane_changes_get_changelane_commands():
    town = load_town("Town05")
    # start on the outer lane of a road and go to the inner lane's left turn
    for lane in range(town.num_lanes):
        left = town.lane_left[lane]
        if left >= 0 and town.lane_road[lane] >= 0:
            break
    route = plan_route(town, (lane, 5.0), (int(left), float(town.lane_length_m[left]) - 3.0))
    assert (route.command == CHANGELANELEFT).sum() >= 5
    assert CHANGELANERIGHT not in route.command
    assert (route.command == LANEFOLLOW).sum() > 0


def test_goal_planner_advances_like_carlas_route_planner():
    town = load_town("Town02")
    route = random_route(town, np.random.default_rng(3))
    planner = GoalPlanner(route)
    first, _ = planner.step(route.points[0])
    assert np.allclose(first, route.goals[1])
    # at a goal point the next goal is returned
    k = 3
    goal, _ = planner.step(route.goals[k])
    assert np.allclose(goal, route.goals[k + 1])
    # driving along, the goal is always within 50 m (+ spacing); at the end it is the end
    planner = GoalPlanner(route)
    for p in route.points[::2]:
        goal, _ = planner.step(p)
        assert np.linalg.norm(goal - p) <= 51.0
    goal, _ = planner.step(route.points[-1])
    assert np.allclose(goal, route.points[-1])


def _run_world(name="Town05", ticks=600, vehicles=None, pedestrians=40, seed=0):
    town = load_town(name)
    w = World(town)
    route = training_route(town, 0)
    w.reset(np.random.default_rng(seed), (*route.points[0], route.yaw[0]), vehicles, pedestrians)
    return w


def test_background_traffic_moves_without_piling_up_and_obeys_red_lights():
    w = _run_world()
    town = w.town
    tr = w.traffic
    crossed_red = 0
    overlaps = 0
    moved = np.zeros(tr.count)
    for _ in range(600):
        prev_xy = tr.xy.copy()
        state = w.lights.state.copy()
        w.tick(0.0, -1.0)  # the ego stands still
        moved += np.linalg.norm(tr.xy - prev_xy, axis=1)
        # front bumpers crossing a stop line that was red
        red = np.nonzero(state == LIGHT_RED)[0]
        half = 0.5 * tr.length[:, None]
        f0 = prev_xy + half * np.stack([np.cos(tr.yaw), np.sin(tr.yaw)], -1)
        f1 = tr.xy + half * np.stack([np.cos(tr.yaw), np.sin(tr.yaw)], -1)
        hit = segments_intersect(f0[:, None], f1[:, None], town.light_p0[red][None], town.light_p1[red][None])
        crossed_red += int(hit.sum())
        c = box_corners(tr.x, tr.y, tr.yaw, tr.length * 0.9, tr.width * 0.9)
        ov = boxes_overlap(c[:, None], c[None])
        np.fill_diagonal(ov, False)
        overlaps += int(ov.sum() // 2)
    assert crossed_red == 0
    assert (moved > 20.0).mean() > 0.5  # most vehicles got somewhere in 60 s
    assert overlaps / 600 < 0.5  # merges can touch now and then, never pile up


@pytest.mark.parametrize("name, bound", [("Town05", 0.4), ("Town06", 0.25)])
def test_dense_traffic_keeps_flowing(name, bound):
    """Four minutes of dense traffic: no gridlock grows (the stopped fraction of the last
    minute stays near that of the first ones and below a bound; the queues at red lights
    and behind the parked ego remain), and vehicles do not run into each other."""
    w = _run_world(name)
    tr = w.traffic
    stopped, overlaps = [], 0
    for t in range(2400):
        w.tick(0.0, -1.0)  # the ego stands still (and may hold up its lane)
        stopped.append(np.mean(tr.speed < 0.1))
        if t % 10 == 0:  # pairs of vehicles near each other whose boxes overlap
            i, j = np.nonzero(np.triu(np.linalg.norm(tr.xy[:, None] - tr.xy[None], axis=-1) < 10.0, 1))
            c = box_corners(tr.x, tr.y, tr.yaw, tr.length * 0.9, tr.width * 0.9)
            overlaps += int(boxes_overlap(c[i], c[j]).sum())
    early, late = np.mean(stopped[300:900]), np.mean(stopped[1800:])
    assert late < bound and late < early + 0.1, (early, late)
    assert tr.speed.mean() > 2.0
    assert overlaps / 240 < 0.3


def _green_world(name, vehicles):
    """A world of ``name`` with ``vehicles`` vehicles, no pedestrians, every light green
    for good, and the ego far away (off every lane)."""
    town = load_town(name)
    w = World(town)
    w.reset(np.random.default_rng(0), (town.bounds[0] + 5.0, town.bounds[1] + 5.0, 0.0), vehicles, 0)
    w.lights.update = lambda t_s: w.lights.state
    w.lights.state[:] = 0
    return w


def _place(tr, k, lane, s, speed, next_lane):
    tr.lane[k], tr.s[k], tr.speed[k], tr.cruise[k], tr.next_lane[k] = lane, s, speed, 1.0, next_lane


def test_conflicting_vehicles_take_turns_at_a_junction():
    """Two vehicles wait at their stop lines (as for a green light) before crossing junction
    connectors, a left turn and a straight one: one lets the other go first, neither runs
    into the other, and both get through."""
    town = load_town("Town05")
    conn = np.flatnonzero((town.lane_junction >= 0) & (town.lane_turn == 0))
    pairs = [(int(a), int(b)) for a in conn for b in town.lane_conflicts[a]
             if b >= 0 and town.lane_turn[b] == 2 and town.lane_successors[b, 0] != town.lane_successors[a, 0]]
    for a, b in pairs[:8]:
        w = _green_world("Town05", 2)
        tr = w.traffic
        for v, c in enumerate((a, b)):
            before = int(town.lane_predecessors[c, 0])
            _place(tr, v, before, town.lane_length_m[before] - 3.5, 0.0, c)
        tr._update_poses(first=True)
        through = np.zeros(2, dtype=bool)
        for _ in range(200):
            w.tick(0.0, 0.0)
            c = box_corners(tr.x, tr.y, tr.yaw, tr.length, tr.width)
            assert not boxes_overlap(c[0], c[1]), (a, b)
            through |= np.isin(tr.lane, town.lane_successors[[a, b], 0])
        assert through.all(), (a, b)


def test_vehicles_do_not_enter_a_junction_they_cannot_leave():
    """The ego stands at the start of the exit lane of a junction connector: a vehicle
    headed for it does not enter the junction (it waits before the stop line or takes
    another way out)."""
    w = _green_world("Town05", 1)
    town, tr = w.town, w.traffic
    c = int(np.flatnonzero((town.lane_junction >= 0) & (town.lane_turn == 2))[0])
    before, exit_lane = int(town.lane_predecessors[c, 0]), int(town.lane_successors[c, 0])
    pts = town.lane_polyline(exit_lane)
    w.ego[:3] = (*pts[6], np.arctan2(*(pts[7] - pts[6])[::-1]))  # 3 m into the exit lane
    w._match_ego(0)
    assert w.ego_match.lane == exit_lane
    _place(tr, 0, before, town.lane_length_m[before] - 40.0, 8.0, c)
    tr._update_poses(first=True)
    for _ in range(200):
        w.tick(0.0, -1.0)
        assert tr.lane[0] != c
    assert tr.lane[0] != exit_lane


def test_a_vehicle_waits_at_its_line_while_a_standing_ego_is_in_its_way_through_the_junction():
    """longest6 route 19 (Town04): a 7.9 m truck turning right through connector 185 into
    lane 91 sweeps the front of an ego standing at the stop line of lane 90, beside lane 91.
    It used to drive into the connector and stop there, 2.5 m short of the ego, where its
    body stood in the ego's way for as long as the ego stood in its own. It now waits
    before its stop line, and goes once the ego has left."""
    w = _green_world("Town04", 1)
    town, tr = w.town, w.traffic
    c = 185
    before = int(town.lane_predecessors[c, 0])
    w.ego[:3] = (137.97, 132.32, -0.29)  # where the ego waited, its front 1 m before its line
    w._match_ego(0)
    assert w.ego_match.lane == 90 and town.lane_successors[c, 0] == 91
    _place(tr, 0, before, town.lane_length_m[before] - 40.0, 8.0, c)
    tr.length[0], tr.width[0] = 7.94, 2.48
    tr._update_poses(first=True)
    for _ in range(300):
        w.tick(0.0, -1.0)  # the ego stands still
        assert tr.lane[0] == before
    assert tr.speed[0] < 0.1 and WHY_NAMES[int(tr.why[0])] == "obstacle"
    assert tr.s[0] + 0.5 * tr.length[0] < town.lane_length_m[before] - 0.5  # before its line
    w.ego[:3] = (town.bounds[0] + 5.0, town.bounds[1] + 5.0, 0.0)  # the ego leaves
    w._match_ego(0)
    seen = set()
    for _ in range(200):
        w.tick(0.0, -1.0)
        seen.add(int(tr.lane[0]))
    assert 91 in seen and tr.lane[0] not in (before, c)


def test_a_truck_on_a_bend_squeezes_past_an_ego_standing_in_the_other_lane():
    """longest6 route 2 (Town01), the expert blocked for good: an 8.3 m truck rounding the
    bend of lane 32 swept its box, 0.3 m larger, into the ego standing in lane 33, and
    stood (its corner a few cm from the ego) for as long as the ego stood for it. Against
    an ego standing still it now keeps 2 cm: it gets round, and its box never touches the
    ego's on the way."""
    w = _green_world("Town01", 1)
    town, tr = w.town, w.traffic
    w.ego[:3] = (-1.075, 7.333, -1.425)  # where the ego stood
    w._match_ego(0)
    assert w.ego_match.lane == 33 and town.lane_successors[32, 0] == 2
    before = int(town.lane_predecessors[32, 0])
    _place(tr, 0, before, town.lane_length_m[before] - 30.0, 6.0, 32)
    tr.length[0], tr.width[0] = 8.3, 2.59
    tr._update_poses(first=True)
    ego = box_corners(w.ego[0:1], w.ego[1:2], w.ego[2:3], w.ego[5:6], w.ego[6:7])[0]
    seen = set()
    for _ in range(200):
        w.tick(0.0, -1.0)  # the ego stands still
        assert not boxes_overlap(box_corners(tr.x[:1], tr.y[:1], tr.yaw[:1], tr.length[:1], tr.width[:1])[0], ego)
        seen.add(int(tr.lane[0]))
    assert 2 in seen and tr.lane[0] not in (before, 32)


def test_a_vehicle_turns_smoothly_between_the_points_of_its_lane():
    """Its heading is interpolated between lane points like its position: held from one
    point to the next, it jumped at each point, and the ends of a long vehicle swung out on
    a bend by up to 0.2 m between the poses its path check saw."""
    w = _green_world("Town01", 1)
    town, tr = w.town, w.traffic
    lane = 32
    step = float(town.lane_step_m[lane])
    p = int(town.lane_start[lane]) + 10
    h0, h1 = town.lane_point_yaw[p], town.lane_point_yaw[p + 1]
    assert abs(h1 - h0) > 0.01  # a bend
    for f in (0.0, 0.25, 0.5, 0.75):
        _place(tr, 0, lane, (10 + f) * step, 0.0, 2)
        tr._update_poses(first=True)
        assert tr.yaw[0] == pytest.approx(h0 + f * (h1 - h0), abs=1e-9)


def test_pedestrians_walk_and_cross():
    w = _run_world(pedestrians=60, vehicles=0)
    pd = w.pedestrians
    pd.sudden_crossing_per_s = 1.0 / 20.0
    start = pd.xy.copy()
    crossed = np.zeros(pd.count, dtype=bool)
    for _ in range(300):
        w.tick(0.0, -1.0)
        crossed |= pd.crossing
    assert np.linalg.norm(pd.xy - start, axis=1).mean() > 10.0
    assert crossed.any()


def test_world_is_deterministic():
    a = _run_world(seed=4)
    b = _run_world(seed=4)
    for _ in range(100):
        a.tick(0.1, 0.5)
        b.tick(0.1, 0.5)
    np.testing.assert_array_equal(a.traffic.xy, b.traffic.xy)
    np.testing.assert_array_equal(a.pedestrians.xy, b.pedestrians.xy)
    np.testing.assert_array_equal(a.ego, b.ego)


def test_a_pedestrian_keeps_out_of_an_ego_box_and_walks_out_of_one_it_was_put_in():
    from cat_gym.world.pedestrians import EGO_CLEARANCE_M, Pedestrians

    from town_fixture import straight_town

    ego = np.array([[50.0, -1.75, 0.0, 0.0, 4.0, 2.0]])  # x, y, yaw, speed, length, width
    reach_x, reach_y = 2.0 + EGO_CLEARANCE_M, 1.0 + EGO_CLEARANCE_M  # the inflated box, ego frame
    rng = np.random.default_rng(0)
    pd = Pedestrians(straight_town())
    pd.reset(rng, 1, 1000)
    # from the kerb side towards the ego's front: it stops at the margin and, after 2 s, turns back
    pd.send_across(0, np.array([52.5, -1.75 - 4.0]), np.array([52.5, -1.75 + 4.0]), 1.0)
    lateral = []
    for _ in range(60):
        pd.step(rng, np.zeros(0, np.uint8), egos=ego)
        lateral.append(pd.xy[0, 1] + 1.75)
    assert min(lateral) < -reach_y + 0.2 and max(np.abs(lateral)) < 4.01  # it came up to the margin ...
    assert all(y <= -reach_y for y in lateral)  # ... never into it
    assert lateral[-1] < lateral[30] - 1.0  # and walked back
    # put inside the margin (0.1 m deep, as a braking car rolling on does), a slow pedestrian walks out
    pd.send_across(0, np.array([50.0 + reach_x - 0.1, -1.75 - reach_y + 0.2]), np.array([50.0 + reach_x - 0.1, -1.75 - 4.0]), 0.3)
    start = pd.xy[0].copy()
    for _ in range(50):
        pd.step(rng, np.zeros(0, np.uint8), egos=ego)
    assert np.linalg.norm(pd.xy[0] - start) > 1.0
