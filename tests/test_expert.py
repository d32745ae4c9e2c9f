"""The privileged expert, the waypoint controller, the suites and scenarios."""

import math

import numpy as np
import pytest

import cat_gym  # noqa: F401
from cat_gym.benchmark.suites import Scenario, get_suite
from cat_gym.envs.urban import CatUrbanEnv
from cat_gym.world.state import LIGHT_GREEN, LIGHT_RED
from policies.agents import load_agent
from policies.controller import PID, WaypointController
from policies.expert import Expert


def drive(env, agent, max_ticks=5000, each=None):
    info = {}
    for _ in range(max_ticks):
        obs, _, terminated, truncated, info = env.step(agent.act(env))
        if each is not None:
            each(env, agent)
        if terminated or truncated:
            break
    return info


def test_expert_completes_a_short_route_without_infractions():
    env = CatUrbanEnv(town="Town02", traffic="regular")
    env.reset(seed=0, options={"route": 0})
    expert = load_agent("expert")
    expert.reset(env)
    info = drive(env, expert)
    score = info["score"]
    assert score["status"] == "completed" and score["rc"] == 100.0
    assert score["infractions"] == [] and score["ds"] == 100.0


def _approach_light(town="Town02"):
    """An empty town, a route through a signalised junction, and the stop line's index."""
    env = CatUrbanEnv(town=town, traffic="empty")
    for r in range(40):
        env.reset(seed=0, options={"route": r})
        route, t = env.route, env.world.town
        lanes = route.lane
        for k in range(20, len(lanes) - 1):
            if lanes[k + 1] != lanes[k] and t.lane_light[lanes[k]] >= 0:
                return env, int(t.lane_light[lanes[k]]), k
    raise AssertionError("no route with a traffic light")


def test_expert_stops_at_a_red_light_and_goes_on_green():
    env, light, stop_index = _approach_light()
    expert = Expert()
    expert.reset(env)
    lights = env.world.lights
    original = lights.update

    def forced(t, state=[LIGHT_RED]):  # noqa: B006 - the list is the switch
        out = original(t).copy()
        out[light] = state[0]
        lights.state = out
        return out

    lights.update = forced
    for _ in range(600):
        env.step(expert.act(env))
    ego_index = env.tracker.index
    assert env.world.ego[3] < 0.05, "the expert does not stand at the red light"
    assert ego_index < stop_index, "the expert stopped past the stop line"
    assert stop_index - ego_index < 8, "the expert stopped far before the stop line"
    assert not any(r["kind"] == "red_light" for r in env.scorer.infractions)
    forced.__defaults__[0][0] = LIGHT_GREEN
    for _ in range(150):
        env.step(expert.act(env))
    assert env.tracker.index > stop_index + 5, "the expert does not go on green"


def test_expert_stops_for_a_crossing_pedestrian():
    env = CatUrbanEnv(town="Town02", traffic="empty", num_pedestrians=5, sudden_crossings=False)
    env.reset(seed=1, options={"route": 2, "scenarios": (Scenario("pedestrian_crossing", 60.0, 1, False, trigger_m=20.0),)})
    expert = Expert()
    expert.reset(env)
    braked = []

    def watch(env, agent):
        braked.append(agent.info["hazard"] == "pedestrian")

    info = drive(env, expert, max_ticks=900, each=watch)
    assert env.scenarios.fired, "the scenario did not fire"
    assert any(braked), "the expert never braked for the crossing pedestrian"
    assert not any(r["kind"] == "pedestrian" for r in env.scorer.infractions)
    assert info["route_completion"] > 50.0


