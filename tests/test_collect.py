"""cat-gym collect: scene logs of the expert's drives, resumable after a kill."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import cat_gym  # noqa: F401
from cat_gym.data import SceneLog
from cat_gym.data.collect import CollectConfig, collect

ROOT = Path(__file__).resolve().parents[1]


def test_collect_writes_one_log_per_route_with_changing_weather(tmp_path):
    summary = collect(CollectConfig(suite="quick", routes=[0, 1], out=str(tmp_path), workers=1, weather_every=15), progress=False)
    assert summary["routes_written"] == 2 and not summary["errors"]
    files = sorted(tmp_path.glob("*.h5"))
    assert [f.name for f in files] == ["0000_Town02.h5", "0001_Town02.h5"]
    with SceneLog(files[0]) as log:
        assert len(log) > 100
        weathers = {log.weather(t) for t in range(len(log))}
        assert len(weathers) > 1, "the weather should change during a collected route"
        actions = np.stack([log.action(t) for t in range(len(log) - 1)])
        assert np.isfinite(actions).all() and (actions[:, 1] > 0).any()
        assert log.valid_waypoints(0) and log.waypoints(0).shape == (10, 2)
    again = collect(CollectConfig(suite="quick", routes=[0, 1], out=str(tmp_path), workers=1), progress=False)
    assert again["ticks"] == 0, "existing logs must be skipped"


def test_a_killed_collection_leaves_no_half_file_and_resumes(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "cat_gym.cli", "collect", "--suite", "quick", "--out", str(tmp_path), "--workers", "1"]
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline and not list(tmp_path.glob("*.h5")):
        time.sleep(0.1)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    for path in tmp_path.glob("*.h5"):  # every finished file is whole
        with SceneLog(path) as log:
            assert len(log) > 10
    finished_before = len(list(tmp_path.glob("*.h5")))
    assert finished_before < 4, "the kill came after the whole collection"
    assert subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True).returncode == 0
    assert len(list(tmp_path.glob("*.h5"))) == 4
    assert not list(tmp_path.glob("*.partial")), "a temporary file was left behind"


def test_dagger_collection_logs_the_experts_plan_where_the_teacher_drove(tmp_path):
    from cat_gym.data.dataset import SceneLogDataset
    from cat_gym.data.scene_log import DROVE_LABEL, PLAN_LABEL

    cfg = CollectConfig(suite="quick", routes=[0], out=str(tmp_path / "dagger"), workers=1, agent="teacher", label="expert",
                        expert_share=0.5, mix_every=10)
    summary = collect(cfg, progress=False)
    assert summary["routes_written"] == 1 and not summary["errors"], summary
    assert "--label expert --expert-share 0.5" in summary["command"]
    path = tmp_path / "dagger" / "0000_Town02.h5"
    with SceneLog(path) as log:
        assert log.has_plan and log.meta["label"] == "expert" and log.meta["agent"] == "teacher"
        n = len(log)
        drove = np.array([log.labels(t)[DROVE_LABEL] for t in range(n - 1)])
        assert set(np.unique(drove)) == {0.0, 1.0}, "both drivers should have driven segments"
        assert (drove.reshape(-1)[: (n - 1) // 10 * 10].reshape(-1, 10).std(axis=1) == 0).all(), "a segment has one driver"
        teacher_ticks = np.flatnonzero(drove == 0)
        # where the teacher drove, the label is the expert's plan from that pose, not the path the teacher took
        differs = 0
        for t in teacher_ticks[teacher_ticks < n - 30][::5]:
            plan = log.labels(t)[PLAN_LABEL]
            assert np.isfinite(plan).all() and plan.shape == (10, 2)
            np.testing.assert_allclose(log.waypoints(t), plan, atol=1e-4)
            differs += np.abs(log.waypoints(t, own=True) - plan).max() > 0.5
        assert differs > 0, "the expert's plan never differed from the teacher's own path"
        assert log.valid_waypoints(n - 2) and not log.valid_waypoints(n - 1)
        speed = np.array([log.labels(t)["target_speed"] for t in range(n - 1)])
        assert np.isfinite(speed).all(), "the expert's target speed labels every tick"
    # the dataset reads DAgger logs beside expert logs: the plan is the waypoint label, driver labels are no sample keys
    collect(CollectConfig(suite="quick", routes=[1], out=str(tmp_path / "expert"), workers=1), progress=False)
    ds = SceneLogDataset(f"{tmp_path / 'dagger'},{tmp_path / 'expert'}", observation="teacher", preset="cpu", require_valid_waypoints=True)
    assert ds.label_names == ("target_speed",) and len(ds.paths) == 2
    sample = ds[int(teacher_ticks[3])]
    with SceneLog(path) as log:
        np.testing.assert_allclose(sample["waypoints"].numpy(), log.labels(int(teacher_ticks[3]))[PLAN_LABEL], atol=1e-4)
    assert PLAN_LABEL not in sample and DROVE_LABEL not in sample and "target_speed" in sample
    assert len(ds) == (n - 1) + ds.ticks_per_log[1]
    # training sees the relabelled ticks dagger_repeat times as often, the expert's own once
    from cat_gym.training.teacher import TeacherTrainConfig, training_positions

    relabelled = ds.relabelled_mask()
    expected = np.concatenate([np.full(int(count), Path(p).parent.name == "dagger") for p, count in zip(ds.paths, ds.ticks_per_log)])
    np.testing.assert_array_equal(relabelled, expected)
    cfg = TeacherTrainConfig(data="unused", out="unused", keep_stationary=1.0, turn_repeat=1, dagger_repeat=3).resolved()
    positions, _ = training_positions(cfg, ds)
    np.testing.assert_array_equal(np.bincount(positions.indices, minlength=len(ds)), 1 + 2 * relabelled)
    with pytest.raises(ValueError, match="dagger_repeat"):
        TeacherTrainConfig(dagger_repeat=0).resolved()


def test_a_learned_driver_collects_routes_in_lockstep_with_the_logs_of_one_at_a_time(tmp_path):
    # the teacher drives route 0 (172 m) beside route 3 (247 m, so route 0 spends all its ticks in shared passes), one
    # forward pass per tick for the two, then route 0 alone
    cfg = dict(suite="quick", workers=1, agent="teacher", label="expert", expert_share=0.25)
    together = collect(CollectConfig(routes=[0, 3], out=str(tmp_path / "together"), **cfg), progress=False)
    alone = collect(CollectConfig(routes=[0], out=str(tmp_path / "alone"), **cfg), progress=False)
    assert together["routes_written"] == 2 and alone["routes_written"] == 1, (together, alone)
    name = "0000_Town02.h5"
    assert (tmp_path / "together" / name).read_bytes() == (tmp_path / "alone" / name).read_bytes()


def test_collect_refuses_a_learned_driver_without_the_expert_as_labeller(tmp_path):

    with pytest.raises(ValueError, match="label"):
        collect(CollectConfig(suite="quick", routes=[0], out=str(tmp_path), workers=1, agent="teacher"), progress=False)
    with pytest.raises(ValueError, match="expert_share"):
        collect(CollectConfig(suite="quick", routes=[0], out=str(tmp_path), workers=1, agent="teacher", label="expert", expert_share=1.5),
                progress=False)
    with pytest.raises(ValueError, match="own logs"):
        collect(CollectConfig(suite="quick", routes=[0], out=str(tmp_path), workers=1, label="expert"), progress=False)


def test_the_ray_backend_writes_the_logs_of_the_local_backend(tmp_path):
    """Ray actors send their logs back: the same file, byte for byte, as a local collection."""

    ray = pytest.importorskip("ray")
    try:
        for backend in ("local", "ray"):
            summary = collect(CollectConfig(suite="quick", routes=[0], out=str(tmp_path / backend), workers=1, backend=backend), progress=False)
            assert summary["routes_written"] == 1 and not summary["errors"]
        assert "--backend ray" in summary["command"]
    finally:
        ray.shutdown()
    local, on_ray = (tmp_path / "local" / "0000_Town02.h5").read_bytes(), (tmp_path / "ray" / "0000_Town02.h5").read_bytes()
    assert local == on_ray and not list((tmp_path / "ray").glob("*.partial"))


def test_the_collection_bench_times_lockstep_against_one_route_at_a_time(tmp_path):
    from cat_gym.data.collect import bench_collect

    out = tmp_path / "bench.json"
    result = bench_collect("teacher", [0], suite="quick", out=str(out), progress=False)
    assert result["lockstep"]["slots"] == 16 and result["one_at_a_time"]["slots"] == 1
    for mode in ("lockstep", "one_at_a_time"):
        assert result[mode]["errors"] == 0 and result[mode]["ticks"] > 100 and result[mode]["ticks_per_cpu_s"] > 0
    assert result["speedup_per_cpu_s"] == round(result["lockstep"]["ticks_per_cpu_s"] / result["one_at_a_time"]["ticks_per_cpu_s"], 2)
    assert result["command"].startswith("cat-gym bench --collect teacher --suite quick --routes 0")
    assert json.loads(out.read_text())["command"] == result["command"]
