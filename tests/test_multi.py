"""CatUrbanMulti-v0: PettingZoo API, egos seeing and hitting each other, traffic
reacting to every ego, agents leaving, determinism, bad input."""

import hashlib
import warnings

import gymnasium as gym
import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import parallel_api_test

from cat_gym.envs.multi import MULTI_ENV_ID, CatUrbanMultiEnv, register_multi
from cat_gym.world.geometry import world_to_ego
from cat_gym.world.routes import Route, training_route
from cat_gym.world.towns import load_town
from cat_gym.world.world import EGO_ACTOR_ID_BASE, World
from policies.route_follower import RouteFollower

VEHICLES_NOW = 6
"""BEV channel of the current vehicles (DESIGN section 4)."""


def make(**kw):
    kw.setdefault("town", "Town02")
    kw.setdefault("traffic", "regular")
    return CatUrbanMultiEnv(**kw)


def route_tail(route: Route, k: int) -> Route:
    """The route from its ``k``-th dense point on."""
    goals = np.unique(np.concatenate([[0], route.goal_index[route.goal_index > k] - k]))
    return Route(route.town, route.points[k:], route.yaw[k:], route.lane[k:], route.command[k:], goals)


def convoy(gap_m: int = 6, **kw):
    """Two egos on one route in an empty town, ego_1 ``gap_m`` ahead of ego_0, all lights green."""
    env = make(traffic="empty", sudden_crossings=False, num_agents=2, **kw)
    route = training_route(load_town("Town02"), 3)
    obs, _ = env.reset(seed=0, options={"routes": [route, route_tail(route, gap_m)]})
    lights = env.world.lights

    def update(t_s):
        lights.state = np.zeros_like(lights.state)
        return lights.state

    lights.update = update
    return env, obs


def bev_pixel(viewer: np.ndarray, xy: np.ndarray, size_px: int = 192, ppm: float = 5.0, offset_px: int = 40) -> tuple[int, int]:
    """(row, column) of a world point in the BEV of an ego at ``viewer`` [x, y, yaw]."""
    fwd, left = world_to_ego(xy, *viewer[:3])
    return round(size_px - offset_px - 0.5 - ppm * fwd), round(0.5 * size_px - 0.5 - ppm * left)


def test_parallel_api_test_passes():
    env = make(num_agents=2, num_pedestrians=10)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=40)
    messages = [str(w.message) for w in caught]
    # the API test's probe option is ignored with our warning; nothing else warns
    assert any("unknown reset option" in m for m in messages)
    assert [m for m in messages if "unknown reset option" not in m] == []


def test_registered_with_pettingzoo_idempotently():
    register_multi()
    register_multi()
    env = pettingzoo.make("parallel", MULTI_ENV_ID, town="Town02", traffic="empty", num_agents=3, max_cycles=50)
    assert isinstance(env, CatUrbanMultiEnv) and env.settings.max_steps == 50
    assert env.possible_agents == ["ego_0", "ego_1", "ego_2"] and env.metadata["name"] == MULTI_ENV_ID
    assert env.metadata["is_parallelizable"]
    obs, infos = env.reset(seed=1)
    assert set(obs) == set(infos) == set(env.agents) == set(env.possible_agents)
    for agent in env.agents:
        assert env.observation_space(agent) is env.observation_space(agent)
        assert env.action_space(agent) is env.action_space(agent)
        assert env.observation_space(agent).contains(obs[agent])
    # distinct routes whose starts lie apart
    starts = np.array([env.agent_state(a).route.points[0] for a in env.agents])
    gaps = np.linalg.norm(starts[:, None] - starts[None], axis=-1)[np.triu_indices(3, 1)]
    assert gaps.min() >= 12.0
    assert len({env.agent_state(a).route_name for a in env.agents}) == 3


