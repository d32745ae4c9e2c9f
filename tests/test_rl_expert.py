"""The Roach-like RL expert: its Beta distribution, policy, env, vectorised env, trainer and agent."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from baselines.rl_expert.config import RLTrainConfig
from baselines.rl_expert.distribution import BetaDistribution, BetaPolicy, beta_mode
from baselines.rl_expert.env import VAL_ROUTE_START, make_rl_env, state_vector, val_positions
from cat_gym.benchmark.suites import get_suite


def test_beta_log_prob_and_entropy_match_torch():
    torch.manual_seed(0)
    params = torch.randn(64, 4) * 2.0
    for offset in (0.0, 1.0):
        dist = BetaDistribution(2, offset).proba_distribution(params)
        a = torch.rand(64, 2) * 1.98 - 0.99
        reference = torch.distributions.Beta(dist.alpha, dist.beta)
        expected = (reference.log_prob((a + 1.0) / 2.0) - math.log(2.0)).sum(-1)
        torch.testing.assert_close(dist.log_prob(a), expected, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(dist.entropy(), (reference.entropy() + math.log(2.0)).sum(-1), rtol=1e-4, atol=1e-4)
        assert (dist.alpha >= offset).all() and (dist.beta >= offset).all()


def test_beta_samples_lie_in_the_action_box_and_the_mode_is_the_density_peak():
    torch.manual_seed(1)
    dist = BetaDistribution(2, 0.0).proba_distribution(torch.randn(2000, 4) * 3.0)
    samples = dist.sample()
    assert samples.shape == (2000, 2) and samples.min() >= -1.0 and samples.max() <= 1.0
    assert torch.isfinite(dist.log_prob(samples)).all()  # also at samples that round to the edges
    alpha, beta = torch.tensor([3.0, 0.5, 2.0, 0.7]), torch.tensor([2.0, 2.0, 0.5, 0.9])
    torch.testing.assert_close(beta_mode(alpha, beta), torch.tensor([2.0 / 3.0, 0.0, 1.0, 0.5]))
    # the mode maximises the density where both concentrations exceed 1
    dist = BetaDistribution(1, 1.0).proba_distribution(torch.tensor([[0.3, -0.8]]))
    grid = torch.linspace(-0.999, 0.999, 4001)[:, None]
    peak = grid[dist.log_prob(grid).argmax()]
    assert abs(float(dist.mode()[0, 0] - peak)) < 2e-3
    assert dist.get_actions(deterministic=True).shape == (1, 1)


class TargetSpeed(gym.Env):
    """A toy task: the acceleration (action[1]) changes the speed by 0.5 a per step; the reward
    is Roach's speed term 1 - |v - 6| / 6 (steer, action[0], does nothing)."""

    observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.v, self.t = float(self.np_random.uniform(0.0, 10.0)), 0
        return np.array([self.v / 10.0], np.float32), {}

    def step(self, action):
        self.v = float(np.clip(self.v + 0.5 * float(action[1]), 0.0, 12.0))
        self.t += 1
        return np.array([self.v / 10.0], np.float32), 1.0 - abs(self.v - 6.0) / 6.0, False, self.t >= 50, {}


def _mean_reward(model, episodes: int = 10) -> float:
    env, total = TargetSpeed(), 0.0
    for k in range(episodes):
        obs, _ = env.reset(seed=100 + k)
        for _ in range(50):
            action = env.action_space.sample() if model is None else model.predict(obs, deterministic=True)[0]
            obs, reward, _, _, _ = env.step(action)
            total += reward
    return total / (50 * episodes)


