"""cat-gym evaluate: results format, resuming after a kill, crashing agents."""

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
from cat_gym.benchmark.evaluate import EvalConfig, evaluate
from cat_gym.benchmark.table import make_table

ROOT = Path(__file__).resolve().parents[1]


class CrashingAgent:
    """Drives like the naive follower, then raises on its 30th tick of route 1."""

    name = "crashing"
    observation = "none"

    def __init__(self):
        from policies.route_follower import RouteFollower

        self.inner = RouteFollower()
        self.ticks = 0
        self.routes = 0

    def reset(self, env):
        self.ticks = 0
        self.routes += 1

    def act(self, env, obs=None):
        self.ticks += 1
        if self.routes == 2 and self.ticks == 30:
            raise RuntimeError("agent exploded")
        return self.inner.act(env)


def test_results_file_matches_the_contract(tmp_path):
    results = evaluate(EvalConfig(agent="expert", suite="quick", routes=[0, 2], out=str(tmp_path / "ev")), progress=False)
    on_disk = json.loads((tmp_path / "ev" / "results.json").read_text())
    assert on_disk["routes"] == results["routes"]
    assert {"agent", "suite", "repetitions", "routes", "summary"} <= set(on_disk)
    assert len(on_disk["routes"]) == 2
    for record in on_disk["routes"]:
        assert {"route", "town", "weather", "repetition", "length_m", "driven_m", "outside_lane_pct", "rc", "is", "ds", "status", "infractions"} <= set(record)
    summary = on_disk["summary"]
    assert {"ds_mean", "ds_std", "rc_mean", "rc_std", "is_mean", "is_std", "km_driven", "per_km"} <= set(summary)
    assert set(summary["per_km"]) == {"ped", "veh", "lc", "red", "or", "dev", "to", "blk"}
    assert "| expert |" in make_table([on_disk], "markdown")
    provenance = on_disk["provenance"]
    assert provenance["command"] == on_disk["command"] and provenance["cat_gym_version"] == cat_gym.__version__
    assert provenance["date"].endswith("Z") and "checkpoint" not in provenance  # the expert loads none


def test_a_crashing_agent_is_recorded_not_fatal(tmp_path):
    results = evaluate(EvalConfig(agent="test_evaluate:CrashingAgent", suite="quick", routes=[0, 1, 2], out=str(tmp_path / "crash")), progress=False)
    statuses = [r["status"] for r in results["routes"]]
    assert len(statuses) == 3
    assert statuses[1] == "failed" and statuses[0] != "failed" and statuses[2] != "failed"
    failed = results["routes"][1]
    assert failed["ds"] == 0.0 and "agent exploded" in failed["error"]
    assert failed["rc"] < 100.0


def _run_cli(out, extra=()):
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "cat_gym.cli", "evaluate", "--agent", "expert", "--suite", "quick", "--repetitions", "2", "--workers", "1",
           "--out", str(out), *extra]
    return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _routes(path):
    data = json.loads((Path(path) / "results.json").read_text())
    return sorted(data["routes"], key=lambda r: (r["repetition"], r["route"]))


def test_evaluate_resumes_after_a_kill_with_the_same_results(tmp_path):
    full = _run_cli(tmp_path / "full")
    killed = _run_cli(tmp_path / "killed")
    records = tmp_path / "killed" / "records.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline:
        if records.exists() and len(records.read_text().splitlines()) >= 2:
            break
        time.sleep(0.2)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    done_before = len(records.read_text().splitlines())
    assert 1 <= done_before < 8, "the kill came too late to test resuming"
    resumed = _run_cli(tmp_path / "killed")
    assert resumed.wait(timeout=600) == 0
    assert full.wait(timeout=600) == 0
    kept = [json.loads(line) for line in records.read_text().splitlines()]
    assert len(kept) == 8, "resuming must run only the routes that were not finished"
    a, b = _routes(tmp_path / "full"), _routes(tmp_path / "killed")
    assert a == b
    assert len({r["repetition"] for r in a}) == 2