def test_each_ego_sees_the_other_in_its_bev():
    env, obs = convoy(gap_m=6)
    assert env.world.traffic.count == 0  # every vehicle pixel is an ego
    e0, e1 = env.world.egos[0], env.world.egos[1]
    row, col = bev_pixel(e0, e1[:2])
    assert obs["ego_0"]["bev"][VEHICLES_NOW, row, col] == 255  # ego_1 ahead of ego_0
    row, col = bev_pixel(e1, e0[:2] + 1.0 * np.array([np.cos(e0[2]), np.sin(e0[2])]))
    assert obs["ego_1"]["bev"][VEHICLES_NOW, row, col] == 255  # ego_0's front behind ego_1
    # an ego is not drawn as a vehicle in its own BEV
    row, col = bev_pixel(e0, e0[:2])
    assert obs["ego_0"]["bev"][VEHICLES_NOW, row, col] == 0


def test_egos_driven_into_each_other_both_get_a_vehicle_collision():
    env, _ = convoy(gap_m=6)
    follower = RouteFollower()
    for _ in range(40):
        actions = {"ego_0": follower.act(env.agent_state("ego_0")), "ego_1": np.array([0.0, -1.0], np.float32)}
        *_, infos = env.step(actions)
        if infos["ego_0"]["infractions"]:
            break
    hits_0 = [r for r in infos["ego_0"]["infractions"] if r["kind"] == "vehicle"]
    hits_1 = [r for r in infos["ego_1"]["infractions"] if r["kind"] == "vehicle"]
    assert [r["actor_id"] for r in hits_0] == [EGO_ACTOR_ID_BASE + 1]
    assert [r["actor_id"] for r in hits_1] == [EGO_ACTOR_ID_BASE + 0]
    score = env.score_record("ego_1")
    assert score["is"] == pytest.approx(0.6 * (1 - score["outside_lane_pct"] / 100))


def test_background_vehicles_brake_for_every_ego():
    town = load_town("Town02")
    route = training_route(town, 3)
    w = World(town)
    far = training_route(town, 40).points[0]
    # ego 0 far away, ego 1 stands on the route; one vehicle comes up behind ego 1
    k = int(np.argmax(route.lane != route.lane[0])) - 3  # on the route's first lane, >= 20 m from its start
    assert k >= 20
    w.reset(np.random.default_rng(0), (*far, 0.0), 1, 0, extra_egos=[(*route.points[k], route.yaw[k])])
    w.lights.update = lambda t_s: w.lights.state  # keep the lights as they are
    w.lights.state[:] = 0
    tr = w.traffic
    m = w.ego_matches[1]
    tr.lane[0], tr.s[0], tr.speed[0], tr.cruise[0] = m.lane, m.s_m - 20.0, 6.0, 1.0
    tr.next_lane[0] = tr._choose_next(tr.lane[:1], np.random.default_rng(0))[0]
    tr._update_poses(first=True)
    start = tr.xy[0].copy()
    for _ in range(150):
        w.tick_many([(0.0, -1.0), (0.0, -1.0)])
        ahead = world_to_ego(w.egos[1, :2], tr.x[0], tr.y[0], tr.yaw[0])[0]
        assert ahead > 0.5 * (tr.length[0] + w.egos[1, 5])  # never runs into ego 1
    assert np.linalg.norm(tr.xy[0] - start) > 5.0 and tr.speed[0] < 0.2  # came up and stopped behind it


def test_one_ego_tick_many_is_tick_and_tick_needs_one_ego():
    town = load_town("Town02")
    route = training_route(town, 0)
    a, b = World(town), World(town)
    for w in (a, b):
        w.reset(np.random.default_rng(3), (*route.points[0], route.yaw[0]), 20, 10)
    for _ in range(30):
        a.tick(0.1, 0.5)
        b.tick_many([(0.1, 0.5)])
    np.testing.assert_array_equal(a.traffic.xy, b.traffic.xy)
    np.testing.assert_array_equal(a.ego, b.ego)
    a.reset(np.random.default_rng(3), (*route.points[0], route.yaw[0]), 20, 10, extra_egos=[(*route.points[20], route.yaw[20])])
    with pytest.raises(ValueError, match="tick_many"):
        a.tick(0.0, 0.0)