def test_ppo_with_the_beta_policy_learns_a_target_speed():
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = TargetSpeed()
    env.action_space.seed(0)
    random = _mean_reward(None)
    model = PPO(BetaPolicy, env, n_steps=256, batch_size=64, n_epochs=5, learning_rate=3e-3, gamma=0.9, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    model.learn(6000)
    learned = _mean_reward(model)
    assert random < 0.6 and learned > 0.85, (random, learned)


def test_rl_env_observation_and_roach_endings():
    env = make_rl_env("cpu", "empty", seed=3, max_lateral_m=3.5, blocked_s=2.0)
    obs, _ = env.reset(seed=0)
    assert obs["bev"].shape == (15, 64, 64) and obs["bev"].dtype == np.uint8
    np.testing.assert_allclose(obs["state"], state_vector(0.0, (0.0, 0.0)))
    assert env.observation_space.contains(obs)
    # standing still ends the episode after blocked_s, with Roach's terminal -1
    for k in range(30):
        obs, reward, terminated, truncated, info = env.step(np.array([0.0, -1.0], np.float32))
        if terminated:
            break
    assert terminated and info["rl_ending"] == "blocked" and k == 19 and reward < -0.5
    assert info["score"]["status"] == "failed"
    np.testing.assert_allclose(obs["state"][1:], [0.0, -1.0])
    # full lock at full throttle leaves the route by more than 3.5 m (or hits the kerb first)
    env.reset()
    for _ in range(300):
        obs, reward, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))
        if terminated:
            break
    assert terminated and info["rl_ending"] in ("lateral", "collision")
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
    env.close()


def test_training_routes_leave_the_validation_routes_out():
    env = make_rl_env("cpu", "empty", seed=0)
    drawn = set()
    for _ in range(40):
        env.reset()
        drawn.add(int(env.unwrapped.route_name.split("/")[1]))
    assert max(drawn) < VAL_ROUTE_START and len(drawn) > 30
    specs = get_suite("train")
    held_out = [specs[p] for p in val_positions(2)]
    assert len(held_out) == 16 and all(s.training_index >= VAL_ROUTE_START for s in held_out)
    assert len({s.town for s in held_out}) == 8
    with pytest.raises(ValueError, match="per_town"):
        val_positions(11)
    env.close()


def test_grouped_subprocess_envs_match_in_process_envs():
    from stable_baselines3.common.vec_env import DummyVecEnv

    from baselines.rl_expert.train import _env_fn
    from baselines.rl_expert.vec_env import GroupedSubprocVecEnv

    fns = [_env_fn("cpu", "regular" if i % 2 else "empty", 10 + i, 3.5, 3.0) for i in range(3)]
    grouped, single = GroupedSubprocVecEnv(fns, workers=2), DummyVecEnv(fns)
    try:
        assert grouped.shares == [[0, 1], [2]] or grouped.shares == [[0], [1, 2]]
        for vec in (grouped, single):
            vec.seed(5)
        a, b = grouped.reset(), single.reset()
        rng = np.random.default_rng(0)
        ended = 0
        for _ in range(60):  # blocked after 3 s: every env ends and resets at least once
            actions = np.stack([[rng.uniform(-0.3, 0.3), rng.uniform(-1.0, -0.5)] for _ in range(3)]).astype(np.float32)
            grouped.step_async(actions)
            a, ra, da, ia = grouped.step_wait()
            b, rb, db, ib = single.step(actions)
            for key in a:
                np.testing.assert_array_equal(a[key], b[key])
            np.testing.assert_allclose(ra, rb)
            np.testing.assert_array_equal(da, db)
            for x, y in zip(ia, ib):
                if "terminal_observation" in y:
                    np.testing.assert_array_equal(x["terminal_observation"]["bev"], y["terminal_observation"]["bev"])
            ended += int(da.sum())
        assert ended >= 3
        assert grouped.get_attr("max_lateral_m", indices=[2]) == [3.5]
    finally:
        grouped.close()
        single.close()


def test_config_checks_name_the_field():
    with pytest.raises(ValueError, match="traffic"):
        RLTrainConfig(traffic="jams").resolved()
    with pytest.raises(ValueError, match="batch_size"):
        RLTrainConfig(envs=2, n_steps=8, batch_size=64).resolved()
    with pytest.raises(ValueError, match="gamma"):
        RLTrainConfig(gamma=1.5).resolved()
    with pytest.raises(ValueError, match="preset"):
        RLTrainConfig(preset="gpu").resolved()
    cfg = RLTrainConfig().resolved()
    assert (cfg.envs, cfg.workers, cfg.epochs) == (16, 0, 3)


