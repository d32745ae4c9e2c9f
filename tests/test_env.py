"""CatUrban-Teacher-v0: API conformance, determinism, bad input (of the Student and Both ids too), learning."""

import hashlib
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.registration import register_envs
from policies.route_follower import RouteFollower


SINGLE_IDS = ("CatUrban-Teacher-v0", "CatUrban-Student-v0", "CatUrban-Both-v0")


def make(env_id: str = "CatUrban-Teacher-v0", **kw):
    kw.setdefault("town", "Town02")
    kw.setdefault("traffic", "regular")
    if env_id != "CatUrban-Teacher-v0":
        kw.setdefault("preset", "cpu")
    return gym.make(env_id, **kw)


def test_observation_matches_the_contract():
    env = make(town="Town05", traffic="dense")
    obs, info = env.reset(seed=0)
    assert obs["bev"].shape == (21, 192, 192) and obs["bev"].dtype == np.uint8
    assert obs["goal"].shape == (2,) and obs["goal"].dtype == np.float32
    assert obs["speed"].shape == (1,) and obs["speed"].dtype == np.float32
    assert 0 <= int(obs["command"]) < 6
    assert env.observation_space.contains(obs)
    # dense Town05 fills every spawn point: at least 100 vehicles and 30 pedestrians
    assert info["num_vehicles"] >= 100 and info["num_pedestrians"] >= 30
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert set(info["control"]) == {"throttle", "steer", "brake"}
    assert 0.0 <= info["route_completion"] <= 100.0
    # the road under the ego is drawn, the route lies ahead of it
    bev = obs["bev"]
    assert bev[0, 150:155, 94:99].min() == 255
    assert bev[1, 100:150, 80:112].max() == 255


@pytest.mark.parametrize("preset, channels", [("basic", 5), ("history", 15), ("forecast", 20), ("full", 21)])
def test_bev_presets(preset, channels):
    env = make(bev_channels=preset, bev_size=96, pixels_per_meter=2.5, traffic="empty")
    obs, _ = env.reset(seed=1)
    assert obs["bev"].shape == (channels, 96, 96)
    assert env.observation_space["bev"].shape == (channels, 96, 96)


def test_gymnasium_and_sb3_env_checkers():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = make()
    gym_check(env.unwrapped, skip_render_check=True)
    sb3_check(make(), warn=False)


def _rollout_digest(seed: int, steps: int = 40) -> str:
    env = make(town="Town05", traffic="dense")
    obs, _ = env.reset(seed=seed)
    h = hashlib.sha256()
    actions = np.random.default_rng(123).uniform(-0.3, 1.0, size=(steps, 2)).astype(np.float32)
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        for key in sorted(obs):
            h.update(np.ascontiguousarray(obs[key]).tobytes())
        h.update(np.float64(reward).tobytes())
        if terminated or truncated:
            break
    return h.hexdigest()


