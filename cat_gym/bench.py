"""``cat-gym bench``: throughput of the simulator against highway-env, in one run.

Reported, all measured in the same process:

* steps/s of ``CatUrban-Teacher-v0`` (dense Town05, full BEV) driven by the
  route follower (only ``env.step`` is timed), split into world tick, criteria
  and BEV rendering;
* steps/s of highway-env's ``intersection-v0`` with ``policy_frequency=15`` (one
  simulation tick per step, the unit of ours), and the ratio;
* steps/s of ``CatUrban-Student-v0`` (same scene, three cameras) at the paper
  size (3 x 480x270) and the ``cpu`` preset (3 x 160x90), split into simulation
  (world + criteria), BEV and cameras;
* step time against the number of actors (vehicles + pedestrians);
* reset time after the first reset, and the process's resident memory.
"""

from __future__ import annotations

import json
import platform
import resource
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np

import cat_gym  # noqa: F401
from policies.route_follower import RouteFollower


WARMUP_STEPS = 200
"""Untimed steps before each cat-gym measurement (a tenth of them for highway-env)."""


@dataclass
class BenchConfig:
    steps: int = 2000
    """Timed steps per measurement."""
    actor_counts: tuple[int, ...] = (50, 100, 200, 400)
    town: str = "Town05"
    out: str | None = None
    """Write the results as JSON here (e.g. results/bench.json)."""


def _rss_mb() -> float:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_cat_env(steps: int, env_id: str = "CatUrban-Teacher-v0", **settings) -> dict:
    env = gym.make(env_id, **settings)
    agent = RouteFollower()
    env.reset(seed=0)
    for _ in range(WARMUP_STEPS):  # untimed: first calls load compiled kernels and warm caches
        _, _, terminated, truncated, _ = env.step(agent.act(env))
        if terminated or truncated:
            env.reset(seed=0)
    base = env.unwrapped
    base.reset_profile()
    total = 0.0
    done_steps = 0
    episodes = 0
    while done_steps < steps:
        action = agent.act(env)
        t0 = time.perf_counter()
        _, _, terminated, truncated, info = env.step(action)
        total += time.perf_counter() - t0
        done_steps += 1
        if terminated or truncated:
            episodes += 1
            env.reset(seed=episodes)
    profile = {k: v / done_steps * 1e6 for k, v in base.profile.items()}
    out = {
        "steps": done_steps,
        "steps_per_s": done_steps / total,
        "step_us": total / done_steps * 1e6,
        "split_us": profile,
        "num_vehicles": info["num_vehicles"],
        "num_pedestrians": info["num_pedestrians"],
    }
    env.close()
    return out