def test_lead_vehicle_brakes_hard_and_the_expert_stops_behind_it():
    env = CatUrbanEnv(town="Town02", traffic="regular", num_pedestrians=0)
    env.reset(seed=0, options={"route": 0})
    route, town = env.route, env.world.town
    # a point of the route with 50 m of the same road lane after it
    at = next(i for i in range(30, len(route.points) - 60)
              if town.lane_junction[route.lane[i]] < 0 and np.all(route.lane[i : i + 50] == route.lane[i]))
    env.reset(seed=0, options={"route": 0, "scenarios": (Scenario("lead_vehicle_brake", float(at), trigger_m=0.0),)})
    expert = Expert()
    expert.reset(env)
    lead, speeds, hazards = [], [], []

    def watch(env, agent):
        if env.scenarios.fired and not lead:
            lead.append(env.scenarios._timed[0][1])
        if lead:
            tr, ego = env.world.traffic, env.world.ego
            speeds.append(float(tr.speed[lead[0]]))
            hazards.append(agent.info["hazard"])
            assert tr.lane[lead[0]] == env.world.ego_match.lane or len(speeds) > 60
            assert np.hypot(*(tr.xy[lead[0]] - ego[:2])) > 0.5 * (tr.length[lead[0]] + ego[5])

    info = drive(env, expert, max_ticks=1500, each=watch)
    assert lead, "the scenario did not fire"
    top = int(np.argmax(speeds[:15]))
    stop = next(k for k in range(top, len(speeds)) if speeds[k] < 0.05)
    assert speeds[top] > 2.0 and (speeds[top] - speeds[stop]) / ((stop - top) * 0.1) > 6.0, "the lead vehicle did not brake hard"
    assert "vehicle" in hazards
    assert not any(r["kind"] == "vehicle" for r in env.scorer.infractions)
    assert info["route_completion"] > 30.0


def test_waypoint_controller_follows_straight_and_curved_waypoints():
    ctrl = WaypointController()
    straight = np.stack([np.arange(1, 11) * 1.5, np.zeros(10)], axis=1)  # 6 m/s
    action = ctrl.control(straight, speed_mps=2.0)
    assert abs(action[0]) < 1e-6 and action[1] > 0.3
    ctrl.reset()
    left = np.stack([np.arange(1, 11) * 1.5, 0.05 * (np.arange(1, 11) * 1.5) ** 2], axis=1)
    assert ctrl.control(left, 6.0)[0] < -0.05  # steer > 0 is right: left curve -> negative
    ctrl.reset()
    stop = np.zeros((10, 2)) + np.linspace(0, 0.5, 10)[:, None] * [1, 0]
    assert ctrl.control(stop, 5.0)[1] == -1.0
    with pytest.raises(ValueError):
        ctrl.control(np.full((10, 2), np.nan), 1.0)
    assert ctrl.aim_point_index(straight) == 3  # the fourth waypoint ...
    short = np.stack([np.linspace(0.1, 2.0, 10), np.zeros(10)], axis=1)
    assert ctrl.aim_point_index(short) == 9  # ... or, when it lies within 1 m, the last


def test_waypoint_controller_pure_pursuit_steers_the_bicycle_onto_the_aim_point():
    from cat_gym.world.kinematics import EGO_LENGTH_M, MAX_STEER_RAD

    ctrl = WaypointController(lateral="pursuit")
    wp = np.stack([np.arange(1, 11) * 1.0, -0.1 * np.arange(1, 11) ** 2], axis=1)  # curving right
    aim = wp[3]
    expected = np.arctan(EGO_LENGTH_M * 2.0 * aim[1] / (aim @ aim)) / MAX_STEER_RAD
    assert ctrl.control(wp, 4.0)[0] == pytest.approx(-expected, abs=1e-5) and -expected > 0.1  # steer > 0 is right
    with pytest.raises(ValueError, match="lateral"):
        WaypointController(lateral="stanley")