def test_train_resume_and_drive(tmp_path, monkeypatch):
    """A tiny run validates and checkpoints, resumes to more steps, and its zip drives a route."""
    import baselines.rl_expert.env as rl_env
    from baselines.rl_expert.agent import RLExpertAgent, load_rl_expert
    from baselines.rl_expert.train import train_rl
    from cat_gym.benchmark.evaluate import EvalConfig, evaluate

    monkeypatch.setattr(rl_env, "val_positions", lambda per_town: [VAL_ROUTE_START, 400 + VAL_ROUTE_START])  # 2 of the 8 towns: quicker
    out = tmp_path / "rl"
    small = dict(out=str(out), envs=2, workers=0, n_steps=32, batch_size=64, epochs=1, val_every=64, traffic="empty", blocked_s=5.0)
    summary = train_rl(RLTrainConfig(steps=64, **small), progress=False)
    assert summary["steps"] == 64 and [c["steps"] for c in summary["curve"]] == [64]
    assert (out / "best.zip").is_file() and (out / "curve.png").is_file()
    curve = json.loads((out / "curve.json").read_text())
    assert curve["curve"][0]["routes"] == 2 and curve["val_positions"] == [390, 790] and "cat-gym train rl" in curve["command"]
    summary = train_rl(RLTrainConfig(steps=128, **small), progress=False)
    assert summary["steps"] == 128 and [c["steps"] for c in summary["curve"]] == [64, 128]
    model, meta = load_rl_expert(out / "last.zip")
    assert model.num_timesteps == 128 and meta["env_settings"]["bev_size"] == 64
    with pytest.raises(ValueError, match="other settings"):
        train_rl(RLTrainConfig(steps=192, **{**small, "gamma": 0.9}), progress=False)
    from baselines.rl_expert.export import export

    slim = export(out / "last.zip", tmp_path / "slim.zip")
    assert slim.stat().st_size < 0.5 * (out / "last.zip").stat().st_size
    # a new run from the export continues its step count; its curve starts with the export's weights (at the first step)
    grown = {**small, "out": str(tmp_path / "grown"), "init": str(slim)}
    with pytest.raises(ValueError, match="other settings: gamma 0.99"):
        train_rl(RLTrainConfig(steps=192, **{**grown, "gamma": 0.9}), progress=False)
    with pytest.raises(ValueError, match="128 steps already"):
        train_rl(RLTrainConfig(steps=128, **grown), progress=False)
    # the update's step sizes may change from the zip's (a fine-tune); they are what the new run trains and saves with
    summary = train_rl(RLTrainConfig(steps=192, **{**grown, "lr": 1e-4, "epochs": 2, "ent_coef": 0.005}), progress=False)
    assert summary["steps"] == 192 and [c["steps"] for c in summary["curve"]] == [130, 192]
    model, _ = load_rl_expert(tmp_path / "grown" / "last.zip")
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(1e-4) and model.lr_schedule(1.0) == pytest.approx(1e-4)
    assert model.n_epochs == 2 and model.ent_coef == 0.005
    agent = RLExpertAgent(checkpoint=str(slim))
    results = evaluate(EvalConfig(agent="rl_expert", suite="quick", routes=[0], checkpoint=str(slim), out=str(tmp_path / "ev")),
                       progress=False)
    assert len(results["routes"]) == 1 and results["provenance"]["checkpoint_sha256"]
    assert agent.observation == "teacher"


def test_load_refuses_files_that_are_not_rl_expert_zips(tmp_path):
    from baselines.rl_expert.agent import load_rl_expert

    junk = tmp_path / "junk.zip"
    junk.write_bytes(b"not a zip at all")
    with pytest.raises(ValueError, match="not an SB3 PPO zip"):
        load_rl_expert(junk)
    with pytest.raises(FileNotFoundError):
        load_rl_expert(tmp_path / "missing.zip")


