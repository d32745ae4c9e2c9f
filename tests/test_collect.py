"""cat-gym collect: scene logs of the expert's drives, resumable after a kill."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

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