def test_waypoint_controller_does_not_steer_on_past_the_end_of_a_turn():
    x = np.arange(1, 11) * 1.0
    left = np.stack([x, 0.08 * x ** 2], axis=1)
    back_right = np.stack([x, -0.1 * x], axis=1)  # out of the turn, the plan leads slightly right
    steer = {}
    for anti_windup in (False, True):
        ctrl = WaypointController(turn_anti_windup=anti_windup)
        for _ in range(40):  # a 4 s left turn fills the integral window
            ctrl.control(left, 4.0)
        ctrl.control(back_right, 4.0)  # (the derivative kick of the switch itself steers right either way)
        steer[anti_windup] = ctrl.control(back_right, 4.0)[0]
    assert steer[False] < 0.0 < steer[True]  # steer > 0 is right: the wound-up integral still steers left


def test_waypoint_controller_brakes_when_told_except_while_creeping():
    go = np.stack([np.arange(1, 11) * 1.0, np.zeros(10)], axis=1)  # 4 m/s
    ctrl = WaypointController(creep_after_s=1.0, creep_for_s=0.5)
    assert ctrl.control(go, speed_mps=2.0)[1] > 0.0
    assert ctrl.control(go, speed_mps=2.0, brake=True)[1] == -1.0
    ctrl.reset()
    actions = [ctrl.control(go, speed_mps=0.0, brake=True)[1] for _ in range(20)]  # stands, told to brake
    assert actions[0] == -1.0 and max(actions) > 0.0  # after 1 s standing it creeps anyway
    ctrl.reset()
    held = [ctrl.control(go, speed_mps=0.0, hold=True)[1] for _ in range(20)]
    assert max(held) == -1.0  # a hold is never crept over
    stop = np.zeros((10, 2))  # a plan that stays: the creep rule still frees it once the hold ends
    assert max(ctrl.control(stop, speed_mps=0.0)[1] for _ in range(20)) > 0.0
    # a hold restarts the wait; a pause is not crept over either, but the time stood counts through it
    for pause, first_creep in ((False, 10), (True, 0)):
        ctrl.reset()
        assert max(ctrl.control(stop, speed_mps=0.0, hold=not pause, pause=pause)[1] for _ in range(20)) == -1.0
        after = [ctrl.control(stop, speed_mps=0.0)[1] for _ in range(20)]
        assert int(np.argmax(np.array(after) > 0.0)) == first_creep, (pause, after)


def test_pid_windowed_integral():
    pid = PID(1.0, 1.0, 0.0, window=4)
    outs = [pid.step(1.0) for _ in range(6)]
    assert outs[0] == pytest.approx(1.25) and outs[-1] == pytest.approx(2.0)


def test_pid_reset_on_sign_change_forgets_the_integral_of_the_other_side():
    plain, reset = PID(1.0, 1.0, 0.0, window=4), PID(1.0, 1.0, 0.0, window=4, reset_on_sign_change=True)
    for _ in range(4):
        assert plain.step(1.0) == reset.step(1.0)
    # the error flips: the plain integral still pulls the old way, the reset one restarts from -0.5
    assert plain.step(-0.5) == pytest.approx(-0.5 + (3 * 1.0 - 0.5) / 4)
    assert reset.step(-0.5) == pytest.approx(-0.5 + (-0.5) / 4)
    assert reset.step(-0.5) == pytest.approx(-0.5 + (-1.0) / 4)  # and accumulates again on the new side


def test_suites_are_fixed_by_code():
    quick = get_suite("quick")
    assert len(quick) >= 3
    longest6 = get_suite("longest6")
    assert len(longest6) == 36
    assert len({s.weather for s in longest6}) == 36, "longest6 routes must each have their own weather"
    assert {s.town for s in longest6} == {f"Town0{i}" for i in range(1, 7)}
    assert all(s.traffic == "dense" for s in longest6)
    assert sum(len(s.scenarios) for s in longest6) > 36
    assert any(sc.behind_parked_car for s in longest6 for sc in s.scenarios)
    assert sum(sc.kind == "lead_vehicle_brake" for s in longest6 for sc in s.scenarios) >= 36
    assert len(get_suite("train")) == 3200
    assert {s.town for s in get_suite("town0205")} == {"Town02", "Town05"}
    a, b = longest6[7].build_route(), longest6[7].build_route()
    np.testing.assert_array_equal(a.points, b.points)
    assert 900.0 <= a.length_m <= 2000.0
    with pytest.raises(ValueError, match="quick"):
        get_suite("nope")


