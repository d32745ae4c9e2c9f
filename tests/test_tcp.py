"""The TCP-like baseline: the fusion rule on hand-made steer histories, the model's shapes per
preset, its loss, a few steps, a training run, its checkpoint and the ``tcp`` agent."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from baselines.tcp.agent import TcpAgent, controller_waypoints, load_tcp
from baselines.tcp.fusion import Fusion, fuse, is_turning
from baselines.tcp.losses import tcp_loss, tcp_waypoints
from baselines.tcp.model import Tcp, TcpConfig, action_mean
from baselines.tcp.train import TcpTask, TcpTrainConfig, train_tcp
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.criteria.scoring import ROUTE_STATUSES
from cat_gym.training.common import load_checkpoint
from conftest import few_steps

SMALL = {"encoder_width": 8, "hidden_dim": 32, "measurement_dim": 16}

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_turning_means_more_than_10_of_the_last_20_steers_above_0_1():
    assert not is_turning([0.5] * 10 + [0.0] * 10)
    assert is_turning([0.0] * 9 + [-0.5] * 11)  # either direction counts
    assert not is_turning([0.5] * 11 + [0.0] * 20)  # only the last 20 count
    assert not is_turning([0.1] * 20)  # "exceed": 0.1 itself does not
    control, trajectory = np.array([1.0, 1.0]), np.array([0.0, -1.0])
    np.testing.assert_allclose(fuse(control, trajectory, turning=True), [0.7, 0.4], atol=1e-6)
    np.testing.assert_allclose(fuse(control, trajectory, turning=False), [0.3, -0.4], atol=1e-6)
    fusion = Fusion()
    for _ in range(11):
        fusion(np.array([0.5, 0.0]), np.array([0.5, 0.0]))
    assert is_turning(fusion.steers)
    np.testing.assert_allclose(fusion(control, trajectory), [0.7, 0.4], atol=1e-6)  # now fused as in a turn
    fusion.reset()
    np.testing.assert_allclose(fusion(control, trajectory), [0.3, -0.4], atol=1e-6)


def test_the_trajectory_is_spaced_for_the_shared_controller():
    out = controller_waypoints(np.array([[2.0, 0.0], [4.0, 1.0]]))
    np.testing.assert_allclose(out, [[1.0, 0.0], [2.0, 0.0], [3.0, 0.5], [4.0, 1.0]])


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_the_model_has_the_shapes_of_its_preset(preset):
    cfg = TcpConfig.from_preset(preset)
    assert cfg.camera_rig["fov_deg"] == 100.0 and cfg.env_settings()["camera_size"] == cfg.camera_size
    model = Tcp(cfg).eval()
    width, height = cfg.camera_size
    with torch.no_grad():
        out = model(torch.randint(0, 256, (2, 3, height, width), dtype=torch.uint8), torch.tensor([3.0, 0.0]), torch.randn(2, 2),
                    torch.tensor([3, 0]))
    assert out["waypoints"].shape == (2, 4, 2) and out["beta"].shape == (2, 4, 2, 2) and out["speed"].shape == (2,)
    assert torch.all(out["beta"] > 1.0)  # unimodal Betas
    actions = action_mean(out["beta"])
    assert torch.all(actions.abs() < 1.0)
    with pytest.raises(ValueError, match="rgb_front"):
        model(torch.zeros(1, 3, 10, 10), torch.zeros(1), torch.zeros(1, 2), torch.zeros(1, dtype=torch.long))
    with pytest.raises(ValueError, match="unknown tcp setting"):
        TcpConfig.from_preset(preset, wheels=4)


def test_the_loss_is_zero_for_a_perfect_prediction():
    waypoints = torch.arange(20.0).view(1, 10, 2)
    batch = {"waypoints": waypoints, "action": torch.tensor([[0.2, -0.5]]), "future_actions": torch.tensor([[[0.0, 0.5]] * 3]),
             "speed": torch.tensor([[4.0]])}
    def beta_for(a):  # a Beta pair whose mean maps to action a
        p = (a + 1.0) / 2.0
        return torch.stack([2.0 * p, 2.0 * (1.0 - p)], -1)
    perfect = {"waypoints": tcp_waypoints(waypoints, 4), "speed": torch.tensor([4.0]),
               "beta": torch.stack([beta_for(batch["action"][0])] + [beta_for(batch["future_actions"][0, k]) for k in range(3)])[None]}
    assert tcp_waypoints(waypoints, 4)[0, 0].tolist() == [2.0, 3.0]  # the 0.5 s waypoint
    losses = tcp_loss(perfect, batch)
    assert float(losses["total"]) == pytest.approx(0.0, abs=1e-5)
    off = {**perfect, "speed": torch.tensor([5.0])}
    assert float(tcp_loss(off, batch)["speed"]) == pytest.approx(1.0)
    # the RL terms: zero for the expert's own latent and value, each weighted into the total
    latent, value = torch.tensor([[1.0, -2.0]]), torch.tensor([30.0])
    with_rl = {**perfect, "rl_latent": latent, "rl_value": value}
    assert float(tcp_loss(with_rl, batch, latent, 0.05, value, 0.001)["total"]) == pytest.approx(0.0, abs=1e-5)
    losses = tcp_loss({**with_rl, "rl_value": torch.tensor([20.0])}, batch, latent, 0.05, value, 0.001)
    assert float(losses["value"]) == pytest.approx(100.0) and float(losses["total"]) == pytest.approx(0.1, abs=1e-5)
    with pytest.raises(ValueError, match="rl_value head"):
        tcp_loss(perfect, batch, rl_value=value)


def test_a_few_steps_lower_the_tcp_loss(quick_logs):
    torch.manual_seed(0)
    task = TcpTask(TcpTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL))
    batch, losses = few_steps(task, steps=15)
    assert batch["future_actions"].shape == (12, 3, 2) and torch.isfinite(batch["future_actions"]).all()
    assert losses[-1]["total"] < 0.7 * losses[0]["total"] and losses[-1]["waypoint"] < losses[0]["waypoint"]
    task.close()


def test_a_tcp_checkpoint_made_before_the_latent_head_starts_a_run():
    """The shipped checkpoint predates rl_latent_dim and feature_weight: it holds their defaults, so it may --init a run."""
    from cat_gym.training.common import config_differences, field_defaults

    ckpt = load_checkpoint("policies/checkpoints/tcp_cpu.pt", kind="tcp")
    assert "rl_latent_dim" not in ckpt["model_config"] and "feature_weight" not in ckpt["train_config"]["identity"]
    task = TcpTask(TcpTrainConfig(data="unused", preset=ckpt["train_config"]["preset"]))
    assert config_differences(ckpt["model_config"], task.model_config(), field_defaults(task.model_cfg)) == []
    assert config_differences(ckpt["model_config"], task.model_config()) == ["rl_latent_dim: None -> 0"]
    assert config_differences({}, {"a": 1}, {"a": 1}) == [] and config_differences({}, {"a": 2}, {"a": 1}) == ["a: None -> 2"]


def test_the_feature_and_value_losses_pull_the_joint_feature_towards_the_rl_experts(quick_logs):
    """With ``rl_expert`` the samples also carry that expert's BEV; the targets are its features extractor and its critic on
    that BEV and its own state vector (the speed and the action of the tick before), and a few steps lower both terms."""
    from baselines.rl_expert.agent import SHIPPED_CHECKPOINT
    from baselines.rl_expert.env import state_vector

    torch.manual_seed(0)
    task = TcpTask(TcpTrainConfig(data=str(quick_logs), out="unused", workers=0, model=SMALL, rl_expert=str(SHIPPED_CHECKPOINT),
                                  feature_weight=1.0, value_weight=0.01))  # (TCP's 0.05 and 0.001 move them slowly in a few steps)
    assert task.model_cfg.rl_latent_dim == task.rl_features.features_dim and task.loss_names[-2:] == ("feature", "value")
    batch, losses = few_steps(task, steps=45)
    assert tuple(batch["bev"].shape[1:]) == (15, 64, 64) and "rgb_front" in batch
    assert losses[-1]["feature"] < 0.8 * losses[0]["feature"] and losses[-1]["value"] < 0.95 * losses[0]["value"]
    k = 5
    state = torch.from_numpy(state_vector(float(batch["speed"][k]), batch["previous_action"][k].numpy()))[None]
    latent, value = task.rl_targets(batch)
    torch.testing.assert_close(latent[k : k + 1], task.rl_features({"bev": batch["bev"][k : k + 1], "state": state}))
    # the value is the expert's own critic, as its PPO updates compute it (SB3's evaluate_actions)
    expected, _, _ = task.rl_policy.evaluate_actions({"bev": batch["bev"][k : k + 1], "state": state}, torch.zeros(1, 2))
    torch.testing.assert_close(value[k : k + 1], expected.reshape(1))
    task.close()
    from cat_gym.data.dataset import SceneLogDataset

    logs = SceneLogDataset(quick_logs, observation="teacher", preset="cpu")
    np.testing.assert_array_equal(logs.sample(0, 7)["previous_action"], logs.sample(0, 6)["action"])
    assert (logs.sample(0, 0)["previous_action"] == 0).all()
    logs.close()
    with pytest.raises(ValueError, match="rl_expert"):
        TcpTrainConfig(data=str(quick_logs), rl_expert="no/such.zip").resolved()
    with pytest.raises(ValueError, match="--rl-expert"):
        TcpTrainConfig(data=str(quick_logs), model={"rl_latent_dim": 8}).resolved()


def test_a_tcp_run_writes_a_checkpoint_that_drives_a_quick_route(quick_logs, tmp_path):
    import shutil

    from baselines.rl_expert.agent import SHIPPED_CHECKPOINT
    from baselines.rl_expert.export import export

    rl_zip = shutil.copyfile(SHIPPED_CHECKPOINT, tmp_path / "rl.zip")
    cfg = TcpTrainConfig(data=str(quick_logs), out=str(tmp_path / "run"), epochs=1, samples_per_epoch=64, val_samples=32, batch_size=16,
                         workers=0, model=SMALL, rl_expert=str(rl_zip))
    summary = train_tcp(cfg, progress=False)
    assert {"train_waypoint", "train_control", "train_speed", "train_feature", "train_value", "val_ade_m", "val_action_l1"} <= set(summary["history"][0])
    ckpt = load_checkpoint(f"{cfg.out}/best.pt", kind="tcp")
    assert ckpt["command"].startswith("cat-gym train tcp") and "--rl-expert" in ckpt["command"]
    assert ckpt["data"]["rl_expert"] == str(rl_zip) and len(ckpt["data"]["rl_expert_sha256"]) == 64
    export(SHIPPED_CHECKPOINT, rl_zip)  # the same weights written again: another file under the run's path
    with pytest.raises(ValueError, match="rl_expert_sha256"):
        train_tcp(TcpTrainConfig(**{**cfg.__dict__, "epochs": 2}), progress=False)
    model, _ = load_tcp(f"{cfg.out}/best.pt")
    assert model.cfg.hidden_dim == SMALL["hidden_dim"]
    agent = TcpAgent(checkpoint=f"{cfg.out}/best.pt")
    assert agent.env_settings["camera_rig"]["fov_deg"] == 100.0
    with pytest.raises(ValueError, match="rgb_front"):
        agent.act(None, {"bev": np.zeros((21, 96, 96), np.uint8)})
    # lockstep: one forward pass for several routes gives each the actions it gets alone
    rng = np.random.default_rng(0)
    width, height = agent.config.camera_size
    observations = [{"rgb_front": rng.integers(0, 256, (3, height, width), dtype=np.uint8), "speed": np.array([s], np.float32),
                     "goal": np.array([20.0, g], np.float32), "command": c} for s, g, c in ((0.0, 0.0, 3), (6.0, -8.0, 1), (3.0, 5.0, 4))]
    together, alone = [agent.spawn() for _ in observations], [agent.spawn() for _ in observations]
    for _ in range(3):
        batched = TcpAgent.act_batch(together, observations)
        for twin, obs, action in zip(alone, observations, batched):
            np.testing.assert_array_equal(twin.act(None, obs), action)
    assert together[0].controller is not together[1].controller and together[0].fusion is not together[1].fusion
    results = evaluate(EvalConfig(agent="tcp", checkpoint=f"{cfg.out}/best.pt", suite="quick", routes=[0], out=str(tmp_path / "ev")),
                       progress=False)
    assert results["routes"][0]["status"] in ROUTE_STATUSES and results["routes"][0]["status"] != "failed"


def test_the_training_bench_measures_tcp_without_a_reference(quick_logs):
    from cat_gym.training.bench import TrainBenchConfig, run_train_bench

    result = run_train_bench(TrainBenchConfig(kind="tcp", data=str(quick_logs), batches=2, batch_size=8, threads=1, workers=0,
                                              precision="fp32"), progress=False)
    assert result["kind"] == "tcp" and result["samples_per_s"] > 0 and result["model_samples_per_s"] > 0
    assert result["gflop_per_sample"] > 0 and result["reference"] is None and "model_speedup" not in result


def test_the_shipped_tcp_checkpoint_drives_a_quick_route_to_its_end(tmp_path):
    """policies/checkpoints/tcp_cpu.pt (results/tcp/README.md) on quick route 3, repetition 0: it completed all four quick
    routes when shipped (DS 22.4 over them, 45.6 on this one: it runs red lights)."""
    from baselines.tcp.agent import SHIPPED_CHECKPOINT

    ckpt = torch.load(SHIPPED_CHECKPOINT, weights_only=True)
    assert ckpt["kind"] == "tcp" and ckpt["command"].startswith("cat-gym train tcp --data data/train")
    results = evaluate(EvalConfig(agent="tcp", suite="quick", routes=[3], out=str(tmp_path / "ev"), agent_kwargs={"forward_batch": 1}),
                       progress=False)
    record = results["routes"][0]
    assert record["status"] == "completed" and record["rc"] == 100.0, record
    assert results["provenance"]["checkpoint"] == "tcp_cpu.pt"
