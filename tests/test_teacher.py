"""The privileged teacher: model shapes, behaviour-cloning training, checkpoints, the agent, open-loop metrics."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import torch

import cat_gym  # noqa: F401  (registers the environments)
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.benchmark.open_loop import (
    OpenLoopConfig,
    displacement_errors,
    evaluate_open_loop,
    lateral_gain,
    recovery_gain,
    stop_summary,
    trajectory_boxes,
    trajectory_collides,
    turn_summary,
    waypoint_ticks,
)
from cat_gym.benchmark.table import load_results, make_table
from cat_gym.cli import main
from cat_gym.criteria.scoring import ROUTE_STATUSES
from cat_gym.data.dataset import SceneLogDataset
from cat_gym.training.common import EpochSampler, atomic_torch_save, evenly_spaced, load_checkpoint, make_checkpoint
from cat_gym.training.teacher import TeacherTrainConfig, train_teacher
from cat_gym.world.geometry import box_corners
from policies.losses import brake_labels, teacher_bc_loss
from policies.teacher import GroupedGRU, Teacher, TeacherConfig, select_command
from policies.teacher_agent import TeacherAgent, TeacherRulesAgent, load_teacher

TINY = {"base_width": 8, "hidden_dim": 32, "speed_dim": 8, "goal_dim": 8, "command_dim": 4, "cast_hidden": 16, "refine_iterations": 2}
"""A teacher small enough for quick tests (the cpu preset's BEV, fewer channels)."""

FEATURE_SHAPES = {
    "paper": [(128, 24, 24), (256, 12, 12), (512, 6, 6)],  # CaT's teacher (REFERENCE.md)
    "cpu": [(32, 12, 12), (64, 6, 6), (128, 3, 3)],
}


@pytest.fixture(scope="module", autouse=True)
def _one_thread(one_torch_thread):
    yield


@pytest.fixture(scope="module")
def logs(quick_logs):
    """Two expert drives in Town02 (quick routes 0 and 1), as scene logs."""
    return quick_logs


def _batch(model_cfg: TeacherConfig, size: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {"bev": torch.randint(0, 256, (size, model_cfg.in_channels, model_cfg.bev_size, model_cfg.bev_size), dtype=torch.uint8, generator=g),
            "speed": torch.rand(size, 1, generator=g) * 8, "goal": torch.randn(size, 2, generator=g) * 20,
            "command": torch.randint(0, 6, (size,), generator=g)}


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_outputs_and_feature_maps_have_the_documented_shapes(preset):
    cfg = TeacherConfig.from_preset(preset, "full")
    model = Teacher(cfg).eval()
    batch = _batch(cfg, 2)
    with torch.no_grad():
        out = model(batch["bev"], batch["speed"], batch["goal"])
    refine = {"cpu": 2, "paper": 5}[preset]
    assert out["waypoints"].shape == (2, 6, 10, 2)
    assert out["first_pass"].shape == (2, 6, 10, 2)
    assert out["refinements"].shape == (refine, 2, 6, 10, 2)
    assert torch.equal(out["refinements"][-1], out["waypoints"])
    assert out["brake_logit"].shape == (2,)
    assert out["command_logits"].shape == (2, 6)
    assert out["embedding"].shape == (2, cfg.hidden_dim)
    assert [tuple(f.shape[1:]) for f in out["features"]] == FEATURE_SHAPES[preset] == model.feature_shapes()
    assert all(f.shape[0] == 2 for f in out["features"])


@pytest.mark.parametrize(("bev_channels", "channels"), [("basic", 5), ("history", 15), ("forecast", 20), ("full", 21)])
def test_the_four_privileged_rows_are_one_model_on_other_bev_channels(bev_channels, channels):
    cfg = TeacherConfig.from_preset("cpu", bev_channels, **TINY)
    assert cfg.in_channels == channels
    model = Teacher(cfg).eval()
    with torch.no_grad():
        out = model(torch.zeros(1, channels, 96, 96, dtype=torch.uint8), torch.zeros(1), torch.zeros(1, 2))
    assert out["waypoints"].shape == (1, 6, 10, 2)
    with pytest.raises(ValueError, match="bev must be"):
        model(torch.zeros(1, channels + 1, 96, 96, dtype=torch.uint8), torch.zeros(1), torch.zeros(1, 2))


def test_bad_settings_are_rejected_by_name():
    with pytest.raises(ValueError, match="bev_channels"):
        TeacherConfig.from_preset("cpu", "everything")
    with pytest.raises(ValueError, match="unknown teacher setting"):
        TeacherConfig.from_preset("cpu", "full", width=3)
    with pytest.raises(ValueError, match="base_width"):
        TeacherConfig.from_preset("cpu", "full", base_width=0)


def test_grouped_gru_is_six_independent_torch_grus():
    torch.manual_seed(0)
    grouped = GroupedGRU(3, 5, 7)
    x, h0 = torch.randn(3, 4, 10, 5), torch.randn(3, 4, 7)
    out = grouped(x.permute(2, 0, 1, 3), h0)
    for k in range(3):
        reference = torch.nn.GRU(5, 7, batch_first=True)
        with torch.no_grad():
            reference.weight_ih_l0.copy_(grouped.weight_ih[k].T)
            reference.weight_hh_l0.copy_(grouped.weight_hh[k].T)
            reference.bias_ih_l0.copy_(grouped.bias_ih[k, 0])
            reference.bias_hh_l0.copy_(grouped.bias_hh[k, 0])
        expected, _ = reference(x[k], h0[k : k + 1])
        torch.testing.assert_close(out[:, k].transpose(0, 1), expected, atol=1e-5, rtol=1e-5)
    constant = grouped(x[:, :, 0], h0, steps=10)
    torch.testing.assert_close(constant, grouped(x[:, :, 0].expand(10, -1, -1, -1), h0))


def test_select_command_takes_each_samples_branch():
    per_command = torch.arange(2 * 6 * 10 * 2, dtype=torch.float32).view(2, 6, 10, 2)
    command = torch.tensor([4, 1])
    chosen = select_command(per_command, command)
    assert torch.equal(chosen[0], per_command[0, 4]) and torch.equal(chosen[1], per_command[1, 1])
    stacked = torch.stack([per_command, -per_command])  # refinement passes in front
    assert torch.equal(select_command(stacked, command)[1, 0], -per_command[0, 4])


def test_a_few_optimisation_steps_reduce_the_loss(logs):
    torch.manual_seed(0)
    cfg = TeacherConfig.from_preset("cpu", "full")
    dataset = SceneLogDataset(logs, **cfg.dataset_settings(), require_valid_waypoints=True)
    batch = torch.utils.data.default_collate([dataset[i] for i in range(0, len(dataset), len(dataset) // 16)][:16])
    model = Teacher(cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    assert 0.0 < float(brake_labels(batch["target_speed"]).mean()) < 1.0  # both classes in the batch
    losses, brake = [], []
    for _ in range(15):
        loss = teacher_bc_loss(model(batch["bev"], batch["speed"], batch["goal"]), batch["waypoints"], batch["command"],
                               target_speed=batch["target_speed"])
        optimizer.zero_grad()
        loss["total"].backward()
        optimizer.step()
        losses.append(loss["total"].item())
        brake.append(loss["brake"].item())
    assert losses[-1] < 0.6 * losses[0], losses
    assert brake[-1] < 0.9 * brake[0], brake
    with pytest.raises(ValueError, match="target_speed"):
        teacher_bc_loss(model(batch["bev"], batch["speed"], batch["goal"]), batch["waypoints"], batch["command"])


def test_checkpoint_round_trip_gives_identical_predictions(tmp_path):
    torch.manual_seed(1)
    cfg = TeacherConfig.from_preset("cpu", "history", **TINY)
    model = Teacher(cfg)
    batch = _batch(cfg, 4)
    model(batch["bev"], batch["speed"], batch["goal"])  # moves the batch-norm statistics away from their defaults
    model.eval()
    path = atomic_torch_save(make_checkpoint("teacher", model, cfg.as_dict(), data={"hash": "x"}), tmp_path / "best.pt")
    raw = torch.load(path, weights_only=True)
    assert raw["model_config"] == cfg.as_dict() and raw["data"]["hash"] == "x"
    loaded, ckpt = load_teacher(path)
    assert loaded.cfg == cfg and ckpt["kind"] == "teacher"
    with torch.no_grad():
        a, b = model(batch["bev"], batch["speed"], batch["goal"]), loaded(batch["bev"], batch["speed"], batch["goal"])
    for key in ("waypoints", "first_pass", "command_logits", "brake_logit"):
        assert torch.equal(a[key], b[key]), key
    for fa, fb in zip(a["features"], b["features"]):
        assert torch.equal(fa, fb)
    with pytest.raises(ValueError, match="not a 'student'"):
        load_checkpoint(path, kind="student")
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_chunked_sampling_reads_blocks_of_ticks_interleaved():
    sampler = EpochSampler(1000, 256, seed=3, chunk=8, group=4)
    sampler.set_epoch(1)
    order = list(sampler)
    assert len(order) == 256 == len(set(order)) and all(0 <= i < 1000 for i in order)
    block = np.array(order[:32]).reshape(8, 4)  # tick-major over 4 blocks of 8
    assert (np.diff(block, axis=0) == 1).all() and (block[0] % 8 == 0).all()
    assert order != list(EpochSampler(1000, 256, seed=3, chunk=8, group=4)), "each epoch draws other blocks"
    sampler.set_epoch(1)
    assert list(sampler) == order
    assert len(list(EpochSampler(10, 40, chunk=8))) == 40  # more samples than ticks: blocks drawn again
    val = evenly_spaced(1000, 64, chunk=8)
    assert len(val) == 64 and val == sorted(val) and val[0] == 0 and val[-1] == 999
    with pytest.raises(ValueError, match="chunk"):
        EpochSampler(10, 5, chunk=0)


def test_a_displaced_pose_shifts_the_view_and_labels_that_lead_back(logs):
    ds = SceneLogDataset(logs, observation="teacher", preset="cpu", require_valid_waypoints=True)
    log = ds.log(0)
    t = int(np.flatnonzero(log._ticks["speed"][: ds.ticks_per_log[0]] > 2.0)[20])
    base, left = ds.sample(0, t), ds.sample(0, t, pose_offset=(1.0, 0.0))
    # 1 m to the left, same heading: the goal and the logged path lie 1 m further right
    np.testing.assert_allclose(left["goal"], base["goal"] - [0.0, 1.0], atol=1e-4)
    fade = 1.0 - np.arange(1, 11) / 10.0
    np.testing.assert_allclose(left["waypoints"][:, 1], base["waypoints"][:, 1] - 1.0 + fade, atol=1e-4)
    np.testing.assert_allclose(left["waypoints"][:, 0], base["waypoints"][:, 0], atol=1e-4)
    # back on the logged path at waypoint 4 (the training default) and on it after
    quick = ds.sample(0, t, pose_offset=(1.0, 0.0), lead_back=4)
    fade = np.maximum(1.0 - np.arange(1, 11) / 4.0, 0.0)
    np.testing.assert_allclose(quick["waypoints"][:, 1], base["waypoints"][:, 1] - 1.0 + fade, atol=1e-4)
    np.testing.assert_array_equal(quick["bev"], left["bev"])
    for bad in (0, 11, 2.5, True):
        with pytest.raises(ValueError, match="lead_back"):
            ds.sample(0, t, pose_offset=(1.0, 0.0), lead_back=bad)
    # the route channel moves right in the image by 1 m (2.5 px at the cpu preset's 2.5 px/m)
    rows = slice(50, 70)
    shift = np.nonzero(left["bev"][1][rows])[1].mean() - np.nonzero(base["bev"][1][rows])[1].mean()
    assert 1.5 < shift < 3.5
    turned = ds.sample(0, t, pose_offset=(0.0, np.radians(10.0)))
    assert np.hypot(*turned["goal"]) == pytest.approx(np.hypot(*base["goal"]), abs=1e-3)
    assert turned["goal"][1] < base["goal"][1] - 0.1, "turned left, the goal is further to the right"
    for key in ("speed", "command"):
        np.testing.assert_array_equal(left[key], base[key])


def test_standing_ticks_are_thinned_and_never_displaced(logs):
    from cat_gym.data.dataset import PoseAugmented
    from cat_gym.training.teacher import thinned_indices

    ds = SceneLogDataset(logs, observation="teacher", preset="cpu", require_valid_waypoints=True)
    stationary = ds.stationary_mask()
    assert stationary.shape == (len(ds),) and 0 < stationary.sum() < len(ds)
    i = int(np.flatnonzero(stationary)[0])
    li, t = ds.locate(i)
    assert float(ds.log(li).speed(t)[0]) < 0.1 and np.abs(ds.log(li).waypoints(t)).max() < 0.5
    kept = thinned_indices(stationary, 0.0, seed=0)
    np.testing.assert_array_equal(kept, np.flatnonzero(~stationary))
    assert len(thinned_indices(stationary, 1.0, seed=0)) == len(ds)
    assert np.flatnonzero(~stationary).size < len(thinned_indices(stationary, 0.5, seed=0)) < len(ds)
    always = PoseAugmented(ds, fraction=1.0)
    np.testing.assert_array_equal(always[i]["bev"].numpy(), ds[i]["bev"].numpy())
    j = next(k for k in range(len(ds)) if float(ds.sample(*ds.locate(k))["speed"][0]) > 2.0)
    assert not torch.equal(always[j]["waypoints"], ds[j]["waypoints"]), "a moving sample is displaced"
    never = PoseAugmented(ds, fraction=0.0)
    assert torch.equal(never[i]["bev"], ds[i]["bev"])
    with pytest.raises(ValueError, match="fraction"):
        PoseAugmented(ds, fraction=1.5)


def test_turning_ticks_are_repeated(logs):
    from cat_gym.training.teacher import with_repeated

    ds = SceneLogDataset(logs, observation="teacher", preset="cpu", require_valid_waypoints=True)
    turning = ds.turning_mask(2.0)
    assert turning.shape == (len(ds),) and 0 < turning.sum() < len(ds)
    for index, expected in ((int(np.flatnonzero(turning)[0]), True), (int(np.flatnonzero(~turning)[0]), False)):
        last = ds.log(ds.locate(index)[0]).waypoints(ds.locate(index)[1])[-1]
        assert (abs(last[1]) > 2.0) == expected, f"the last waypoint {last} of tick {index}"
    everything = np.arange(len(ds))
    repeated = with_repeated(turning, everything, 3)
    np.testing.assert_array_equal(np.bincount(repeated, minlength=len(ds)), 1 + 2 * turning)
    np.testing.assert_array_equal(repeated[: len(ds)], everything)
    assert np.all(np.diff(repeated[len(ds): len(ds) + int(turning.sum())]) > 0), "each copy keeps tick order"
    assert with_repeated(turning, everything, 1) is everything
    both = ds.training_masks(2.0)  # one pass over the logs gives the same three masks
    np.testing.assert_array_equal(both[0], ds.stationary_mask())
    np.testing.assert_array_equal(both[1], turning)
    np.testing.assert_array_equal(both[2], ds.relabelled_mask())
    with pytest.raises(ValueError, match="turn_repeat"):
        TeacherTrainConfig(turn_repeat=0).resolved()


def test_training_command_repeats_the_settings_that_differ(monkeypatch):
    from cat_gym.training import config
    from cat_gym.training.teacher import train_command

    monkeypatch.setattr(config, "native_bf16", lambda: True)  # the preset's bf16 as it is, on any CPU

    plain = train_command(TeacherTrainConfig(data="d", out="o", val_data="v"))
    assert plain == "cat-gym train teacher --data d --preset cpu --bev-channels full --out o --val-data v"
    changed = train_command(TeacherTrainConfig(data="d", out="o", bev_channels="basic", epochs=5, turn_repeat=1, samples_per_epoch=0,
                                               model={"base_width": 8}, fresh=True))
    assert changed == ("cat-gym train teacher --data d --preset cpu --bev-channels basic --out o --epochs 5 --samples-per-epoch 0 "
                       "--turn-repeat 1 --model '{\"base_width\": 8}'")
    assert "--epochs" not in train_command(TeacherTrainConfig(preset="paper", epochs=80))
    for bad in (0, 11, 4.0):
        with pytest.raises(ValueError, match="pose_lead_back"):
            TeacherTrainConfig(data="d", out="o", pose_lead_back=bad).resolved()
    for bad, name in (({"precision": "fp16"}, "precision"), ({"lr": 0.0}, "lr"), ({"model": {"width": 3}}, "unknown teacher setting"),
                      ({"preset": "huge"}, "preset")):
        with pytest.raises(ValueError, match=name):
            TeacherTrainConfig(**bad).resolved()


def test_recorded_training_command_parses_back_to_the_same_settings():
    import dataclasses
    import shlex

    from cat_gym.cli import build_parser
    from cat_gym.training.config import config_from_args, field_docs
    from cat_gym.training.teacher import train_command

    cfg = TeacherTrainConfig(data="d", out="o", val_data="v", epochs=5, lr=1e-3, keep_stationary=0.5, speed_dropout=0.0, workers=2, seed=3,
                             pose_lateral_m=2.5, pose_yaw_deg=15.0, pose_lead_back=10, precision="fp32", model={"base_width": 8})
    assert "--pose-lead-back 10" in train_command(cfg)
    args = build_parser().parse_args(shlex.split(train_command(cfg))[1:])
    parsed = config_from_args(TeacherTrainConfig, args)
    assert parsed.resolved().identity() == cfg.resolved().identity()
    # every field is a flag whose help is the field's docstring
    docs = field_docs(TeacherTrainConfig)
    assert set(docs) == {f.name for f in dataclasses.fields(TeacherTrainConfig)}
    help_text = _help(["train", "teacher", "--help"])
    assert "--pose-lead-back" in help_text and "displaced pose" in " ".join(help_text.split())


def _help(argv: list[str]) -> str:
    import contextlib
    import io

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer), pytest.raises(SystemExit):
        main(argv)
    return buffer.getvalue()


def test_training_writes_checkpoints_and_logs_and_resumes(logs, tmp_path):
    out = tmp_path / "run"
    cfg = TeacherTrainConfig(data=str(logs), out=str(out), epochs=2, batch_size=16, samples_per_epoch=32, val_samples=16, workers=0,
                             log_every=1, model=TINY)
    summary = train_teacher(cfg, progress=False)
    assert [r["epoch"] for r in summary["history"]] == [1, 2] and summary["steps"] == 4
    for name in ("best.pt", "last.pt"):
        ckpt = torch.load(out / name, weights_only=True)
        assert ckpt["model_config"]["base_width"] == 8 and len(ckpt["data"]["hash"]) == 16
        assert ckpt["data"]["train_logs"] and ckpt["data"]["val_logs"]
        assert not set(ckpt["data"]["train_logs"]) & set(ckpt["data"]["val_logs"]), "a route must not be in both splits"
    assert "optimizer" in torch.load(out / "last.pt", weights_only=True)
    assert "optimizer" not in torch.load(out / "best.pt", weights_only=True)
    assert list((out / "tensorboard").glob("events.out.tfevents.*"))
    assert len(json.loads((out / "history.json").read_text())) == 2
    record = summary["history"][-1]
    assert record["samples_per_s"] > 0 and np.isfinite(record["val_ade_m"])
    assert np.isfinite(record["train_brake"]) and 0.0 <= record["val_brake_accuracy"] <= 1.0
    assert all(0.0 <= record[f"val_brake_{k}"] <= 1.0 for k in ("precision", "recall", "share"))

    resumed = train_teacher(TeacherTrainConfig(**{**cfg.__dict__, "epochs": 3}), progress=False)
    assert [r["epoch"] for r in resumed["history"]] == [1, 2, 3] and resumed["steps"] == 6
    assert resumed["history"][:2] == summary["history"]
    with pytest.raises(ValueError, match="other settings"):
        train_teacher(TeacherTrainConfig(**{**cfg.__dict__, "lr": 1e-2}), progress=False)


def test_a_killed_and_resumed_run_reaches_the_parameters_of_an_uninterrupted_one(logs, tmp_path):
    def run(name, epochs):
        cfg = TeacherTrainConfig(data=str(logs), out=str(tmp_path / name), epochs=epochs, batch_size=16, samples_per_epoch=48, val_samples=16,
                                 workers=0, model=TINY, precision="fp32")
        return train_teacher(cfg, progress=False)

    whole = run("whole", 3)
    run("killed", 1)  # a run stopped after its first epoch (an epoch cut by a kill is redone), then run again
    resumed = run("killed", 3)
    assert resumed["steps"] == whole["steps"] == 9
    a = torch.load(tmp_path / "whole" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "killed" / "last.pt", weights_only=True)
    assert a["step"] == b["step"]
    for key, value in a["model"].items():
        assert torch.equal(value, b["model"][key]), key
    assert [r["train_total"] for r in resumed["history"]] == [r["train_total"] for r in whole["history"]]


def test_init_starts_a_run_from_another_runs_weights_and_refuses_another_model(logs, tmp_path):
    from cat_gym.training.teacher import train_command

    base = dict(data=str(logs), epochs=1, batch_size=16, samples_per_epoch=16, val_samples=16, workers=0, model=TINY, precision="fp32")
    train_teacher(TeacherTrainConfig(out=str(tmp_path / "first"), **base), progress=False)
    first = torch.load(tmp_path / "first" / "last.pt", weights_only=True)["model"]
    tuned = TeacherTrainConfig(out=str(tmp_path / "tuned"), init=str(tmp_path / "first" / "last.pt"), **{**base, "lr": 1e-12})
    assert "--init" in train_command(tuned)
    train_teacher(tuned, progress=False)
    after = torch.load(tmp_path / "tuned" / "last.pt", weights_only=True)["model"]
    weights = [k for k in first if not any(part in k for part in ("running_", "num_batches_tracked"))]  # not the batch-norm statistics
    assert len(weights) > 20
    for key in weights:  # a learning rate of 1e-12 leaves the initial weights as they were
        torch.testing.assert_close(after[key], first[key], rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match="another teacher model"):
        train_teacher(TeacherTrainConfig(out=str(tmp_path / "wide"), init=str(tmp_path / "first" / "last.pt"),
                                         **{**base, "model": {**TINY, "base_width": 16}}), progress=False)


def test_speed_dropout_hides_the_speed_from_the_share_it_drops(logs, tmp_path):
    def speed_weights(dropout: float) -> torch.Tensor:
        cfg = TeacherTrainConfig(data=str(logs), out=str(tmp_path / f"run{dropout}"), epochs=1, batch_size=16, samples_per_epoch=32,
                                 val_samples=16, workers=0, model=TINY, speed_dropout=dropout)
        train_teacher(cfg, progress=False)
        return torch.load(tmp_path / f"run{dropout}" / "last.pt", weights_only=True)["model"]["speed_mlp.0.weight"]

    torch.manual_seed(0)
    initial = Teacher(TeacherConfig.from_preset("cpu", "full", **TINY)).state_dict()["speed_mlp.0.weight"]
    assert torch.equal(speed_weights(1.0), initial), "every speed read 0: no gradient reaches the speed input's weights"
    assert not torch.equal(speed_weights(0.0), initial)


def _straight_ahead_checkpoint(path, brake: bool = False) -> str:
    """A teacher whose every branch says: straight ahead, 1 m per 0.25 s (4 m/s), whatever it sees;
    its brake classifier says ``brake`` (probability 1 or 0) whatever it sees."""
    cfg = TeacherConfig.from_preset("cpu", "full", **TINY)
    model = Teacher(cfg)
    with torch.no_grad():
        model.head.cast_out.weight.zero_()
        model.head.cast_out.bias.zero_()
        model.head.cast_out.bias[:, 0, 0] = 1.0
        model.head.refine_out.weight.zero_()
        model.head.refine_out.bias.zero_()
        model.brake_mlp[-1].weight.zero_()
        model.brake_mlp[-1].bias.fill_(20.0 if brake else -20.0)
    return str(atomic_torch_save(make_checkpoint("teacher", model, cfg.as_dict()), path))


def test_the_brake_classifier_stops_the_agent_whatever_the_waypoints_say(tmp_path):
    obs = {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.array([20.0, 0.0], np.float32), "command": 3, "speed": np.array([2.0], np.float32)}
    go = TeacherAgent(checkpoint=_straight_ahead_checkpoint(tmp_path / "go.pt"))
    assert go.act(None, obs)[1] > 0.0 and go.info["brake_prob"] < 0.01
    stop_path = _straight_ahead_checkpoint(tmp_path / "stop.pt", brake=True)
    stop = TeacherAgent(checkpoint=stop_path)
    assert stop.act(None, obs)[1] == -1.0 and stop.info["brake_prob"] > 0.99
    np.testing.assert_allclose(stop.info["waypoints"][:, 0], np.arange(1.0, 11.0), atol=1e-5)  # the plan still says go
    assert TeacherAgent(checkpoint=stop_path, brake_threshold=None).act(None, obs)[1] > 0.0  # the classifier ignored
    standing = dict(obs, speed=np.array([0.0], np.float32))
    agent = TeacherAgent(checkpoint=stop_path, forward_batch=1)  # (one sample a pass: its plan is the same whatever it sees)
    accel = [agent.act(None, standing)[1] for _ in range(250)]  # 25 s standing: past the 20 s creep wait
    assert max(accel[:195]) == -1.0 and max(accel) > 0.0, "the shared creep rule frees a car its classifier keeps stopped"
    with pytest.raises(ValueError, match="brake_threshold"):
        TeacherAgent(checkpoint=stop_path, brake_threshold=-0.5)


def test_the_guard_holds_the_agent_for_a_pedestrian_or_a_red_line_ahead(tmp_path):
    """The guard's stops on hand-drawn BEVs, from models that plan the same whatever they see (one sample a forward pass)."""
    from cat_gym.presets import bev_ego_offset_px
    from cat_gym.world.kinematics import EGO_LENGTH_M
    from policies.bev_guard import PEDESTRIAN_ZONE, corridor_slices

    Rules = functools.partial(TeacherRulesAgent, forward_batch=1)

    go_path = _straight_ahead_checkpoint(tmp_path / "go.pt")
    stop_path = _straight_ahead_checkpoint(tmp_path / "stop.pt", brake=True)  # the classifier always says stop
    rows, cols = corridor_slices(96, 2.5, bev_ego_offset_px(96), 0.5 * EGO_LENGTH_M + 0.5, 0.5 * EGO_LENGTH_M + 1.5, 0.4)
    obs = {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.array([20.0, 0.0], np.float32), "command": 3, "speed": np.array([2.0], np.float32)}
    pedestrian, red, green = (dict(obs, bev=obs["bev"].copy()) for _ in range(3))
    pedestrian["bev"][10, rows, cols] = 255
    red["bev"][14, rows, cols] = 255
    off_route = dict(red, bev=red["bev"].copy())
    red["bev"][1, rows, cols] = 255  # the route crosses the line
    green["bev"][14, rows, cols] = 80
    green["bev"][1, rows, cols] = 255
    guarded = Rules(checkpoint=go_path, guard=True)
    for case, reason in ((obs, None), (green, None), (off_route, None), (pedestrian, "pedestrian"), (red, "red_light")):
        accel = guarded.act(None, case)[1]
        assert guarded.info["guard"] == reason
        assert (accel == -1.0) == (reason is not None)
    assert Rules(checkpoint=go_path, guard=False).act(None, pedestrian)[1] > 0.0  # no guard
    assert TeacherAgent(checkpoint=go_path, forward_batch=1).act(None, pedestrian)[1] > 0.0  # the model alone reads no rule
    assert Rules(checkpoint=go_path).guard is not None  # on by default
    only_red = Rules(checkpoint=go_path, guard={"red_lights": {}})
    assert only_red.act(None, pedestrian)[1] > 0.0 and only_red.act(None, red)[1] == -1.0
    short = Rules(checkpoint=go_path, guard={"pedestrians": {"ahead_m": 0.3}})
    assert short.act(None, pedestrian)[1] > 0.0  # the pedestrian is beyond a 0.3 m corridor
    # the guard's stop (a hold, or by default at red lines a pause): a classifier that says stop no longer
    # creeps over the red line; once the line goes, a pause has counted the 25 s stood, a hold has not
    standing = dict(red, speed=np.array([0.0], np.float32))
    cleared = dict(standing, bev=obs["bev"])
    for pauses, creeps_at_once in (((), False), (["red_light"], True)):  # (the default pauses at red lines)
        agent = Rules(checkpoint=stop_path, guard=True, guard_pauses=pauses)
        assert max(agent.act(None, standing)[1] for _ in range(250)) == -1.0
        assert (agent.act(None, cleared)[1] > 0.0) == creeps_at_once
    with pytest.raises(ValueError, match="guard_pauses"):
        Rules(checkpoint=go_path, guard_pauses=["red"])
    # a vehicle just ahead stops only a creep
    vehicle = dict(standing, bev=obs["bev"].copy())
    vehicle["bev"][6, rows, cols] = 255
    for guard, creeps in ((True, True), (False, True), ({"vehicles": {}}, False)):
        agent = Rules(checkpoint=stop_path, guard=guard)
        assert (max(agent.act(None, vehicle)[1] for _ in range(250)) > 0.0) == creeps
    assert Rules(checkpoint=go_path, guard={"vehicles": {}}).act(None, dict(vehicle, speed=np.array([2.0], np.float32)))[1] > 0.0
    # a vehicle within stopping distance of a moving ego is a plain brake (vehicles_ahead, watched by default)
    moving_vehicle = dict(vehicle, speed=np.array([3.0], np.float32))
    ahead = Rules(checkpoint=go_path)
    assert ahead.act(None, moving_vehicle)[1] == -1.0 and ahead.info["guard"] == "vehicle_ahead"
    assert Rules(checkpoint=go_path, guard={"pedestrians": {}, "red_lights": {}}).act(None, moving_vehicle)[1] > 0.0
    # a pedestrian just beside the path ahead of the front corner (pedestrian_beside, watched by default) is a stop
    corner = dict(standing, bev=obs["bev"].copy())
    corner_rows, _ = corridor_slices(96, 2.5, bev_ego_offset_px(96), 2.6, 3.2, 1.0)
    corner["bev"][10, corner_rows, 50:52] = 255  # pedestrians_t0, the columns 1.0 and 1.4 m to the ego's right
    with_pedestrians = Rules(checkpoint=go_path, guard={"pedestrians_beside": {}})  # (the corridor would see it first)
    assert max(with_pedestrians.act(None, corner)[1] for _ in range(250)) == -1.0 and with_pedestrians.info["guard"] == "pedestrian_beside"
    assert Rules(checkpoint=go_path).guard.pedestrians_beside == PEDESTRIAN_ZONE  # watched by default
    # by default a pause: once the pedestrian has gone, the 25 s stood have counted towards the creep
    for kwargs, creeps_at_once in (({"guard_pauses": ["red_light"]}, False), ({}, True)):
        agent = Rules(checkpoint=stop_path, guard={"pedestrians_beside": {}}, **kwargs)
        assert max(agent.act(None, corner)[1] for _ in range(250)) == -1.0 and agent.info["guard"] == "pedestrian_beside"
        assert (agent.act(None, dict(corner, bev=obs["bev"]))[1] > 0.0) == creeps_at_once
    assert Rules(checkpoint=go_path, guard={"pedestrians": {}}).guard.pedestrians_beside is None  # not unless named
    for bad in ({"pedestrian": {}}, {"pedestrians": 2.0}, {"pedestrians": {"far_m": 1.0}}, {"red_lights": {"ahead_m": -1.0}}, "yes",
                {"beside": {}}, {"pedestrians_beside": {"step_m": 0.0}},
                {"pedestrians_beside": {"ahead_m": 1.0}}):
        with pytest.raises(ValueError):
            Rules(checkpoint=go_path, guard=bad)


def test_the_route_keeper_steers_a_plan_that_strays_from_the_route_back_towards_it(tmp_path):
    go_path = _straight_ahead_checkpoint(tmp_path / "go.pt")
    obs = {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.array([20.0, 0.0], np.float32), "command": 3, "speed": np.array([4.0], np.float32)}
    ahead = slice(0, 96 - 20)  # every row ahead of the ego (its centre is at row 75.5)
    on_route, right = (dict(obs, bev=obs["bev"].copy()) for _ in range(2))
    on_route["bev"][1, ahead, 44:52] = 255  # the route channel: a 3 m band about y = 0
    right["bev"][1, ahead, 49:57] = 255  # ... about y = -2 m, right of the straight plan
    kept = TeacherRulesAgent(checkpoint=go_path, guard=False)  # on by default
    plain = TeacherRulesAgent(checkpoint=go_path, guard=False, route_keeper=False)
    assert plain.route_keeper is None
    steer_plain = plain.act(None, right)[0]
    steer_kept = kept.act(None, right)[0]
    assert abs(steer_plain) < 1e-6 and steer_kept > 0.05  # steer > 0 turns right, towards the route
    assert abs(kept.info["route_offset_m"] - 2.0) < 0.3
    np.testing.assert_allclose(kept.info["waypoints"][:, 1], 0.0, atol=1e-5)  # info keeps the model's plan
    assert abs(TeacherRulesAgent(checkpoint=go_path, guard=False, route_keeper=True).act(None, on_route)[0]) < 1e-6
    wide = TeacherRulesAgent(checkpoint=go_path, guard=False, route_keeper={"max_offset_m": 3.0})
    assert abs(wide.act(None, right)[0]) < 1e-6  # 2 m is within its bound
    for bad in ({"max_offset": 1.0}, {"max_offset_m": -1.0}, "yes"):
        with pytest.raises(ValueError):
            TeacherRulesAgent(checkpoint=go_path, route_keeper=bad)
    from policies.teacher_agent import make_route_keeper

    basic = {"bev_channels": "basic", "bev_size": 96, "pixels_per_meter": 2.5}  # no route channel
    assert make_route_keeper(True, basic) is None  # the default keeps nothing there
    with pytest.raises(ValueError, match="route channel"):
        make_route_keeper({"max_offset_m": 0.5}, basic)


def test_checkpoints_made_before_the_brake_classifier_load_without_it(tmp_path):
    cfg = TeacherConfig.from_preset("cpu", "full", **TINY, brake_head=False)
    old = {k: v for k, v in cfg.as_dict().items() if k != "brake_head"}  # such checkpoints lack the key
    assert TeacherConfig.from_dict(old) == cfg
    model = Teacher(cfg)
    path = atomic_torch_save(make_checkpoint("teacher", model, old), tmp_path / "old.pt")
    agent = TeacherAgent(checkpoint=path)
    assert agent.model.brake_mlp is None
    obs = {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.array([20.0, 0.0], np.float32), "command": 3, "speed": np.array([2.0], np.float32)}
    agent.act(None, obs)
    assert "brake_prob" not in agent.info
    batch = _batch(cfg, 2)
    out = model(batch["bev"], batch["speed"], batch["goal"])
    assert "brake_logit" not in out
    assert set(teacher_bc_loss(out, torch.zeros(2, 10, 2), batch["command"])) == {"total", "first_pass", "refine", "command"}


def test_the_agent_drives_a_quick_route_end_to_end(tmp_path):
    checkpoint = _straight_ahead_checkpoint(tmp_path / "straight.pt")
    agent = TeacherAgent(checkpoint=checkpoint)
    assert agent.observation == "teacher"
    assert agent.env_settings == {"bev_channels": "full", "bev_size": 96, "pixels_per_meter": 2.5}
    results = evaluate(EvalConfig(agent="teacher", checkpoint=checkpoint, suite="quick", routes=[0], out=str(tmp_path / "ev")), progress=False)
    record = results["routes"][0]
    assert record["status"] in ROUTE_STATUSES and record["status"] != "failed", record.get("error")
    assert record["driven_m"] > 20.0, "waypoints 1 m apart must make the controller drive"
    obs = {"bev": np.zeros((21, 96, 96), np.uint8), "goal": np.array([20.0, 0.0], np.float32), "command": 3, "speed": np.array([4.0], np.float32)}
    action = agent.act(None, obs)
    assert action.shape == (2,) and action.dtype == np.float32 and abs(float(action[0])) < 1e-6
    np.testing.assert_allclose(agent.info["waypoints"][:, 0], np.arange(1.0, 11.0), atol=1e-5)


def test_without_the_shipped_checkpoint_the_error_says_how_to_make_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(TeacherAgent, "shipped_checkpoint", tmp_path / "teacher_cpu_full.pt")
    with pytest.raises(FileNotFoundError, match="cat-gym train teacher"):
        TeacherAgent()
    assert main(["evaluate", "--agent", "teacher", "--suite", "quick", "--workers", "2", "--out", str(tmp_path / "ev")]) == 2
    assert "cat-gym train teacher" in capsys.readouterr().err


def test_train_and_open_loop_name_what_they_lack(capsys, tmp_path):
    assert main(["train", "tcp", "--data", str(tmp_path / "nowhere")]) == 2
    assert "no scene log" in capsys.readouterr().err
    assert main(["evaluate", "--agent", "teacher", "--open-loop"]) == 2
    assert "--data" in capsys.readouterr().err


def test_displacement_errors_of_hand_made_trajectories():
    target = np.stack([np.arange(1.0, 11.0), np.zeros(10)], axis=1)[None]
    shifted = target + np.array([3.0, 4.0])  # 5 m off everywhere
    growing = target + np.stack([np.zeros(10), np.arange(1.0, 11.0)], axis=1)[None]  # 1 m more to the left each point
    ade, fde = displacement_errors(np.concatenate([target, shifted, growing]), np.concatenate([target] * 3))
    np.testing.assert_allclose(ade, [0.0, 5.0, 5.5])
    np.testing.assert_allclose(fde, [0.0, 5.0, 10.0])
    ade_t, fde_t = displacement_errors(torch.tensor(shifted), torch.tensor(target))
    assert float(ade_t[0]) == pytest.approx(5.0) and float(fde_t[0]) == pytest.approx(5.0)


def test_turn_lateral_gain_of_hand_made_offsets():
    logged = np.array([5.0, -6.0, 4.0, -4.0, 0.5, -1.0])  # last waypoints' y: two left turns, two right, two straight
    assert lateral_gain(logged, logged) == pytest.approx(1.0)
    assert lateral_gain(0.5 * logged, logged) == pytest.approx(0.5)
    half_right = np.where(logged < 0, 0.5 * logged, logged)
    turns = turn_summary(half_right, logged, min_lateral_m=3.0)
    assert turns["all"]["samples"] == 4 and turns["left"]["samples"] == 2 and turns["right"]["samples"] == 2
    assert turns["left"]["lateral_gain"] == pytest.approx(1.0) and turns["right"]["lateral_gain"] == pytest.approx(0.5)
    assert turns["all"]["lateral_gain"] == pytest.approx((25 + 16 + 18 + 8) / (25 + 36 + 16 + 16))
    assert turn_summary(logged, logged, min_lateral_m=10.0)["all"] == {"samples": 0, "lateral_gain": None}
    # straight on: the one sample under STRAIGHT_LATERAL_M (0.5 m) sideways is 0.2 m off, 0.3 m to the left
    near = np.array([0.2, 3.0, -0.7])
    assert turn_summary(np.array([0.5, 3.0, -0.2]), near)["straight"] == {"samples": 1, "bias_m": pytest.approx(0.3)}
    assert turn_summary(logged, logged)["straight"] == {"samples": 0, "bias_m": None}


def test_collisions_of_hand_made_trajectories():
    ego = np.array([100.0, 50.0, np.pi / 2, 5.0, 0.0, 4.6, 2.0])  # facing north (world +y)
    straight = np.stack([np.arange(1.0, 11.0) * 1.25, np.zeros(10)], axis=1)  # 12.5 m ahead in 2.5 s
    boxes = trajectory_boxes(straight, ego)
    np.testing.assert_allclose(boxes[-1].mean(0), [100.0, 62.5], atol=1e-9)
    # heading along the trajectory: the box is long in y (north), narrow in x
    assert np.ptp(boxes[-1][:, 1]) == pytest.approx(4.6) and np.ptp(boxes[-1][:, 0]) == pytest.approx(2.0)
    car_at_8th = box_corners(100.0, 60.0, 0.0, 4.5, 1.9)[None]  # across the path, 10 m ahead
    nothing = np.zeros((0, 4, 2))
    at_step = [car_at_8th if k == 7 else nothing for k in range(10)]
    assert trajectory_collides(boxes, at_step)
    early = [car_at_8th if k == 1 else nothing for k in range(10)]  # there at 0.5 s, when the ego is only 2.5 m ahead
    assert not trajectory_collides(boxes, early)
    beside = [box_corners(104.0, 60.0, 0.0, 4.5, 1.9)[None] if k == 7 else nothing for k in range(10)]  # one lane to the right
    assert not trajectory_collides(boxes, beside)
    stopped = trajectory_boxes(np.zeros((10, 2)), ego)  # standing still keeps the ego's heading
    np.testing.assert_allclose(stopped[0], box_corners(100.0, 50.0, np.pi / 2, 4.6, 2.0))
    assert waypoint_ticks(10, 10, 10_000) == [13, 15, 18, 20, 23, 25, 28, 30, 33, 35]
    assert waypoint_ticks(10, 3, 14) == [13, 14, 14]


class OracleAgent:
    """Predicts the logged future itself: open loop must give ADE = FDE = 0 and the expert's collision rate."""

    shift_m = 0.0

    name = "oracle"
    observation = "teacher"

    def dataset_settings(self):
        return {"observation": "teacher", "preset": "cpu", "bev_channels": "basic"}

    def predict_waypoints(self, batch):
        return batch["waypoints"] + torch.tensor([0.0, self.shift_m])

    def reset(self, env):
        pass

    def act(self, env, obs=None):
        return np.zeros(2, np.float32)


class ShiftedOracle(OracleAgent):
    """The logged future moved 1.5 m to the left: every point is 1.5 m off."""

    name = "shifted"
    shift_m = 1.5


class OracleStopper(OracleAgent):
    """The logged future, and a brake wish exactly where the expert's target speed is 0."""

    name = "stopper"

    def predict(self, batch):
        return {"waypoints": batch["waypoints"], "brake_prob": brake_labels(batch["target_speed"])}

    def would_brake(self, waypoints, brake_prob):
        return brake_prob > 0.5


def test_recovery_gain_of_hand_made_plans():
    label = np.array([-1.0, -1.0, -0.8])  # led back from 1 m to the left
    centred_label = np.array([0.0, 0.1, -0.1])
    assert recovery_gain(label, centred_label, label, centred_label) == pytest.approx(1.0)
    lean = np.full(3, 0.3)  # a plan that leans 0.3 m left and turns back half as far as the label
    half = lean + 0.5 * (label - centred_label)
    assert recovery_gain(half, lean, label, centred_label) == pytest.approx(0.5)
    assert recovery_gain(lean, lean, label, centred_label) == pytest.approx(0.0)
    assert recovery_gain(np.array([]), np.array([]), np.array([]), np.array([])) is None


def test_stop_summary_counts_the_stops_the_agent_shares_and_adds():
    agent = np.array([1, 0, 0, 1, 1, 0], bool)
    expert = np.array([1, 1, 0, 0, 1, 1], bool)
    speed = np.array([5.0, 5.0, 5.0, 5.0, 0.0, 0.2])
    out = stop_summary(agent, expert, speed)
    assert out["moving"] == {"samples": 4, "expert_stops": 0.5, "brakes_when_expert_stops": 0.5, "brakes_when_expert_goes": 0.5}
    assert out["standing"] == {"samples": 2, "expert_stops": 1.0, "brakes_when_expert_stops": 0.5, "brakes_when_expert_goes": None}


def test_the_teacher_agent_brakes_for_its_classifier_or_a_plan_below_the_brake_step():
    agent = TeacherAgent()
    straight = np.stack([np.arange(1, 11) * 1.0, np.zeros(10)], 1)  # 1 m per 0.25 s
    assert agent.would_brake(np.zeros((10, 2)), None) and agent.would_brake(straight * 0.1, 0.0)  # 0.1 m steps: below 0.2 m
    assert agent.would_brake(straight, 0.9) and not agent.would_brake(straight, 0.1) and not agent.would_brake(straight, None)
    out = agent.predict(_batch(agent.config, 3))
    assert out["waypoints"].shape == (3, 10, 2) and out["brake_prob"].shape == (3,)
    assert bool(((out["brake_prob"] >= 0) & (out["brake_prob"] <= 1)).all())


def test_open_loop_results_of_a_perfect_predictor_feed_the_table(logs, tmp_path):
    results = evaluate_open_loop(OpenLoopConfig(agent="test_teacher:OracleAgent", data=str(logs), out=str(tmp_path / "ol"), stride=10, workers=0),
                                 progress=False)
    summary = results["summary"]
    assert results["mode"] == "open_loop" and results["num_logs"] == 2 and summary["samples"] == results["num_samples"] > 50
    assert summary["ade_m"] == pytest.approx(0.0, abs=1e-6) and summary["fde_m"] == pytest.approx(0.0, abs=1e-6)
    assert summary["collision_rate"] == summary["expert_collision_rate"]
    assert results["turns"]["all"]["samples"] > 0 and results["turns"]["all"]["lateral_gain"] == pytest.approx(1.0)
    loaded = load_results(tmp_path / "ol")
    assert loaded["summary"] == pytest.approx(summary)
    table = make_table([loaded], "markdown")
    assert table.splitlines()[0] == "| Method | ADE (m) | FDE (m) | Collision (%) |"
    assert table.splitlines()[2].startswith("| oracle | 0.00 | 0.00 |")
    assert make_table([loaded], "csv").splitlines()[0].startswith("Method,ADE_m,FDE_m,Collision_rate")
    shifted = evaluate_open_loop(OpenLoopConfig(agent="test_teacher:ShiftedOracle", data=str(logs), out=str(tmp_path / "shifted"), stride=10,
                                                workers=0), progress=False)["summary"]
    assert shifted["ade_m"] == pytest.approx(1.5, abs=1e-5) and shifted["fde_m"] == pytest.approx(1.5, abs=1e-5)
    assert shifted["expert_collision_rate"] == summary["expert_collision_rate"]
    assert results["stops"] is None  # no predict / would_brake
    # from a pose displaced 1 m to either side, the logged future led back is the prediction: all the way back
    recovery = results["recovery"]
    assert sum(recovery[band]["samples"] for band in ("slow", "fast")) > 10
    for band in ("slow", "fast"):
        if recovery[band]["samples"]:
            for side, sign in (("from_left", -1.0), ("from_right", 1.0)):
                assert recovery[band][side]["recovery_gain"] == pytest.approx(1.0, abs=1e-5)
                assert recovery[band][side]["predicted_y_m"] == pytest.approx(sign * 1.0, abs=0.5)
    stops = evaluate_open_loop(OpenLoopConfig(agent="test_teacher:OracleStopper", data=str(logs), out=str(tmp_path / "stopper"), stride=10,
                                              workers=0), progress=False)["stops"]
    assert stops["standing"]["samples"] + stops["moving"]["samples"] == results["num_samples"]
    for part in ("moving", "standing"):
        assert stops[part]["brakes_when_expert_stops"] in (1.0, None) and stops[part]["brakes_when_expert_goes"] in (0.0, None)
    assert stops["standing"]["expert_stops"] > 0.5  # the expert's standing ticks are mostly stops (lights, queues)


def test_the_training_bench_reports_the_contracts_figures(logs, tmp_path):
    from cat_gym.training.bench import TrainBenchConfig, run_train_bench

    out = tmp_path / "bench.json"
    result = run_train_bench(TrainBenchConfig(data=str(logs), batches=2, batch_size=8, threads=1, workers=0, precision="fp32",
                                              out=str(out)), progress=False)
    assert json.loads(out.read_text()) == result
    assert {"kind", "preset", "threads", "batch_size", "samples_per_s", "model_samples_per_s", "data_fraction", "gflop_per_sample",
            "command"} <= set(result)
    assert result["kind"] == "teacher" and result["batch_size"] == 8 and 0.0 <= result["data_fraction"] < 1.0
    assert result["samples_per_s"] > 0 and result["model_samples_per_s"] > 0
    # the forward arithmetic of the cpu teacher, and of the reference model measured beside it
    assert 0.02 < result["gflop_per_sample"] < 0.04 and result["reference"]["gflop_per_sample"] > 3 * result["gflop_per_sample"]
    assert result["command"].startswith("cat-gym bench --train teacher --preset cpu")


def test_the_shipped_checkpoint_loads_and_drives_quick_routes_above_its_floor(tmp_path):
    """policies/checkpoints/teacher_cpu_full.pt (results/teacher_cpu_full.md), the model alone: on quick routes 0 and 3
    (repetition 0, seed 0) it completes both with DS 80 or more on average (it scored 100 on each when shipped)."""
    from policies.teacher_agent import SHIPPED_CHECKPOINT

    ckpt = torch.load(SHIPPED_CHECKPOINT, weights_only=True)
    assert ckpt["kind"] == "teacher" and ckpt["command"].startswith("cat-gym train teacher")
    results = evaluate(EvalConfig(agent="teacher", suite="quick", routes=[0, 3], out=str(tmp_path / "ev")), progress=False)
    assert [r["status"] for r in results["routes"]] == ["completed", "completed"]
    assert results["summary"]["ds_mean"] >= 80.0, results["summary"]
    assert results["provenance"]["checkpoint"] == "teacher_cpu_full.pt"


SHIPPED_PRESET_FLOORS = {"basic": ([1, 2], 80.0), "history": ([2, 3], 60.0), "forecast": ([2, 3], 80.0)}
"""Per shipped BEV-preset teacher (results/teacher_cpu_CHANNELS.md): quick routes it completes, and the DS floor of their
mean (basic: 100 on each when shipped, 60 and 42 on routes 0 and 3; history: 60.0 and 97.2, 36.0 and 50.0 on routes 0 and
1; forecast: 100 and 100, 50.0 and 17.5)."""


@pytest.mark.parametrize("channels", sorted(SHIPPED_PRESET_FLOORS))
def test_a_shipped_bev_preset_teacher_loads_and_drives_quick_routes_above_its_floor(tmp_path, channels):
    from pathlib import Path

    routes, floor = SHIPPED_PRESET_FLOORS[channels]
    path = Path(__file__).resolve().parent.parent / "policies" / "checkpoints" / f"teacher_cpu_{channels}.pt"
    ckpt = torch.load(path, weights_only=True)
    assert ckpt["kind"] == "teacher" and ckpt["model_config"]["bev_channels"] == channels
    assert ckpt["command"].startswith("cat-gym train teacher") and f"--bev-channels {channels}" in ckpt["command"]
    results = evaluate(EvalConfig(agent="teacher", checkpoint=str(path), suite="quick", routes=routes, out=str(tmp_path / "ev")), progress=False)
    assert [r["status"] for r in results["routes"]] == ["completed"] * len(routes)
    assert results["summary"]["ds_mean"] >= floor, results["summary"]


def test_a_presets_bf16_becomes_fp32_on_a_cpu_without_native_bf16(monkeypatch):
    """precision None takes the preset's bf16 only where the CPU has bf16 arithmetic; an explicit bf16 stays; the recorded
    command names fp32 where the preset says bf16, so it means the same on either machine."""
    from cat_gym.training import config
    from cat_gym.training.teacher import TeacherTrainConfig, train_command

    assert TeacherTrainConfig.SCHEDULE_PRESETS["cpu"]["precision"] == "bf16"
    monkeypatch.setattr(config, "native_bf16", lambda: False)
    emulated = TeacherTrainConfig(data="d", out="o").resolved()
    assert emulated.precision == "fp32"
    assert TeacherTrainConfig(data="d", out="o", precision="bf16").resolved().precision == "bf16"
    assert "--precision fp32" in train_command(emulated)
    monkeypatch.setattr(config, "native_bf16", lambda: True)
    native = TeacherTrainConfig(data="d", out="o").resolved()
    assert native.precision == "bf16" and "--precision" not in train_command(native)
    assert "--precision fp32" in train_command(TeacherTrainConfig(data="d", out="o", precision="fp32").resolved())