def _rollout_digest(seed: int, steps: int = 25) -> str:
    env = make(num_agents=3, traffic="dense")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(5)
    h = hashlib.sha256()
    for _ in range(steps):
        actions = {a: rng.uniform(-0.3, 1.0, size=2).astype(np.float32) for a in env.agents}
        obs, rewards, *_ = env.step(actions)
        for agent in sorted(obs):
            for key in sorted(obs[agent]):
                h.update(np.ascontiguousarray(obs[agent][key]).tobytes())
            h.update(np.float64(rewards[agent]).tobytes())
        if not env.agents:
            break
    return h.hexdigest()


def test_same_seed_same_actions_identical_observations():
    first = _rollout_digest(11)
    assert _rollout_digest(11) == first
    assert _rollout_digest(12) != first


def test_bad_settings_raise_value_error():
    with pytest.raises(ValueError, match="valid settings: .*num_agents"):
        make(num_agnets=2)
    for bad in (0, -1, 17, True, 2.0, "2"):
        with pytest.raises(ValueError, match="num_agents"):
            make(num_agents=bad)
    with pytest.raises(ValueError, match="teacher"):
        make(observation="lidar")
    with pytest.raises(ValueError, match="max_steps"):
        make(max_steps=0)
    with pytest.raises(ValueError, match="not both"):
        make(max_steps=10, max_cycles=10)
    with pytest.raises(ValueError, match="Town01"):
        make(town="Town99")
    with pytest.raises(ValueError):
        make(render_mode="human")
    with pytest.raises(ValueError, match="ego_0"):
        make().action_space("ego_7")


def test_bad_actions_raise_and_do_not_corrupt_state():
    env = make(num_agents=2)
    with pytest.raises(gym.error.ResetNeeded):
        env.step({"ego_0": np.zeros(2, np.float32), "ego_1": np.zeros(2, np.float32)})
    env.reset(seed=0)
    egos, t = env.world.egos.copy(), env.world.t
    good = np.zeros(2, np.float32)
    for actions, msg in (
        ({"ego_0": good, "ego_1": np.array([np.nan, 0.0])}, "ego_1: .*finite"),
        ({"ego_0": np.zeros(3), "ego_1": good}, "ego_0: .*shape"),
        ({"ego_0": "go", "ego_1": good}, "array"),
        ({"ego_0": good}, "no action .*ego_1"),
        ({"ego_0": good, "ego_1": good, "ego_5": good}, "not live"),
        ([good, good], "dict"),
    ):
        with pytest.raises(ValueError, match=msg):
            env.step(actions)
    np.testing.assert_array_equal(env.world.egos, egos)
    assert env.world.t == t
    _, _, _, _, infos = env.step({"ego_0": np.array([0.0, 5.0]), "ego_1": good})
    assert infos["ego_0"]["control"]["throttle"] == 1.0  # out of range is clipped


def test_a_failed_ego_leaves_agents_with_its_score_and_the_world():
    env, _ = convoy(gap_m=20)
    env.world.egos[1, :2] += np.array([0.0, 45.0])  # far off its route: route deviation
    idle = np.array([0.0, -1.0], np.float32)
    _, _, terminations, truncations, infos = env.step({"ego_0": idle, "ego_1": idle})
    assert terminations == {"ego_0": False, "ego_1": True} and truncations == {"ego_0": False, "ego_1": False}
    assert infos["ego_1"]["score"]["status"] == "route_deviation" and "score" not in infos["ego_0"]
    assert env.agents == ["ego_0"]
    # its car has left the world: ego_0 no longer sees it
    obs, _, _, _, _ = env.step({"ego_0": idle})
    assert EGO_ACTOR_ID_BASE + 1 not in env.world.history[-1].vehicle_id
    assert obs["ego_0"]["bev"][VEHICLES_NOW].max() == 0
    with pytest.raises(ValueError, match="not live"):
        env.step({"ego_0": idle, "ego_1": idle})