def test_resuming_with_other_settings_is_refused(tmp_path):
    evaluate(EvalConfig(agent="expert", suite="quick", routes=[0], out=str(tmp_path / "ev")), progress=False)
    with pytest.raises(ValueError, match="other settings"):
        evaluate(EvalConfig(agent="route_follower", suite="quick", routes=[0], out=str(tmp_path / "ev")), progress=False)


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="valid suites"):
        evaluate(EvalConfig(suite="nope"), progress=False)
    with pytest.raises(ValueError, match="outside suite"):
        evaluate(EvalConfig(suite="quick", routes=[99]), progress=False)


def test_the_recorded_command_repeats_routes_and_agent_arguments():
    import shlex

    from cat_gym.benchmark.evaluate import eval_command

    cfg = EvalConfig(agent="teacher", suite="longest6", routes=[0, 6], seed=3, agent_kwargs={"controller": {"aim_index": 2}}, out="runs/x")
    words = shlex.split(eval_command(cfg))
    assert words[:2] == ["cat-gym", "evaluate"] and words[words.index("--routes") + 1] == "0,6"
    assert json.loads(words[words.index("--agent-kwargs") + 1]) == {"controller": {"aim_index": 2}}
    assert "--routes" not in eval_command(EvalConfig()) and "--agent-kwargs" not in eval_command(EvalConfig())
    words = shlex.split(eval_command(EvalConfig(routes=[7, 0, 1, 2, 3, 10, 11, 5])))
    assert words[words.index("--routes") + 1] == "7,0:4,10:12,5"


@pytest.mark.parametrize("routes", [[0], [0, 3, 5, 6, 7, 8], [9, 8, 7], [4, 5, 4, 5], list(range(40))])
def test_routes_text_reads_back_to_the_same_positions(routes):
    from cat_gym.benchmark.suites import parse_routes, routes_text

    assert parse_routes(routes_text(routes)) == routes
    assert routes_text(list(range(40))) == "0:40" and parse_routes(None) is None


def test_bad_routes_text_raises_naming_the_form():
    from cat_gym.benchmark.suites import parse_routes

    with pytest.raises(ValueError, match="a:b"):
        parse_routes("0,x")


def test_trace_writes_the_context_of_each_counted_infraction(tmp_path):
    """The blind route follower runs a red light and into actors on quick route 0: each gets a trace entry."""
    from cat_gym.benchmark.trace import TRACE, TRACED_KINDS
    from cat_gym.world.traffic_kernels import WHY_NAMES

    cfg = EvalConfig(agent="route_follower", suite="quick", routes=[0], out=str(tmp_path / "ev"), trace=True)
    results = evaluate(cfg, progress=False)
    counted = [r for r in results["routes"][0]["infractions"] if r["kind"] in TRACED_KINDS]
    entries = [json.loads(line) for line in (tmp_path / "ev" / TRACE).read_text().splitlines()]
    assert counted and [e["infraction"] for e in entries] == counted
    assert "--trace" in results["command"] and "trace" not in results["routes"][0]
    vehicles = 0
    for entry in entries:
        assert entry["route"] == "quick/0000_Town02" and entry["repetition"] == 0
        assert 0 < len(entry["history"]) <= 30 and entry["history"][-1]["t"] == pytest.approx(entry["infraction"]["t"])
        assert entry["ego"]["speed"] == entry["history"][-1]["speed"]
        if entry["infraction"]["kind"] in ("vehicle", "pedestrian"):
            actor = entry["actor"]
            assert actor["kind"] == entry["infraction"]["kind"] and actor["id"] == entry["infraction"]["actor_id"]
            assert abs(actor["x_m"]) < 10.0 and abs(actor["y_m"]) < 10.0  # touching the ego
            if actor["kind"] == "vehicle":
                assert actor["why"] in WHY_NAMES and actor["length_m"] > actor["width_m"] > 0
                vehicles += 1
    assert vehicles  # the blind follower hits at least one vehicle there
    plain = evaluate(EvalConfig(agent="route_follower", suite="quick", routes=[0], out=str(tmp_path / "plain")), progress=False)
    assert plain["routes"][0]["ds"] == results["routes"][0]["ds"]  # tracing changes nothing


def test_trace_keeps_the_agents_scalars_and_labels():
    from cat_gym.benchmark.trace import _agent_scalars

    info = {"brake_prob": np.float32(0.25), "guard": "pedestrian", "stopped": True, "waypoints": np.stack([np.arange(1.0, 11.0), np.zeros(10)], 1),
            "command_probs": np.zeros(6), "nothing": None}
    assert _agent_scalars(info) == {"brake_prob": 0.25, "guard": "pedestrian", "plan_mps": 4.0}