def test_same_seed_same_actions_bit_identical_also_in_another_process():
    first = _rollout_digest(7)
    assert _rollout_digest(7) == first
    assert _rollout_digest(8) != first
    code = textwrap.dedent(
        """
        import sys
        sys.path.insert(0, "tests")
        from test_env import _rollout_digest
        print(_rollout_digest(7))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=".")
    assert out.stdout.strip().splitlines()[-1] == first


def test_reset_without_settings_draws_town_and_route_from_seed():
    env = gym.make("CatUrban-Teacher-v0", traffic="empty")
    towns = set()
    for seed in range(6):
        _, info = env.reset(seed=seed)
        towns.add(info["town"])
    assert len(towns) > 1
    _, a = env.reset(seed=3)
    _, b = env.reset(seed=3)
    assert a["town"] == b["town"] and a["route_length_m"] == b["route_length_m"]


def test_registration_is_idempotent():
    register_envs()
    register_envs()
    assert "CatUrban-Teacher-v0" in gym.registry


@pytest.mark.parametrize("env_id", SINGLE_IDS)
def test_bad_settings_raise_value_error_naming_valid_keys(env_id):
    with pytest.raises(ValueError, match="valid settings: .*town"):
        make(env_id, twon="Town01")
    with pytest.raises(ValueError, match="Town01"):
        make(env_id, town="Town99")
    with pytest.raises(ValueError, match="empty"):
        make(env_id, traffic="heavy")
    with pytest.raises(ValueError, match="basic"):
        make(env_id, bev_channels="everything")
    with pytest.raises(ValueError, match="ClearNoon"):
        make(env_id, weather="Sunny")
    with pytest.raises(ValueError, match="bev_size"):
        make(env_id, bev_size=-3)
    with pytest.raises(ValueError, match="camera_size"):
        make(env_id, camera_size=(8, 8))
    with pytest.raises(ValueError, match="camera_rig"):
        make(env_id, camera_rig={"fov_deg": 200.0})
    with pytest.raises(ValueError, match="render_mode"):
        make(env_id, render_mode="ansi")
    env = make(env_id)
    with pytest.raises(ValueError, match="unknown reset option"):
        env.reset(seed=0, options={"wether": "ClearNoon"})
    with pytest.raises(ValueError, match="ClearNoon"):
        env.reset(seed=0, options={"weather": "Sunny"})


@pytest.mark.parametrize("env_id", SINGLE_IDS)
def test_bad_actions_raise_and_do_not_corrupt_state(env_id):
    env = make(env_id)
    with pytest.raises(gym.error.ResetNeeded):
        env.unwrapped.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    before = env.unwrapped.world.ego.copy()
    t_before, index_before = env.unwrapped.world.t, env.unwrapped.tracker.index
    for bad, msg in ((np.array([np.nan, 0.0]), "finite"), (np.array([0.0, np.inf]), "finite"), (np.zeros(3), "shape"), ("go", "real numbers"),
                     ([True, False], "real numbers"), (None, "real numbers"), (np.zeros((1, 2)), "shape")):
        with pytest.raises(ValueError, match=msg):
            env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.world.ego, before)
    assert env.unwrapped.world.t == t_before and env.unwrapped.tracker.index == index_before
    # out of range is clipped: full throttle
    _, _, _, _, info = env.unwrapped.step(np.array([0.0, 5.0]))
    assert info["control"]["throttle"] == 1.0 and info["control"]["brake"] == 0.0


def test_render_rgb_array_colour_bev():
    env = make(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (192, 192, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # not a blank image


def all_green(env):
    lights = env.unwrapped.world.lights

    def update(t_s):
        lights.state = np.zeros_like(lights.state)
        return lights.state

    lights.update = update


def test_route_follower_completes_an_empty_route_with_full_score():
    env = make(traffic="empty", route=2)
    obs, info = env.reset(seed=0)
    all_green(env)  # the naive follower ignores lights
    agent = RouteFollower()
    for _ in range(int(info["route_length_m"] * 0.8 / 0.1)):
        obs, reward, terminated, truncated, info = env.step(agent.act(env))
        if terminated:
            break
    score = info["score"]
    assert score["status"] == "completed" and score["rc"] == 100.0
    assert score["is"] == pytest.approx(1.0) and score["ds"] == pytest.approx(100.0)
    assert score["driven_m"] == pytest.approx(score["length_m"], rel=0.1)


def test_sb3_ppo_learns_on_the_env_unchanged():
    from stable_baselines3 import PPO

    env = make(traffic="empty")
    model = PPO("MultiInputPolicy", env, n_steps=32, batch_size=16, n_epochs=1, verbose=0, seed=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=64)
    # the updates used the env's observations and rewards: the rollout holds the BEV and the shaped reward ...
    buffer = model.rollout_buffer
    assert buffer.observations["bev"].shape == (32, 21, 192, 192) and buffer.observations["bev"].max() > 0
    assert np.isfinite(buffer.rewards).all() and np.abs(buffer.rewards).sum() > 0
    # ... and moved the policy (a learner that never stepped would leave every weight as it was)
    changed = [not torch.equal(a, b.detach()) for a, b in zip(before, model.policy.parameters())]
    assert sum(changed) > len(changed) // 2
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (2,) and np.isfinite(action).all()


def test_vector_envs_in_worker_processes():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # the "module:id" form makes forkserver/spawn workers import cat_gym, which registers the ids
    venv = make_vec_env("cat_gym:CatUrban-Teacher-v0", n_envs=2, vec_env_cls=SubprocVecEnv, env_kwargs=dict(town="Town02", traffic="empty"))
    try:
        obs = venv.reset()
        assert obs["bev"].shape == (2, 21, 192, 192)
        obs, reward, done, info = venv.step(np.zeros((2, 2), dtype=np.float32))
        assert reward.shape == (2,) and "route_completion" in info[0]
    finally:
        venv.close()
    genv = gym.make_vec("CatUrban-Teacher-v0", num_envs=2, vectorization_mode="async", town="Town02", traffic="empty")
    try:
        obs, _ = genv.reset(seed=0)
        obs, *_ = genv.step(genv.action_space.sample())
        assert obs["bev"].shape == (2, 21, 192, 192)
    finally:
        genv.close()