def time_highway(steps: int) -> dict:
    import highway_env  # noqa: F401  (registers highway-env's ids)

    env = gym.make("intersection-v0")
    env.unwrapped.configure({"policy_frequency": 15, "simulation_frequency": 15})
    env.reset(seed=0)
    for _ in range(WARMUP_STEPS // 10):  # untimed, as for cat-gym (highway-env steps are slower)
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset(seed=0)
    total = 0.0
    vehicles = []
    for i in range(steps):
        action = env.action_space.sample()
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        total += time.perf_counter() - t0
        vehicles.append(len(env.unwrapped.road.vehicles))
        if terminated or truncated:
            env.reset(seed=i)
    env.close()
    return {"steps": steps, "steps_per_s": steps / total, "step_us": total / steps * 1e6, "mean_vehicles": float(np.mean(vehicles))}


def time_resets(n: int = 10, **settings) -> dict:
    env = gym.make("CatUrban-Teacher-v0", **settings)
    t0 = time.perf_counter()
    env.reset(seed=0)
    first = time.perf_counter() - t0
    times = []
    for i in range(1, n + 1):
        t0 = time.perf_counter()
        env.reset(seed=i)
        times.append(time.perf_counter() - t0)
    env.close()
    return {"first_reset_ms": first * 1e3, "reset_ms_mean": float(np.mean(times)) * 1e3, "reset_ms_max": float(np.max(times)) * 1e3}


_ONE_ENV_SCRIPT = """
import gymnasium as gym, cat_gym
from cat_gym.bench import _rss_mb
from policies.route_follower import RouteFollower
env = gym.make("CatUrban-Teacher-v0", town={town!r}, traffic="dense")
env.reset(seed=0)
agent = RouteFollower()
for _ in range(300):
    _, _, terminated, truncated, _ = env.step(agent.act(env))
    if terminated or truncated:
        env.reset()
print(_rss_mb())
"""


def one_env_rss_mb(town: str) -> float:
    """Resident memory (MB) of a fresh process holding one dense env after 300 steps."""
    import subprocess

    out = subprocess.run([sys.executable, "-c", _ONE_ENV_SCRIPT.format(town=town)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def run_bench(cfg: BenchConfig) -> dict:
    results: dict = {"config": asdict(cfg), "python": sys.version.split()[0], "machine": platform.machine(), "processor_count": _cpu_count()}
    print(f"cat-gym bench: {cfg.steps} timed steps per measurement")
    results["resets"] = time_resets(town=cfg.town, traffic="dense")
    print(f"  reset: first {results['resets']['first_reset_ms']:.0f} ms, then mean {results['resets']['reset_ms_mean']:.1f} ms "
          f"(max {results['resets']['reset_ms_max']:.1f} ms)")
    cat = time_cat_env(cfg.steps, town=cfg.town, traffic="dense", bev_channels="full")
    results["teacher"] = cat
    split = ", ".join(f"{k} {v:.0f} us" for k, v in cat["split_us"].items())
    print(f"  CatUrban-Teacher-v0 {cfg.town} dense ({cat['num_vehicles']} vehicles, {cat['num_pedestrians']} pedestrians), full BEV: "
          f"{cat['steps_per_s']:.0f} steps/s ({cat['step_us']:.0f} us/step: {split})")
    student = []
    for preset in ("paper", "cpu"):
        r = time_cat_env(max(cfg.steps // 4, 200), "CatUrban-Student-v0", town=cfg.town, traffic="dense", preset=preset)
        sp = r["split_us"]
        row = {"preset": preset, "camera_size": list(cat_gym_presets()[preset]["camera_size"]), **r,
               "simulation_us": sp["world"] + sp["criteria"], "bev_us": sp["bev"], "cameras_us": sp["cameras"]}
        student.append(row)
        w, h = row["camera_size"]
        print(f"  CatUrban-Student-v0 {cfg.town} dense, 3 x {w}x{h} ({preset}): {r['steps_per_s']:.0f} steps/s "
              f"({r['step_us']:.0f} us/step: simulation {row['simulation_us']:.0f}, BEV {row['bev_us']:.0f}, cameras {row['cameras_us']:.0f} us)")
    results["student"] = student
    hw = time_highway(cfg.steps)
    results["highway_intersection"] = hw
    print(f"  highway-env intersection-v0, policy_frequency=15 (~{hw['mean_vehicles']:.0f} vehicles): {hw['steps_per_s']:.0f} steps/s")
    results["ratio_vs_highway"] = cat["steps_per_s"] / hw["steps_per_s"]
    print(f"  ratio CatUrban-Teacher / intersection-v0: {results['ratio_vs_highway']:.1f}x")
    scaling = []
    for n in cfg.actor_counts:
        peds = n // 5
        r = time_cat_env(max(cfg.steps // 2, 200), town=cfg.town, traffic="dense", num_vehicles=n - peds, num_pedestrians=peds)
        scaling.append({"actors": n, "vehicles": n - peds, "pedestrians": peds, "step_us": r["step_us"], "split_us": r["split_us"]})
        print(f"  {n:4d} actors ({n - peds} vehicles, {peds} pedestrians): {r['step_us']:.0f} us/step "
              f"(world {r['split_us'].get('world', 0):.0f} us)")
    results["actor_scaling"] = scaling
    results["step_time_ratio_max_vs_min_actors"] = scaling[-1]["step_us"] / scaling[0]["step_us"]
    print(f"  step time {cfg.actor_counts[-1]} / {cfg.actor_counts[0]} actors: {results['step_time_ratio_max_vs_min_actors']:.2f}x")
    results["rss_mb"] = _rss_mb()
    results["rss_one_env_mb"] = one_env_rss_mb(cfg.town)
    print(f"  resident memory: {results['rss_one_env_mb']:.0f} MB for a process with one dense {cfg.town} env, "
          f"{results['rss_mb']:.0f} MB for this bench process (with highway-env)")
    if cfg.out:
        path = Path(cfg.out)
        path.parent.mkdir(parents=True, exist_ok=True)
        results["command"] = (f"cat-gym bench --steps {cfg.steps} --actors {' '.join(map(str, cfg.actor_counts))} "
                              f"--town {cfg.town} --out {cfg.out}")
        path.write_text(json.dumps(results, indent=2))
        print(f"  written to {path}")
    return results


def cat_gym_presets() -> dict:
    from cat_gym.presets import PRESETS

    return PRESETS


def _cpu_count() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