def test_max_steps_truncates_every_ego_and_ends_the_episode():
    env = make(num_agents=2, traffic="empty", max_steps=3, render_mode="rgb_array")
    env.reset(seed=2)
    actions = {a: np.array([0.0, 0.3], np.float32) for a in env.agents}
    for _ in range(3):
        _, _, terminations, truncations, infos = env.step(actions)
    assert truncations == {"ego_0": True, "ego_1": True} and not any(terminations.values())
    assert all(infos[a]["score"]["status"] == "failed" for a in infos)
    assert env.agents == []
    frame = env.render()
    assert frame.shape == (192, 192, 3) and frame.dtype == np.uint8 and frame.std() > 5
    with pytest.raises(gym.error.ResetNeeded):
        env.step({})


@pytest.mark.parametrize("mode", ["student", "both"])
def test_student_observations(mode):
    pytest.importorskip("cat_gym.sensors.camera")
    env = make(num_agents=2, observation=mode, camera_size=(96, 54), traffic="empty")
    obs, _ = env.reset(seed=0)
    keys = {"rgb_left", "rgb_front", "rgb_right", "goal", "command", "speed"} | ({"bev"} if mode == "both" else set())
    for agent in env.agents:
        assert set(obs[agent]) == keys
        assert obs[agent]["rgb_front"].shape == (3, 54, 96)
        assert env.observation_space(agent).contains(obs[agent])
    obs, *_ = env.step({a: np.zeros(2, np.float32) for a in env.agents})
    assert env.observation_space("ego_1").contains(obs["ego_1"])


def test_each_ego_sees_the_other_in_its_cameras():
    camera = pytest.importorskip("cat_gym.sensors.camera")
    env, obs = convoy(gap_m=8, observation="both", camera_size=(96, 54))
    front = obs["ego_0"]["rgb_front"]
    renderer = camera.CameraRenderer(env.world.town, size=(96, 54))
    np.testing.assert_array_equal(renderer.render([env.world.snapshot(0)])["rgb_front"], front)
    env.world.remove_ego(1)
    without = renderer.render([env.world.snapshot(0)])["rgb_front"]
    assert (front != without).any(axis=0).mean() > 0.02  # ego_1 fills part of ego_0's front view


def test_weather_and_camera_rig_reach_the_cameras_as_in_the_single_agent_env():
    """The multi-agent cameras honour the camera_rig setting, the weather setting, reset(options={"weather"}) and
    set_weather, and see what CatUrban-Student-v0 sees with the same settings, route and seed."""
    import cat_gym  # noqa: F401

    rig = {"fov_deg": 90.0, "pitch_deg": 5.0}
    kw = dict(town="Town02", traffic="empty", camera_size=(64, 36), camera_rig=rig, weather="WetSunset")
    multi = make(num_agents=1, observation="student", route=3, **kw)
    single = gym.make("CatUrban-Student-v0", route=3, **kw)
    obs_multi, _ = multi.reset(seed=4)
    obs_single, _ = single.reset(seed=4)
    np.testing.assert_array_equal(obs_multi["ego_0"]["rgb_front"], obs_single["rgb_front"])
    obs_multi, _ = multi.reset(seed=4, options={"weather": "ClearNight"})
    obs_single, _ = single.reset(seed=4, options={"weather": "ClearNight"})
    np.testing.assert_array_equal(obs_multi["ego_0"]["rgb_left"], obs_single["rgb_left"])
    multi.set_weather("HardRainNoon")
    single.unwrapped.set_weather("HardRainNoon")
    step_multi = multi.step({"ego_0": np.zeros(2, np.float32)})[0]["ego_0"]
    step_single = single.step(np.zeros(2, np.float32))[0]
    np.testing.assert_array_equal(step_multi["rgb_right"], step_single["rgb_right"])
    assert multi.score_record("ego_0")["weather"] == "HardRainNoon"
    with pytest.raises(ValueError, match="ClearNoon"):
        multi.set_weather("Sunny")
