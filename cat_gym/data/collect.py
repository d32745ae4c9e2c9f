"""``cat-gym collect``: drive the expert over a suite and write one scene log per route.

The weather changes every ``weather_every`` ticks (a name drawn from the route's
seed), so one route's log shows several looks; the world and the BEV do not depend
on it. Logs are named after the routes (``0123_Town05.h5``) and written atomically:
killed and started again, a collection skips the routes whose file exists and
redoes the one that was cut. Collection runs in the base ``CatUrbanEnv``, which
renders no image: observations are rendered from the logs when they are loaded.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cat_gym.benchmark.evaluate import task_seed
from cat_gym.benchmark.suites import RouteSpec, get_suite
from cat_gym.data.scene_log import SceneLogWriter
from cat_gym.world.weather import WEATHER_NAMES


@dataclass
class CollectConfig:
    suite: str = "train"
    out: str = "data/train"
    workers: int = 2
    agent: str = "expert"
    seed: int = 0
    weather_every: int = 20
    """Ticks between weather changes (0: the route's weather throughout)."""
    routes: list[int] | None = None
    """Only these suite positions (None: all)."""


def command_line(cfg: CollectConfig) -> str:
    """The ``cat-gym collect`` command that repeats this collection."""
    text = f"cat-gym collect --suite {cfg.suite} --out {cfg.out} --workers {cfg.workers} --seed {cfg.seed}"
    if cfg.agent != "expert":
        text += f" --agent {cfg.agent}"
    if cfg.weather_every != CollectConfig.weather_every:
        text += f" --weather-every {cfg.weather_every}"
    if cfg.routes is not None:
        parts, routes, k = [], sorted(set(cfg.routes)), 0
        while k < len(routes):
            j = k
            while j + 1 < len(routes) and routes[j + 1] == routes[j] + 1:
                j += 1
            parts.append(str(routes[k]) if j == k else f"{routes[k]}:{routes[j] + 1}")
            k = j + 1
        text += " --routes " + ",".join(parts)
    return text


def log_name(spec: RouteSpec) -> str:
    return f"{spec.index:04d}_{spec.town}.h5"


class _Collector:
    def __init__(self, agent_name: str):
        from policies.agents import make_agent

        self.agent = make_agent(agent_name)
        if self.agent.observation != "none":
            raise ValueError(f"collect drives a privileged agent (observation 'none'); {agent_name!r} needs {self.agent.observation!r}")
        self.envs: dict = {}

    def run(self, spec: RouteSpec, out: str, seed: int, weather_every: int) -> dict:
        from cat_gym.envs.urban import CatUrbanEnv

        t0 = time.perf_counter()
        env = self.envs.get(spec.traffic)
        if env is None:
            env = self.envs[spec.traffic] = CatUrbanEnv(traffic=spec.traffic)
        route = spec.build_route()
        rng = np.random.default_rng(seed)
        env.reset(seed=seed, options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
        self.agent.reset(env)
        path = Path(out) / log_name(spec)
        meta = {"suite": spec.suite, "route": spec.name, "seed": seed, "agent": self.agent.name, "traffic": spec.traffic, "settings": env.settings.as_dict()}
        info: dict = {}
        with SceneLogWriter(path, spec.town, route, meta=meta) as log:
            log.append(env)
            while True:
                action = self.agent.act(env)
                _, _, terminated, truncated, info = env.step(action)
                info_labels = getattr(self.agent, "info", {}) or {}
                labels = {"target_speed": float(info_labels.get("target_speed", np.nan))}
                log.append(env, action, labels)
                if terminated or truncated:
                    break
                if weather_every and round(env.world.t / 0.1) % weather_every == 0:
                    env.set_weather(WEATHER_NAMES[int(rng.integers(len(WEATHER_NAMES)))])
        ticks = log.num_ticks
        return {"route": spec.name, "file": path.name, "ticks": ticks, "bytes": path.stat().st_size, "seconds": time.perf_counter() - t0,
                "ds": info.get("score", {}).get("ds"), "status": info.get("score", {}).get("status")}


_COLLECTOR: _Collector | None = None


def _init(agent: str) -> None:
    global _COLLECTOR
    import cat_gym  # noqa: F401

    _COLLECTOR = _Collector(agent)


def _run(task) -> dict:
    spec, out, seed, weather_every = task
    try:
        return _COLLECTOR.run(spec, out, seed, weather_every)
    except Exception as exc:  # one broken route does not stop the collection
        return {"route": spec.name, "error": f"{type(exc).__name__}: {exc}", "ticks": 0, "bytes": 0, "seconds": 0.0}


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Write the scene logs of a suite into ``cfg.out`` (resumable); returns the totals."""
    specs = get_suite(cfg.suite)
    if cfg.routes is not None:
        bad = [i for i in cfg.routes if not 0 <= i < len(specs)]
        if bad:
            raise ValueError(f"route positions {bad} are outside suite {cfg.suite!r} (0..{len(specs) - 1})")
        specs = tuple(specs[i] for i in cfg.routes)
    if cfg.workers < 1:
        raise ValueError(f"workers must be >= 1, got {cfg.workers}")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("*.partial"):  # left by a killed collection: that route runs again
        stale.unlink(missing_ok=True)
    todo = [(spec, str(out), task_seed(cfg.seed, spec.index, 0), cfg.weather_every) for spec in specs if not (out / log_name(spec)).exists()]
    done: list[dict] = []
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=f"collect {cfg.suite}", unit="route", disable=not progress)
    start = time.perf_counter()

    def finish(r: dict) -> None:
        done.append(r)
        bar.set_postfix_str(f"{r['route']} {r['ticks']} ticks" + (f" ERROR {r['error']}" if "error" in r else ""))
        bar.update(1)

    if todo:
        if cfg.workers == 1:
            _init(cfg.agent)
            for task in todo:
                finish(_run(task))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(cfg.workers, len(todo)), initializer=_init, initargs=(cfg.agent,)) as pool:
                for r in pool.imap_unordered(_run, todo):
                    finish(r)
    bar.close()
    wall = time.perf_counter() - start
    ticks = sum(r["ticks"] for r in done)
    busy = sum(r["seconds"] for r in done)
    summary = {"config": asdict(cfg), "routes_written": sum("error" not in r for r in done), "errors": [r for r in done if "error" in r],
               "ticks": ticks, "wall_s": round(wall, 1), "ticks_per_s_per_worker": round(ticks / busy, 1) if busy else None,
               "bytes_per_tick": round(sum(r["bytes"] for r in done) / ticks, 1) if ticks else None,
               "command": command_line(cfg)}
    if done:
        (out / f"collection_{int(time.time())}.json").write_text(json.dumps({**summary, "routes": done}, indent=2))
    return summary
