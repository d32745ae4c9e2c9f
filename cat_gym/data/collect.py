"""``cat-gym collect``: drive the expert over a suite and write one scene log per route.

With ``label="expert"`` another agent drives (a learned one, such as the teacher) and
the expert labels every tick it visits (DAgger's aggregation, Ross et al. 2011): each
tick the expert decides as if it drove (``policies.expert_plan.ExpertPlan``) and its plan
is logged (``PLAN_LABEL``, the log's waypoint label, with its ``target_speed``); in
segments of ``mix_every`` ticks the expert's own action is applied with probability
``expert_share`` (drawn from the route's seed) and the agent's otherwise
(``DROVE_LABEL`` says which). Decay ``expert_share`` from one DAgger iteration to the
next. A learned driver drives ``forward_batch`` routes at a time in lockstep in each worker
(one forward pass per tick for all of them, as ``cat-gym evaluate`` does; a route's log is the
same whatever shares its pass), so its arithmetic is not paid at batch 1 each tick.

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
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cat_gym.benchmark.evaluate import lockstep_actions, lockstep_slots, make_agent_env, task_seed
from cat_gym.benchmark.suites import RouteSpec, get_suite, routes_text
from cat_gym.data.scene_log import DROVE_LABEL, PLAN_LABEL, SceneLogWriter
from cat_gym.processes import run_in_slots, run_worker_processes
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
        text += " --routes " + routes_text(cfg.routes)
    return text


def log_name(spec: RouteSpec) -> str:
    return f"{spec.index:04d}_{spec.town}.h5"


class _Route:
    """One route under way in a collection: its env, driver, labeller, open log and the driver's latest observation."""

    def __init__(self, spec: RouteSpec, seed: int, weather_every: int, env, agent, labeller, log: SceneLogWriter, obs):
        self.spec, self.weather_every, self.env, self.agent, self.labeller, self.log = spec, weather_every, env, agent, labeller, log
        self.obs = obs
        self.t0 = time.perf_counter()
        self.rng = np.random.default_rng(seed)
        self.mix = np.random.default_rng([seed, 1])
        self.ticks = self.expert_ticks = 0
        self.expert_drives = False