def test_trace_writes_where_the_ego_stood_long():
    """A standstill of min_stop_s or more gets an entry with its start, length and guard
    seconds; a shorter one none; one cut by the route's end comes from finish()."""
    import gymnasium as gym

    from cat_gym.benchmark.trace import InfractionTrace

    env = gym.make("CatUrban-Teacher-v0", town="Town02", traffic="empty")
    env.reset(seed=0)
    trace = InfractionTrace(min_stop_s=2.0)
    brake, go = np.array([0.0, -1.0]), np.array([0.0, 0.6])
    entries = []
    for _ in range(25):  # 2.5 s stood (the ego starts at rest), then drive off
        entries += trace.after_step(env, brake, {"guard": "red_light", "waypoints": np.zeros((10, 2))})
        env.step(brake)
    assert entries == []
    for _ in range(20):
        env.step(go)
        entries += trace.after_step(env, go, {})
    stops = [e["stop"] for e in entries if "stop" in e]
    assert len(stops) == 1 and stops[0]["ended"] == "moved"
    stop = stops[0]
    assert stop["duration_s"] == pytest.approx(2.5) and stop["guard_s"] == {"red_light": 2.5} and stop["plan_mps"] == 0.0
    assert stop["t"] <= 0.1 and stop["vehicles"] == [] and isinstance(stop["pedestrians"], list)
    for _ in range(15):  # stopped again, 1.5 s: too short
        env.step(brake)
        entries += trace.after_step(env, brake, {})
    moving = next(i for i, e in enumerate(entries) if "stop" in e)
    assert trace.finish(env) == [] and entries[moving + 1:] == []
    for _ in range(30):
        env.step(brake)
        trace.after_step(env, brake, {})
    (last,) = trace.finish(env)
    assert last["stop"]["ended"] == "route_end" and last["stop"]["guard_s"] == {"none": last["stop"]["duration_s"]}
    assert last["stop"]["duration_s"] >= 3.0 and trace.finish(env) == []
    with pytest.raises(ValueError, match="min_stop_s"):
        InfractionTrace(min_stop_s=0)


def _random_teacher(path) -> str:
    """A small untrained teacher that drives (every branch's first pass steps about 1 m per 0.25 s, the
    brake classifier says go) with random weights elsewhere, so its plans depend on what it sees."""
    import torch

    from cat_gym.training.common import atomic_torch_save, make_checkpoint
    from policies.teacher import Teacher, TeacherConfig

    torch.manual_seed(0)
    cfg = TeacherConfig.from_preset("cpu", "full", base_width=8, hidden_dim=32, speed_dim=8, goal_dim=8, command_dim=4, cast_hidden=16,
                                    refine_iterations=1)
    model = Teacher(cfg)
    with torch.no_grad():
        model.head.cast_out.bias[:, 0, 0] += 1.0
        model.brake_mlp[-1].bias.fill_(-5.0)
    return str(atomic_torch_save(make_checkpoint("teacher", model, cfg.as_dict()), path))


def test_lockstep_and_parallel_workers_give_the_records_of_one_route_at_a_time(tmp_path):
    """A learned agent drives the routes of a worker in lockstep (one forward pass for all): the records
    are those of each route driven alone, and the same on 1 and 2 workers."""
    checkpoint = _random_teacher(tmp_path / "random.pt")
    keys = ("route", "repetition", "ds", "rc", "driven_m", "status", "infractions")

    def records(routes, workers, name):
        results = evaluate(EvalConfig(agent="teacher", checkpoint=checkpoint, suite="quick", routes=routes, repetitions=1, workers=workers,
                                      out=str(tmp_path / name)), progress=False)
        return {r["route"]: {k: r[k] for k in keys} for r in results["routes"]}

    together = records([0, 1, 3], 1, "together")
    provenance = json.loads((tmp_path / "together" / "results.json").read_text())["provenance"]
    import hashlib

    assert provenance["checkpoint"] == "random.pt"
    assert provenance["checkpoint_sha256"] == hashlib.sha256(Path(checkpoint).read_bytes()).hexdigest()
    assert len({r["driven_m"] for r in together.values()}) == 3 and all(r["status"] != "failed" for r in together.values())
    for index, route in zip((0, 1, 3), sorted(together)):
        assert records([index], 1, f"alone{index}") == {route: together[route]}
    assert records([0, 1, 3], 2, "two_workers") == together