def test_unknown_agent_and_scenario_are_rejected():
    with pytest.raises(ValueError, match="expert"):
        load_agent("teacher_that_does_not_exist")
    env = CatUrbanEnv(town="Town02", traffic="empty")
    with pytest.raises(ValueError, match="pedestrian_crossing"):
        env.reset(seed=0, options={"route": 0, "scenarios": (Scenario("meteor", 10.0),)})


def test_naive_follower_runs_red_lights_and_collides_where_the_expert_does_not():
    env = CatUrbanEnv(town="Town05", traffic="dense")
    kinds: dict[str, set] = {"route_follower": set(), "expert": set()}
    for r in range(3):
        for name in kinds:
            env.reset(seed=r, options={"route": r})
            agent = load_agent(name)
            agent.reset(env)
            info = drive(env, agent, max_ticks=3000)
            kinds[name] |= {i["kind"] for i in info["infractions"]}
            assert math.isfinite(info["route_completion"])
    assert {"red_light", "vehicle"} <= kinds["route_follower"]
    assert not {"red_light", "vehicle"} & kinds["expert"], kinds["expert"]


def test_corner_cutter_leaves_its_lanes_where_the_route_follower_does_not():
    env = CatUrbanEnv(town="Town02", traffic="empty", num_pedestrians=0)
    kinds = {}
    for name in ("route_follower", "corner_cutter"):
        agent = load_agent(name)
        env.reset(seed=0, options={"route": 0})
        info = drive(env, agent, max_ticks=3000)
        kinds[name] = {i["kind"] for i in info["infractions"]}
        assert info["route_completion"] > 99.0
    assert "outside_lane" in kinds["corner_cutter"] and "outside_lane" not in kinds["route_follower"]


def test_lane_keeper_deviates_from_a_route_that_turns_off_its_lane():
    env = CatUrbanEnv(town="Town02", traffic="empty", num_pedestrians=0)
    agent = load_agent("lane_keeper")
    env.reset(seed=0, options={"route": 1})
    agent.reset(env)
    info = drive(env, agent, max_ticks=3000)
    assert info["score"]["status"] == "route_deviation"
    assert any(i["kind"] == "route_deviation" for i in info["infractions"])


def test_plan_distances_speed_up_and_slow_down_towards_the_target():
    from policies.expert_plan import plan_distances_m

    up = plan_distances_m(0.0, 8.0, accel_mps2=2.0)
    np.testing.assert_allclose(up, 0.5 * 2.0 * (0.25 * np.arange(1, 11)) ** 2)  # 2.5 s at 2 m/s^2 stays under 8 m/s
    held = plan_distances_m(5.0, 5.0)
    np.testing.assert_allclose(np.diff(np.concatenate([[0.0], held])), 1.25)
    down = plan_distances_m(8.0, 0.0, decel_mps2=4.0)
    assert np.all(np.diff(down) >= 0.0)
    assert down[-1] == pytest.approx(8.0)  # stopped after 2 s: 8 m


def test_expert_plan_drives_the_experts_decisions_through_the_waypoint_controller():
    env = CatUrbanEnv(town="Town02", traffic="regular")
    env.reset(seed=0, options={"route": 0})
    agent = load_agent("expert_plan")
    agent.reset(env)
    braked = []
    info = drive(env, agent, each=lambda e, a: braked.append(a.info["brake"]))
    score = info["score"]
    assert score["status"] == "completed" and score["rc"] == 100.0 and score["ds"] == 100.0
    assert 0 < sum(braked) < len(braked)  # it stopped somewhere, for the expert's reasons