def test_exploration_marks_the_steps_before_an_ending_and_pulls_the_policy_towards_the_suggestion(monkeypatch):
    from stable_baselines3.common.vec_env import DummyVecEnv

    import baselines.rl_expert.exploration as exploration
    from baselines.rl_expert.exploration import ExplorationRolloutBuffer, RoachPPO, exploration_kl
    from baselines.rl_expert.train import _env_fn

    space = spaces.Dict({"state": spaces.Box(-1.0, 1.0, (3,), np.float32)})
    buffer = ExplorationRolloutBuffer(8, space, spaces.Box(-1.0, 1.0, (2,), np.float32), n_envs=2)
    monkeypatch.setattr(exploration, "EXPLORATION_STEPS", 3)
    buffer.pos = 5
    buffer.mark(1, "blocked")
    buffer.mark(0, "completed")  # no suggestion for a success
    assert buffer.explore_mask[:, 1, 1].tolist() == [0, 0, 0, 1, 1, 1, 0, 0] and buffer.explore_mask[:, :, 0].sum() == 0
    assert buffer.explore_mask[:, 0].sum() == 0 and buffer.explore_alpha[4, 1, 1] == 2.5

    torch.manual_seed(0)
    env = DummyVecEnv([_env_fn("cpu", "empty", i, 3.5, 0.3) for i in range(2)])  # blocked after 0.3 s under 0.1 m/s: early and often
    model = RoachPPO(BetaPolicy, env, n_steps=64, batch_size=128, n_epochs=10, learning_rate=1e-3, ent_coef=0.0, vf_coef=0.0, exploration_coef=5.0,
                     seed=0, device="cpu", policy_kwargs={"features_extractor_kwargs": {}, "net_arch": [32]} | _small_extractor())
    model.learn(128)
    assert model.rollout_buffer.explore_mask[:, 1].sum() > 0 and model.rollout_buffer.explore_mask[:, 0].sum() == 0  # blocked: acceleration

    def kl() -> float:
        with torch.no_grad():
            values = []
            for data, alpha, beta, mask in model.rollout_buffer.get(128):
                model.policy.get_distribution(data.observations)
                values.append(float(exploration_kl(model.policy.action_dist, alpha, beta, mask)))
            return float(np.mean(values))

    before = kl()
    for _ in range(3):
        model.train()
    assert kl() < 0.5 * before
    env.close()


def _small_extractor() -> dict:
    from baselines.rl_expert.model import RoachCNN

    return {"features_extractor_class": RoachCNN, "features_extractor_kwargs": {"convs": ((4, 3, 4), (8, 3, 4)), "state_dims": (8,),
                                                                                 "fc_dims": (32,)}}


def test_a_run_made_before_a_setting_existed_resumes_while_that_setting_keeps_its_default():
    cfg = RLTrainConfig().resolved()
    old = {k: v for k, v in json.loads(json.dumps(cfg.identity())).items() if k != "exploration_coef"}
    assert cfg.matches(old) and cfg.matches(json.loads(json.dumps(cfg.identity())))
    assert not RLTrainConfig(exploration_coef=0.05).resolved().matches(old)
    assert not RLTrainConfig(gamma=0.9).resolved().matches(old) and not cfg.matches(None)


def test_every_sb3_path_sees_the_same_bev():
    """SB3's predict and value paths preprocess the BEV (uint8 / 255) before the extractor, its rollout and
    update paths hand it raw: both must give the same distribution and value."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from baselines.rl_expert.train import _env_fn

    torch.manual_seed(0)
    env = DummyVecEnv([_env_fn("cpu", "regular", 1, 3.5, 90.0)])
    from stable_baselines3 import PPO

    model = PPO(BetaPolicy, env, n_steps=8, batch_size=8, device="cpu", policy_kwargs=_small_extractor())
    obs = env.reset()
    tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
    assert tensors["bev"].dtype == torch.uint8 and tensors["bev"].max() > 0
    actions = torch.tensor([[0.1, -0.2]])
    with torch.no_grad():
        values, log_prob, _ = model.policy.evaluate_actions(tensors, actions)  # the update's path (raw uint8)
        dist = model.policy.get_distribution(tensors)  # predict's path (preprocessed)
        torch.testing.assert_close(dist.log_prob(actions), log_prob)
        torch.testing.assert_close(model.policy.predict_values(tensors), values)
    env.close()


def test_the_shipped_rl_expert_drives_quick_routes_above_its_floor(tmp_path):
    """policies/checkpoints/rl_expert_cpu.zip (results/rl_expert/README.md), loaded with PPO.load, on quick routes 0 (Town02)
    and 3 (Town05): when shipped it drove all four quick routes at DS 100; the floor is 80 on each."""
    from baselines.rl_expert.agent import SHIPPED_CHECKPOINT, load_rl_expert
    from cat_gym.benchmark.evaluate import EvalConfig, evaluate

    model, meta = load_rl_expert(SHIPPED_CHECKPOINT)
    assert meta["preset"] == "cpu" and model.num_timesteps >= 1_000_000
    results = evaluate(EvalConfig(agent="rl_expert", suite="quick", routes=[0, 3], out=str(tmp_path / "ev")), progress=False)
    assert results["provenance"]["checkpoint"] == "rl_expert_cpu.zip"
    for record in results["routes"]:
        assert record["status"] == "completed" and record["ds"] >= 80.0, record
