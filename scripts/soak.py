#!/usr/bin/env python
"""Memory soak: resident memory of long runs, sampled as they go.

    python scripts/soak.py envs --steps 100000 --out results/soak.json
    python scripts/soak.py evaluate --out results/soak.json -- --agent teacher --suite town0205 --repetitions 3

``envs`` steps ``CatUrban-Both-v0`` and ``CatUrbanMulti-v0`` (``--preset`` sizes, dense
traffic; every ego driven along its route by the route follower, a reset at every episode
end and every ``--reset-every`` steps, a new weather every ``--weather-every`` steps) and records this process's resident memory every
``--every`` steps. ``evaluate`` runs ``cat-gym evaluate`` with the arguments after ``--`` and
records the resident memory of each of its worker processes every second. Each run is one
entry of the JSON file (kept with the others there), with its command, the samples, and the
growth from the mean of the first quarter to the mean of the last quarter of the samples
after the first reset (envs) or after the first tenth of each worker's run (evaluate);
``summarize`` recomputes those figures from the stored samples. Goal: under 5 %.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_GROWTH = 0.05


def rss_mb(pid: int | str = "self") -> float | None:
    """Resident memory of a process, MiB (Linux /proc); None when it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def children(pid: int) -> list[int]:
    """Direct and indirect child processes of ``pid``."""
    out, todo = [], [pid]
    while todo:
        parent = todo.pop()
        try:
            kids = [int(k) for k in Path(f"/proc/{parent}/task/{parent}/children").read_text().split()]
        except FileNotFoundError:
            kids = []
        out += kids
        todo += kids
    return out


def growth(samples: list[float]) -> float:
    """Relative growth from the mean of the first quarter of ``samples`` to the mean of the last
    quarter (resident memory moves by 10-20 % with the town and traffic of the moment, so single
    samples say little)."""
    n = len(samples) // 4
    if n < 1:
        return 0.0
    first, last = sum(samples[:n]) / n, sum(samples[-n:]) / n
    return (last - first) / first if first else 0.0


