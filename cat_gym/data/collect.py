"""``cat-gym collect``: drive the expert over a suite and write one scene log per route.

With ``label="expert"`` another agent drives (a learned one, such as the teacher) and
the expert labels every tick it visits (DAgger's aggregation, Ross et al. 2011): each
tick the expert decides as if it drove (``policies.expert_plan.ExpertPlan``) and its plan
is logged (``PLAN_LABEL``, the log's waypoint label, with its ``target_speed``); in
segments of ``mix_every`` ticks the expert's own action is applied with probability
``expert_share`` (drawn from the route's seed) and the agent's otherwise
(``DROVE_LABEL`` says which). Decay ``expert_share`` from one DAgger iteration to the
next.

The weather changes every ``weather_every`` ticks (a name drawn from the route's
seed), so one route's log shows several looks; the world and the BEV do not depend
on it. Logs are named after the routes (``0123_Town05.h5``) and written atomically:
killed and started again, a collection skips the routes whose file exists and
redoes the one that was cut. With ``backend="ray"`` the routes are driven by Ray actors
(``cat_gym.ray_backend``) that send each log back to be written here. A privileged driver runs in the base ``CatUrbanEnv``, which
renders no image (another driver in the env of its observation): observations are
rendered from the logs when they are loaded.
"""

from __future__ import annotations

import json
import multiprocessing
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cat_gym.benchmark.evaluate import make_agent_env, task_seed
from cat_gym.benchmark.suites import RouteSpec, get_suite
from cat_gym.data.scene_log import DROVE_LABEL, PLAN_LABEL, SceneLogWriter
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
    label: str | None = None
    """None: the agent's own decisions are the labels (a privileged agent); "expert": the agent drives and the expert
    labels every tick (DAgger)."""
    checkpoint: str | None = None
    """The driving agent's checkpoint (learned agents; None: the one it ships)."""
    expert_share: float = 0.0
    """With label "expert": probability that the expert's own action drives a segment."""
    mix_every: int = 20
    """With label "expert": ticks per segment of one driver."""
    backend: str = "local"
    """``local``: ``workers`` processes here; ``ray``: ``workers`` Ray actors (a local instance or the cluster at
    ``ray_address``), each sending its logs back to be written into ``out`` here (no shared file system needed)."""
    ray_address: str | None = None
    """``--backend ray``: the cluster to join; None: ``RAY_ADDRESS`` if set, else a local instance."""

    def check(self) -> None:
        """Raise ValueError naming the first invalid setting."""
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1, got {self.workers}")
        if self.backend not in ("local", "ray"):
            raise ValueError(f"backend={self.backend!r} is invalid: expected 'local' or 'ray'")
        if self.label not in (None, "expert"):
            raise ValueError(f"label={self.label!r} is invalid: expected None or 'expert'")
        if self.label == "expert" and self.agent in ("expert", "expert_plan"):
            raise ValueError("label='expert' relabels another agent's drives: the expert's own logs are collected without --label")
        if self.label is None and (self.expert_share or self.checkpoint is not None):
            raise ValueError("expert_share and checkpoint are for label='expert' (another agent drives, the expert labels)")
        if isinstance(self.expert_share, bool) or not isinstance(self.expert_share, (int, float)) or not 0.0 <= self.expert_share <= 1.0:
            raise ValueError(f"expert_share must be a probability in [0, 1], got {self.expert_share!r}")
        if isinstance(self.mix_every, bool) or not isinstance(self.mix_every, int) or self.mix_every < 1:
            raise ValueError(f"mix_every must be a positive integer, got {self.mix_every!r}")