class _Collector:
    """Drives routes into scene logs. A learned driver (an agent with ``act_batch``) drives
    ``forward_batch`` routes in lockstep, one env per slot, one forward pass per tick for all of
    them (as ``cat-gym evaluate`` does); the expert and the other privileged drivers one at a time."""

    def __init__(self, cfg: CollectConfig):
        from policies.agents import make_agent

        self.cfg = cfg
        self.agent = make_agent(cfg.agent, cfg.checkpoint)
        if cfg.label is None and self.agent.observation != "none":
            raise ValueError(f"collect drives a privileged agent (observation 'none') unless the expert labels its drives (label 'expert'); "
                             f"{cfg.agent!r} needs {self.agent.observation!r}")
        self.envs: dict = {}
        self.open: set[_Route] = set()
        """The routes whose logs are open."""

    @property
    def slots(self) -> int:
        """Routes driven in lockstep: the driver's ``forward_batch`` for a learned one, else 1 (``lockstep_slots``)."""
        return lockstep_slots(self.agent)

    def env_for(self, spec: RouteSpec, slot: int = 0):
        key = (slot, spec.traffic)
        if key not in self.envs:
            self.envs[key] = make_agent_env(self.agent, spec.traffic)
        return self.envs[key]

    def start(self, task, slot: int = 0) -> _Route | dict:
        """A route reset, its log open and holding the first tick; or its error record."""
        spec, out, seed, weather_every = task
        try:
            env = self.env_for(spec, slot)
            agent = self.agent.spawn() if self.slots > 1 else self.agent
            labeller = None
            if self.cfg.label == "expert":
                from policies.expert_plan import ExpertPlan

                labeller = ExpertPlan()
            route = spec.build_route()
            obs, _ = env.reset(seed=seed, options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
            agent.reset(env)
            if labeller is not None:
                labeller.reset(env)
            path = Path(out) / log_name(spec)
            meta = {"suite": spec.suite, "route": spec.name, "seed": seed, "agent": agent.name, "traffic": spec.traffic,
                    "settings": env.unwrapped.settings.as_dict()}
            if labeller is not None:
                meta.update(label="expert", expert_share=self.cfg.expert_share, mix_every=self.cfg.mix_every,
                            checkpoint=getattr(agent, "checkpoint", None))
            log = SceneLogWriter(path, spec.town, route, meta=meta)
        except Exception as exc:
            return _error_record(spec, exc)
        drive = _Route(spec, seed, weather_every, env, agent, labeller, log, obs)
        self.open.add(drive)
        try:
            log.append(env.unwrapped)
        except Exception as exc:
            return self._abort(drive, exc)
        return drive

    def _abort(self, drive: _Route, exc: BaseException) -> dict:
        drive.log.discard()  # the half-written log goes
        self.open.discard(drive)
        return _error_record(drive.spec, exc)

    def _labelled(self, drive: _Route, action):
        """(the action applied, the tick's labels): the driver's own, or with the expert labelling it, the
        expert's plan and (in the segments it drives) its action."""
        if drive.labeller is None:
            return action, {"target_speed": float((getattr(drive.agent, "info", {}) or {}).get("target_speed", np.nan))}
        if drive.ticks % self.cfg.mix_every == 0:
            drive.expert_drives = bool(drive.mix.random() < self.cfg.expert_share)
        plan, _ = drive.labeller.plan(drive.env)
        labels = {"target_speed": float(drive.labeller.info["target_speed"]), PLAN_LABEL: plan, DROVE_LABEL: float(drive.expert_drives)}
        if drive.expert_drives:
            drive.expert_ticks += 1
            return drive.labeller.expert_action, labels
        return action, labels

    def step(self, drives: list[_Route]) -> list[tuple[_Route, dict]]:
        """One tick of every route (one ``act_batch`` call when there are several); those that ended, with their records."""
        try:
            actions = lockstep_actions(self.agent, drives)
        except Exception as exc:  # the driver failed: every route of its pass fails
            return [(d, self._abort(d, exc)) for d in drives]
        ended = []
        for drive, action in zip(drives, actions):
            try:
                record = self._advance(drive, action)
            except Exception as exc:  # one broken route does not stop the collection
                record = self._abort(drive, exc)
            if record is not None:
                ended.append((drive, record))
        return ended

    def _advance(self, drive: _Route, action) -> dict | None:
        """Label, apply and log one tick of ``drive``; its record when the route ended."""
        env = drive.env
        action, labels = self._labelled(drive, action)
        drive.obs, _, terminated, truncated, info = env.step(action)
        drive.ticks += 1
        drive.log.append(env.unwrapped, action, labels)
        if not (terminated or truncated):
            if drive.weather_every and round(env.unwrapped.world.t / 0.1) % drive.weather_every == 0:
                env.unwrapped.set_weather(WEATHER_NAMES[int(drive.rng.integers(len(WEATHER_NAMES)))])
            return None
        drive.log.close()
        self.open.discard(drive)
        record = {"route": drive.spec.name, "file": drive.log.path.name, "ticks": drive.log.num_ticks, "bytes": drive.log.path.stat().st_size,
                  "seconds": time.perf_counter() - drive.t0, "ds": info.get("score", {}).get("ds"), "status": info.get("score", {}).get("status")}
        if drive.labeller is not None:
            record["expert_share"] = round(drive.expert_ticks / max(drive.ticks, 1), 3)
        return record

    def run_all(self, next_task, emit) -> None:
        """Collect the tasks ``next_task()`` hands out (None: no more), ``emit(record)`` as each route ends."""
        try:
            run_in_slots(self.slots, next_task, self.start, self.step, emit)
        finally:  # interrupted (KeyboardInterrupt included): the logs under way are discarded, the finished ones kept
            for drive in list(self.open):
                drive.log.discard()
            self.open.clear()


def _task(cfg: CollectConfig, spec: RouteSpec, out: str) -> tuple:
    """What ``_Collector.start`` takes for one route: its spec, the folder of its log, its seed and the weather period."""
    return spec, out, task_seed(cfg.seed, spec.index, 0), cfg.weather_every


def _error_record(spec: RouteSpec, exc: BaseException) -> dict:
    return {"route": spec.name, "error": f"{type(exc).__name__}: {exc}", "ticks": 0, "bytes": 0, "seconds": 0.0}


def _collect_process(cfg: CollectConfig, tasks, results) -> None:
    """A worker process: collects the routes of the ``tasks`` queue, puts each record on ``results``, then None."""
    from cat_gym.processes import exit_with_parent

    exit_with_parent()  # before any work: the parent may have died while this process started
    import cat_gym  # noqa: F401  (registers the ids in a fresh process)

    try:
        _Collector(cfg).run_all(tasks.get, results.put)
    finally:
        results.put(None)


class RayCollector:
    """A Ray actor's body (``--backend ray``): drives a batch of routes (as many as its driver takes in lockstep) into a
    temporary folder and returns their records and the logs' bytes, which the caller writes into ``out``."""

    def __init__(self, cfg: CollectConfig):
        import cat_gym  # noqa: F401

        self.collector = _Collector(cfg)

    def run(self, tasks: list) -> list[tuple[dict, bytes | None]]:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            records: list[dict] = []
            pending = iter([(spec, tmp, seed, weather_every) for spec, _, seed, weather_every in tasks])
            self.collector.run_all(lambda: next(pending, None), records.append)
            out = []
            for record in records:
                path = Path(tmp) / record["file"] if "file" in record else None
                out.append((record, path.read_bytes() if path is not None and "error" not in record and path.exists() else None))
            return out


def _write_atomic(path: Path, data: bytes) -> None:
    import os

    from cat_gym.files import atomic_path

    with atomic_path(path, ".partial") as tmp, tmp.open("wb") as f:  # a kill leaves a .partial, swept at the next start
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def collect(cfg: CollectConfig, progress: bool = True) -> dict:
    """Write the scene logs of a suite into ``cfg.out`` (resumable); returns the totals."""
    specs = get_suite(cfg.suite, cfg.routes)
    cfg.check()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob("*.partial"):  # left by a killed collection: that route runs again
        stale.unlink(missing_ok=True)
    todo = [_task(cfg, spec, str(out)) for spec in specs if not (out / log_name(spec)).exists()]
    done: list[dict] = []
    bar = tqdm(total=len(specs), initial=len(specs) - len(todo), desc=f"collect {cfg.suite}", unit="route", disable=not progress)
    start = time.perf_counter()

    def finish(r: dict) -> None:
        done.append(r)
        bar.set_postfix_str(f"{r['route']} {r['ticks']} ticks" + (f" ERROR {r['error']}" if "error" in r else ""))
        bar.update(1)

    if todo:
        collector = _Collector(cfg)  # here, so that a wrong agent fails at once rather than in the workers
        if cfg.backend == "ray":
            from cat_gym.ray_backend import map_unordered

            batches = [todo[i:i + collector.slots] for i in range(0, len(todo), collector.slots)]
            for results in map_unordered(RayCollector, (cfg,), batches, cfg.workers, cfg.ray_address):
                for record, data in results:
                    if data is not None:
                        _write_atomic(out / record["file"], data)
                    finish(record)
        elif cfg.workers == 1:
            pending = iter(todo)
            collector.run_all(lambda: next(pending, None), finish)
        else:
            run_worker_processes(cfg.workers, _collect_process, (cfg,), todo, finish, f"the collection into {cfg.out}")
    bar.close()
    wall = time.perf_counter() - start
    ticks = sum(r["ticks"] for r in done)
    summary = {"config": asdict(cfg), "routes_written": sum("error" not in r for r in done), "errors": [r for r in done if "error" in r],
               "ticks": ticks, "wall_s": round(wall, 1), "ticks_per_s_per_worker": round(ticks / wall / max(1, min(cfg.workers, len(todo))), 1) if ticks else None,
               "bytes_per_tick": round(sum(r["bytes"] for r in done) / ticks, 1) if ticks else None,
               "command": command_line(cfg)}
    if done:
        (out / f"collection_{int(time.time())}.json").write_text(json.dumps({**summary, "routes": done}, indent=2))
    return summary


BENCH_COLLECT_ROUTES = list(range(3100, 3116))
"""``train`` routes of ``bench_collect`` (in no collected data set): 16, one lockstep pass's worth."""


def bench_collect(agent: str, routes: list[int] | None = None, suite: str = "train", checkpoint: str | None = None,
                  out: str | None = None, progress: bool = True) -> dict:
    """``cat-gym bench --collect AGENT``: a DAgger collection's speed (``agent`` drives, the expert labels, a quarter of the
    segments the expert's) over the same routes in this process, in lockstep (its ``forward_batch`` routes per forward
    pass) and one route at a time (batch 1, the reference): ticks per second of wall time and per CPU-second of this
    process (one torch thread; the second reads the same on a shared machine). The logs go to a temporary folder;
    writes ``out`` as JSON when given."""
    import shlex
    import tempfile

    import torch

    from cat_gym.files import atomic_write_json

    if routes is None and suite != "train":
        raise ValueError(f"bench_collect's default routes are train routes: name the routes of suite {suite!r}")
    routes = list(BENCH_COLLECT_ROUTES if routes is None else routes)
    specs = get_suite(suite, routes)
    torch.set_num_threads(1)
    result: dict = {"agent": agent, "suite": suite, "routes": routes, "checkpoint": checkpoint}
    for mode in ("lockstep", "one_at_a_time"):
        cfg = CollectConfig(suite=suite, routes=routes, out="unused", workers=1, agent=agent, label="expert", expert_share=0.25,
                            checkpoint=checkpoint)
        collector = _Collector(cfg)
        if mode == "one_at_a_time" and hasattr(collector.agent, "forward_batch"):
            collector.agent.forward_batch = 1
        with tempfile.TemporaryDirectory() as tmp:
            pending = iter([_task(cfg, spec, tmp) for spec in specs])
            records: list[dict] = []
            bar = tqdm(total=len(routes), desc=f"bench collect {agent} {mode}", unit="route", disable=not progress)
            t0, c0 = time.perf_counter(), time.process_time()
            collector.run_all(lambda: next(pending, None), lambda r: (records.append(r), bar.update(1)))
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            bar.close()
        ticks = sum(r["ticks"] for r in records)
        result[mode] = {"slots": collector.slots, "ticks": ticks, "errors": sum("error" in r for r in records),
                        "ticks_per_s": round(ticks / wall, 1), "ticks_per_cpu_s": round(ticks / cpu, 1)}
    result["speedup_per_cpu_s"] = round(result["lockstep"]["ticks_per_cpu_s"] / result["one_at_a_time"]["ticks_per_cpu_s"], 2)
    command = f"cat-gym bench --collect {agent}" + (f" --suite {suite}" if suite != "train" else "")
    if routes != BENCH_COLLECT_ROUTES:
        command += " --routes " + routes_text(routes)
    if checkpoint:
        command += f" --checkpoint {shlex.quote(checkpoint)}"
    if out:
        command += f" --out {shlex.quote(out)}"
    result["command"] = command
    if progress:
        print(f"{command}: lockstep {result['lockstep']['ticks_per_cpu_s']} ticks per CPU-second ({result['lockstep']['slots']} routes "
              f"per pass), one at a time {result['one_at_a_time']['ticks_per_cpu_s']}: {result['speedup_per_cpu_s']}x")
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out, result)
    return result