def test_workers_end_with_a_killed_evaluation(tmp_path):
    """A parent killed by a signal runs no clean-up: its spawned workers must not go on driving for nobody."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "cat_gym.cli", "evaluate", "--agent", "expert", "--suite", "longest6", "--workers", "2",
           "--out", str(tmp_path / "ev")]  # routes of 1-2 km: each drive lasts longer than the wait below
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def workers() -> list[int]:
        try:
            return [int(k) for k in Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()]
        except FileNotFoundError:
            return []

    deadline = time.time() + 120
    while time.time() < deadline and len(workers()) < 3:  # the resource tracker and 2 workers
        time.sleep(0.2)
    children = workers()
    assert len(children) >= 3, "the evaluation never started its workers"
    time.sleep(3.0)  # the workers are driving
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 4
    while time.time() < deadline and any(Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid) for pid in children):
        time.sleep(0.2)
    alive = [pid for pid in children if Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid)]
    for pid in alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive, "workers went on after their evaluation was killed"


PARENT_DIES_FIRST = """
import multiprocessing, os, sys, time

def child(path):
    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(1.5)  # the parent dies meanwhile: by now this process is re-parented
    from cat_gym.processes import exit_with_parent
    exit_with_parent()
    time.sleep(60)  # would drive on for nobody

if __name__ == "__main__":
    multiprocessing.get_context("spawn").Process(target=child, args=(sys.argv[1],)).start()
    time.sleep(0.5)
    os._exit(0)  # no clean-up, as under a signal
"""


def test_a_worker_whose_parent_died_before_it_watched_ends_too(tmp_path):
    """exit_with_parent compares with the process that started the worker, not with whoever is its parent by then."""
    script, pid_file = tmp_path / "parent.py", tmp_path / "child.pid"
    script.write_text(PARENT_DIES_FIRST)
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    subprocess.run([sys.executable, str(script), str(pid_file)], cwd=tmp_path, env=env, check=True, timeout=60)
    deadline = time.time() + 30
    while time.time() < deadline and not pid_file.is_file():
        time.sleep(0.1)
    pid = int(pid_file.read_text())
    deadline = time.time() + 20
    while time.time() < deadline and Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid):
        time.sleep(0.2)
    alive = Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid)
    if alive:
        os.kill(pid, signal.SIGKILL)
    assert not alive, "the worker went on after its parent was gone"


def _state(pid: int) -> str:
    try:
        return next(line for line in Path(f"/proc/{pid}/status").read_text().splitlines() if line.startswith("State:")).lower()
    except (FileNotFoundError, StopIteration):
        return "zombie"


def test_the_ray_backend_writes_the_records_of_the_local_backend(tmp_path):
    """A local Ray instance: the same records, bit for bit, as the local backend (two quick routes), resumed alike."""
    ray = pytest.importorskip("ray")
    keys = ("route", "town", "weather", "repetition", "length_m", "driven_m", "outside_lane_pct", "rc", "is", "ds", "status", "infractions")

    def records(backend, name, routes=None):
        results = evaluate(EvalConfig(agent="expert", suite="quick", routes=routes, workers=2, backend=backend, out=str(tmp_path / name)),
                           progress=False)
        return [{k: r[k] for k in keys} for r in results["routes"]], results

    try:
        local, _ = records("local", "local", routes=[0, 2])
        # a folder holding route 0 from the local backend: Ray drives only route 2, and its record is the local one
        records("local", "partial", routes=[0])
        lines = (tmp_path / "partial" / "records.jsonl").read_text().splitlines()
        on_ray, results = records("ray", "partial", routes=[0, 2])
        assert json.dumps(on_ray) == json.dumps(local) and len(local) == 2
        assert "--backend ray" in results["command"]
        kept = (tmp_path / "partial" / "records.jsonl").read_text().splitlines()
        assert kept[:1] == lines and len(kept) == 2
    finally:
        ray.shutdown()
    with pytest.raises(ValueError, match="backend"):
        evaluate(EvalConfig(agent="expert", suite="quick", backend="dask", out=str(tmp_path / "bad")), progress=False)