def command_line(cfg: CollectConfig) -> str:
    """The ``cat-gym collect`` command that repeats this collection."""
    text = f"cat-gym collect --suite {cfg.suite} --out {cfg.out} --workers {cfg.workers} --seed {cfg.seed}"
    if cfg.agent != "expert":
        text += f" --agent {cfg.agent}"
    if cfg.label is not None:
        text += f" --label {cfg.label} --expert-share {cfg.expert_share}"
        if cfg.checkpoint is not None:
            text += f" --checkpoint {cfg.checkpoint}"
        if cfg.mix_every != CollectConfig.mix_every:
            text += f" --mix-every {cfg.mix_every}"
    if cfg.weather_every != CollectConfig.weather_every:
        text += f" --weather-every {cfg.weather_every}"
    if cfg.backend != "local":
        text += f" --backend {cfg.backend}" + (f" --ray-address {cfg.ray_address}" if cfg.ray_address else "")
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
    def __init__(self, cfg: CollectConfig):
        from policies.agents import make_agent

        self.cfg = cfg
        self.agent = make_agent(cfg.agent, cfg.checkpoint)
        if hasattr(self.agent, "forward_batch"):  # one route at a time: forward passes at batch 1
            self.agent.forward_batch = 1
        self.labeller = None
        if cfg.label == "expert":
            from policies.expert_plan import ExpertPlan

            self.labeller = ExpertPlan()
        elif self.agent.observation != "none":
            raise ValueError(f"collect drives a privileged agent (observation 'none') unless the expert labels its drives (label 'expert'); "
                             f"{cfg.agent!r} needs {self.agent.observation!r}")
        self.envs: dict = {}

    def env_for(self, spec: RouteSpec):
        if spec.traffic not in self.envs:
            self.envs[spec.traffic] = make_agent_env(self.agent, spec.traffic)
        return self.envs[spec.traffic]

    def run(self, spec: RouteSpec, out: str, seed: int, weather_every: int) -> dict:
        t0 = time.perf_counter()
        env = self.env_for(spec)
        route = spec.build_route()
        rng = np.random.default_rng(seed)
        mix = np.random.default_rng([seed, 1])
        obs, _ = env.reset(seed=seed, options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
        self.agent.reset(env)
        if self.labeller is not None:
            self.labeller.reset(env)
        path = Path(out) / log_name(spec)
        meta = {"suite": spec.suite, "route": spec.name, "seed": seed, "agent": self.agent.name, "traffic": spec.traffic,
                "settings": env.unwrapped.settings.as_dict()}
        if self.labeller is not None:
            meta.update(label="expert", expert_share=self.cfg.expert_share, mix_every=self.cfg.mix_every,
                        checkpoint=getattr(self.agent, "checkpoint", None))
        info: dict = {}
        ticks = expert_ticks = 0
        expert_drives = False
        with SceneLogWriter(path, spec.town, route, meta=meta) as log:
            log.append(env.unwrapped)
            while True:
                action = self.agent.act(env, obs)
                if self.labeller is None:
                    labels = {"target_speed": float((getattr(self.agent, "info", {}) or {}).get("target_speed", np.nan))}
                else:
                    if ticks % self.cfg.mix_every == 0:
                        expert_drives = bool(mix.random() < self.cfg.expert_share)
                    plan, _ = self.labeller.plan(env)
                    labels = {"target_speed": float(self.labeller.info["target_speed"]), PLAN_LABEL: plan, DROVE_LABEL: float(expert_drives)}
                    if expert_drives:
                        action = self.labeller.expert_action
                        expert_ticks += 1
                obs, _, terminated, truncated, info = env.step(action)
                ticks += 1
                log.append(env.unwrapped, action, labels)
                if terminated or truncated:
                    break
                if weather_every and round(env.unwrapped.world.t / 0.1) % weather_every == 0:
                    env.unwrapped.set_weather(WEATHER_NAMES[int(rng.integers(len(WEATHER_NAMES)))])
        record = {"route": spec.name, "file": path.name, "ticks": log.num_ticks, "bytes": path.stat().st_size, "seconds": time.perf_counter() - t0,
                  "ds": info.get("score", {}).get("ds"), "status": info.get("score", {}).get("status")}
        if self.labeller is not None:
            record["expert_share"] = round(expert_ticks / max(ticks, 1), 3)
        return record


_COLLECTOR: _Collector | None = None


def _init(cfg: CollectConfig) -> None:
    global _COLLECTOR
    from cat_gym.processes import exit_with_parent

    exit_with_parent()
    import cat_gym  # noqa: F401

    _COLLECTOR = _Collector(cfg)


def _run(task, collector: _Collector | None = None) -> dict:
    spec, out, seed, weather_every = task
    try:
        return (collector or _COLLECTOR).run(spec, out, seed, weather_every)
    except Exception as exc:  # one broken route does not stop the collection
        return {"route": spec.name, "error": f"{type(exc).__name__}: {exc}", "ticks": 0, "bytes": 0, "seconds": 0.0}


class RayCollector:
    """A Ray actor's body (``--backend ray``): drives a route into a temporary folder and returns
    its record and the log's bytes, which the caller writes into ``out``."""

    def __init__(self, cfg: CollectConfig):
        import cat_gym  # noqa: F401

        self.collector = _Collector(cfg)

    def run(self, task) -> tuple[dict, bytes | None]:
        import tempfile

        spec, _, seed, weather_every = task
        with tempfile.TemporaryDirectory() as tmp:
            record = _run((spec, tmp, seed, weather_every), self.collector)
            path = Path(tmp) / log_name(spec)
            return record, (path.read_bytes() if "error" not in record and path.exists() else None)


def _write_atomic(path: Path, data: bytes) -> None:
    import os

    from cat_gym.files import atomic_path

    with atomic_path(path, ".partial") as tmp, tmp.open("wb") as f:  # a kill leaves a .partial, swept at the next start
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Write the scene logs of a suite into ``cfg.out`` (resumable); returns the totals."""
    global _COLLECTOR
    specs = get_suite(cfg.suite)
    if cfg.routes is not None:
        bad = [i for i in cfg.routes if not 0 <= i < len(specs)]
        if bad:
            raise ValueError(f"route positions {bad} are outside suite {cfg.suite!r} (0..{len(specs) - 1})")
        specs = tuple(specs[i] for i in cfg.routes)
    cfg.check()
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
        _COLLECTOR = _Collector(cfg)  # here, so that a wrong agent fails at once rather than in the workers
        if cfg.backend == "ray":
            from cat_gym.ray_backend import map_unordered

            for record, data in map_unordered(RayCollector, (cfg,), todo, cfg.workers, cfg.ray_address):
                if data is not None:
                    _write_atomic(out / record["file"], data)
                finish(record)
        elif cfg.workers == 1:
            for task in todo:
                finish(_run(task))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(cfg.workers, len(todo)), initializer=_init, initargs=(cfg,)) as pool:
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