def summarize(run: dict) -> dict:
    """The growth figures of a run from its samples (written with the samples, and again by ``summarize``)."""
    if run["kind"] == "env":
        after = [x["rss_mb"] for x in run["samples"] if run["first_reset_step"] is not None and x["step"] >= run["first_reset_step"]]
        run["growth_after_first_reset"] = round(growth(after), 4)
        run["rss_mb_range"] = [min(after), max(after)] if after else None
    else:
        run["growth_per_worker"] = {pid: round(growth([x["rss_mb"] for x in s[len(s) // 10:]]), 4) for pid, s in run["workers"].items()}
        run["note"] = ("per process (the workers and multiprocessing's resource tracker), after the first tenth of the run (the workers "
                       "load their agent and towns first)")
    return run


def soak_env(env_id: str, steps: int, every: int, preset: str, reset_every: int, weather_every: int, seed: int) -> dict:
    import numpy as np

    from cat_gym.registration import MULTI_AGENT_ENVIRONMENTS, make_env
    from cat_gym.world.weather import WEATHER_NAMES
    from policies.route_follower import RouteFollower

    multi = env_id in MULTI_AGENT_ENVIRONMENTS
    settings = {"preset": preset, "traffic": "dense"} | ({"num_agents": 2, "observation": "both"} if multi else {})
    env = make_env(env_id, **settings)
    rng = np.random.default_rng(seed)
    driver = RouteFollower()
    env.reset(seed=seed)
    resets, samples, first_reset_at = 1, [], None
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        if multi:
            env.step({a: driver.act(env.agent_state(a)) for a in env.agents})
            done = not env.agents
        else:
            out = env.step(driver.act(env.unwrapped))
            done = out[2] or out[3]
        if done or step % reset_every == 0:
            env.reset(seed=seed + step)
            resets += 1
            if first_reset_at is None:
                first_reset_at = step
        if step % weather_every == 0:
            weather = WEATHER_NAMES[int(rng.integers(len(WEATHER_NAMES)))]
            (env if multi else env.unwrapped).set_weather(weather)
        if step % every == 0:
            samples.append({"step": step, "rss_mb": round(rss_mb(), 1), "resets": resets})
            print(f"{env_id}: step {step}, {samples[-1]['rss_mb']} MiB, {resets} resets", flush=True)
    env.close()
    return summarize({"kind": "env", "env_id": env_id, "settings": settings, "steps": steps, "resets": resets, "first_reset_step": first_reset_at,
                      "seconds": round(time.perf_counter() - t0, 1), "samples": samples})


def soak_evaluate(args: list[str], every_s: float) -> dict:
    cmd = [sys.executable, "-m", "cat_gym.cli", "evaluate", *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    series: dict[int, list[dict]] = {}
    t0 = time.perf_counter()
    while proc.poll() is None:
        for pid in children(proc.pid):
            value = rss_mb(pid)
            if value is not None:
                series.setdefault(pid, []).append({"t_s": round(time.perf_counter() - t0, 1), "rss_mb": round(value, 1)})
        time.sleep(every_s)
    stderr = proc.stderr.read() if proc.stderr else ""
    workers = {str(pid): s for pid, s in series.items() if len(s) >= 10}  # the spawn helpers live a moment only
    return summarize({"kind": "evaluate", "command": "cat-gym evaluate " + " ".join(args), "returncode": proc.returncode,
                      "seconds": round(time.perf_counter() - t0, 1), "workers": workers, "stderr_tail": stderr[-2000:] if proc.returncode else ""})


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    own = argv[: argv.index("--")] if "--" in argv else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("envs", "evaluate", "summarize"), help="summarize: recompute the growth figures of --out from its samples")
    parser.add_argument("--steps", type=int, default=100_000)
    parser.add_argument("--every", type=int, default=1000, help="envs: steps between memory samples")
    parser.add_argument("--preset", default="cpu", choices=("cpu", "paper"))
    parser.add_argument("--reset-every", type=int, default=3000, help="envs: reset at least this often")
    parser.add_argument("--weather-every", type=int, default=500)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="results/soak.json")
    args = parser.parse_args(own)
    sys.path.insert(0, str(ROOT))
    import cat_gym  # noqa: F401
    from cat_gym.files import atomic_write_json

    out = Path(args.out)
    runs = json.loads(out.read_text()).get("runs", []) if out.exists() else []
    command = "python scripts/soak.py " + " ".join(argv)
    if args.what == "summarize":
        runs = [summarize(r) for r in runs]
        atomic_write_json(out, {"goal_growth": GOAL_GROWTH, "runs": runs})
        print(json.dumps([{k: v for k, v in r.items() if k not in ("samples", "workers")} for r in runs], indent=2))
        return 0
    if args.what == "envs":
        new = [soak_env(env_id, args.steps, args.every, args.preset, args.reset_every, args.weather_every, args.seed)
               for env_id in ("CatUrban-Both-v0", "CatUrbanMulti-v0")]
        ok = all(r["growth_after_first_reset"] < GOAL_GROWTH for r in new)
    else:
        new = [soak_evaluate(extra, 1.0)]
        ok = new[0]["returncode"] == 0 and all(g < GOAL_GROWTH for g in new[0]["growth_per_worker"].values())
    for r in new:
        r["command"] = command if r["kind"] == "env" else r["command"]
        r["soak_command"] = command
        r["date"] = time.strftime("%Y-%m-%d")
    kept = [r for r in runs if not any((r.get("kind"), r.get("env_id"), r.get("command")) == (n.get("kind"), n.get("env_id"), n.get("command"))
                                       for n in new)]
    atomic_write_json(out, {"goal_growth": GOAL_GROWTH, "runs": kept + new})
    print(json.dumps([{k: v for k, v in r.items() if k not in ("samples", "workers")} for r in new], indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
