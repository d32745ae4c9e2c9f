"""``cat-gym evaluate``: an agent over a suite, closed loop, in parallel, resumable.

Each (route, repetition) is one task. A task's seed comes from the evaluation
seed, the route's position in the suite and the repetition alone, so results do
not depend on the number of workers or on the order tasks finish in.

Every finished task is appended at once as one JSON line to ``records.jsonl`` in
the output folder (flushed and fsynced): killed at any moment and started again
with the same arguments, an evaluation keeps every finished route and runs only
the rest. A route whose agent or simulator raises is recorded with status
``failed`` (its route completion so far, DS 0, and the error) and the suite goes
on. ``results.json`` (DESIGN section 6: agent, suite, repetitions, route records,
summary) is rewritten atomically after each task. With ``trace``, the context of each
counted infraction and of each long standstill goes to ``trace.jsonl``
(``cat_gym.benchmark.trace``), each route's entries just before its record (a kill
between the two repeats that route's entries when the evaluation resumes).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shlex
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cat_gym.benchmark.suites import RouteSpec, get_suite
from cat_gym.criteria.scoring import route_score_record, summarize

RECORDS = "records.jsonl"
RESULTS = "results.json"
META = "evaluation.json"


@dataclass
class EvalConfig:
    agent: str = "expert"
    """An agent name of ``policies.agents.AGENTS``, or ``"module:factory"``."""
    suite: str = "quick"
    repetitions: int = 1
    out: str = "runs/evaluate"
    workers: int = 1
    """Worker processes; 1 runs in this process."""
    seed: int = 0
    checkpoint: str | None = None
    routes: list[int] | None = None
    """Only these positions of the suite (None: all)."""
    agent_kwargs: dict = field(default_factory=dict)
    trace: bool = False
    """Write the context of each counted infraction to ``trace.jsonl`` (not part of the
    identity: the scores are the same with and without it)."""

    def identity(self) -> dict:
        """What must match for a resumed evaluation to continue this one."""
        return {"agent": self.agent, "suite": self.suite, "seed": self.seed, "checkpoint": self.checkpoint, "agent_kwargs": self.agent_kwargs}


def task_seed(seed: int, index: int, repetition: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index), int(repetition)]).generate_state(1)[0])


def _make_agent(name: str, checkpoint: str | None, kwargs: dict):
    from policies.agents import AGENTS, load_agent

    kw = dict(kwargs)
    if checkpoint is not None:
        kw["checkpoint"] = checkpoint
    if name in AGENTS:
        return load_agent(name, **kw)
    if ":" in name:
        import importlib

        module, factory = name.split(":", 1)
        return getattr(importlib.import_module(module), factory)(**kw)
    return load_agent(name, **kw)  # raises with the valid names


_ENV_CLASSES = {"none": "cat_gym.envs.urban:CatUrbanEnv", "teacher": "cat_gym.envs.teacher:CatUrbanTeacherEnv",
                "student": "cat_gym.envs.student:CatUrbanStudentEnv", "both": "cat_gym.envs.student:CatUrbanBothEnv"}


class _Worker:
    """Holds one agent and one env per (observation, traffic) for the tasks of a process."""

    def __init__(self, agent: str, checkpoint: str | None, agent_kwargs: dict, trace: bool = False):
        from cat_gym.benchmark.trace import InfractionTrace

        self.agent = _make_agent(agent, checkpoint, agent_kwargs)
        self.envs: dict[tuple, Any] = {}
        self.trace = InfractionTrace() if trace else None

    def env_for(self, spec: RouteSpec):
        import importlib

        settings = dict(getattr(self.agent, "env_settings", {}) or {})
        key = (self.agent.observation, spec.traffic, tuple(sorted(settings.items())))
        if key not in self.envs:
            module, cls = _ENV_CLASSES[self.agent.observation].split(":")
            self.envs[key] = getattr(importlib.import_module(module), cls)(traffic=spec.traffic, **settings)
        return self.envs[key]

    def run(self, spec: RouteSpec, repetition: int, seed: int) -> dict:
        t0 = time.perf_counter()
        env = None
        traced: list[dict] = []
        try:
            env = self.env_for(spec)
            route = spec.build_route()
            obs, info = env.reset(seed=seed, options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
            self.agent.reset(env)
            if self.trace is not None:
                self.trace.reset()
            record = None
            while record is None:
                action = self.agent.act(env, obs)
                obs, _, terminated, truncated, info = env.step(action)
                if self.trace is not None:
                    traced += self.trace.after_step(env, action, getattr(self.agent, "info", None))
                if terminated or truncated:
                    record = info.get("score") or env.score_record("failed")
            if self.trace is not None:
                traced += self.trace.finish(env)
            record = dict(record)
        except Exception as exc:  # a crash of the agent or the simulator is that route's failure
            record = _failed_record(spec, env, exc)
        if self.trace is not None:
            record["trace"] = traced
        record.update(route=spec.name, town=spec.town, weather=spec.weather, repetition=int(repetition), suite_index=spec.index, seed=int(seed))
        record["wall_s"] = round(time.perf_counter() - t0, 3)
        return record


def _failed_record(spec: RouteSpec, env, exc: Exception) -> dict:
    try:
        record = dict(env.score_record("failed"))
    except Exception:  # the env itself is broken (or never reset): nothing driven
        length = 0.0
        try:
            length = spec.build_route().length_m
        except Exception:
            pass
        record = route_score_record(spec.name, spec.town, spec.weather, 0, length, 0.0, 0.0, 0.0, [], "failed")
    record["error"] = "".join(traceback.format_exception_only(type(exc), exc)).strip()
    return record


_WORKER: _Worker | None = None


def _init_worker(agent: str, checkpoint: str | None, agent_kwargs: dict, trace: bool = False) -> None:
    global _WORKER
    import cat_gym  # noqa: F401  (registers the ids in a fresh process)

    _WORKER = _Worker(agent, checkpoint, agent_kwargs, trace)


def _run_task(task: tuple[RouteSpec, int, int]) -> dict:
    spec, repetition, seed = task
    return _WORKER.run(spec, repetition, seed)


def _read_records(path: Path) -> dict[tuple[str, int], dict]:
    done: dict[tuple[str, int], dict] = {}
    if not path.exists():
        return done
    with path.open() as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a kill: that route runs again
            done[(record["route"], int(record["repetition"]))] = record
    return done


def _atomic_write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


def results_from_records(cfg: EvalConfig, records: list[dict]) -> dict:
    ordered = sorted(records, key=lambda r: (r["repetition"], r.get("suite_index", 0), r["route"]))
    score_keys = ("route", "town", "weather", "repetition", "length_m", "driven_m", "outside_lane_pct", "rc", "is", "ds", "status", "infractions")
    routes = [{**{k: r[k] for k in score_keys}, **({"error": r["error"]} if "error" in r else {})} for r in ordered]
    return {"agent": cfg.agent, "suite": cfg.suite, "repetitions": cfg.repetitions, "seed": cfg.seed, "checkpoint": cfg.checkpoint,
            "routes": routes, "summary": summarize(routes) if routes else {},
            "wall_s": round(sum(r.get("wall_s", 0.0) for r in ordered), 1),
            "agent_kwargs": cfg.agent_kwargs, "command": eval_command(cfg)}


def eval_command(cfg: EvalConfig) -> str:
    """The ``cat-gym evaluate`` command line of ``cfg``."""
    return (f"cat-gym evaluate --agent {cfg.agent} --suite {cfg.suite} --repetitions {cfg.repetitions} --seed {cfg.seed}"
            + (f" --routes {','.join(str(i) for i in cfg.routes)}" if cfg.routes else "")
            + (f" --checkpoint {cfg.checkpoint}" if cfg.checkpoint else "")
            + (f" --agent-kwargs {shlex.quote(json.dumps(cfg.agent_kwargs))}" if cfg.agent_kwargs else "")
            + (" --trace" if cfg.trace else "") + f" --out {cfg.out}")


def evaluate(cfg: EvalConfig, progress: bool = True) -> dict:
    """Run (or resume) an evaluation; returns the results dict (also in ``out/results.json``)."""
    if cfg.repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {cfg.repetitions}")
    if cfg.workers < 1:
        raise ValueError(f"workers must be >= 1, got {cfg.workers}")
    specs = get_suite(cfg.suite)
    if cfg.routes is not None:
        bad = [i for i in cfg.routes if not 0 <= i < len(specs)]
        if bad:
            raise ValueError(f"route positions {bad} are outside suite {cfg.suite!r} (0..{len(specs) - 1})")
        specs = tuple(specs[i] for i in cfg.routes)
    _make_agent(cfg.agent, cfg.checkpoint, cfg.agent_kwargs) if cfg.workers > 1 else None  # fail early on a bad name
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / META
    if meta_path.exists():
        previous = json.loads(meta_path.read_text())
        if previous.get("identity") != cfg.identity():
            raise ValueError(f"{out} holds an evaluation with other settings ({previous.get('identity')}); use another --out folder")
    _atomic_write_json(meta_path, {"identity": cfg.identity(), "config": asdict(cfg)})
    records_path = out / RECORDS
    done = _read_records(records_path)
    wanted = [(spec, rep) for rep in range(cfg.repetitions) for spec in specs]
    todo = [(spec, rep, task_seed(cfg.seed, spec.index, rep)) for spec, rep in wanted if (spec.name, rep) not in done]
    keep = {(spec.name, rep) for spec, rep in wanted}
    records = [r for key, r in done.items() if key in keep]
    bar = tqdm(total=len(wanted), initial=len(wanted) - len(todo), desc=f"{cfg.agent} on {cfg.suite}", unit="route", disable=not progress)

    def finish(record: dict) -> None:
        traced = record.pop("trace", None)
        if traced is not None:
            from cat_gym.benchmark.trace import TRACE

            with (out / TRACE).open("a") as f:
                for entry in traced:
                    f.write(json.dumps({"route": record["route"], "repetition": record["repetition"], **entry}) + "\n")
        with records_path.open("a") as f:
            f.write(json.dumps(record) + "\n")
            f.flush()
            os.fsync(f.fileno())
        records.append(record)
        _atomic_write_json(out / RESULTS, results_from_records(cfg, records))
        bar.set_postfix_str(f"{record['route']} DS {record['ds']:.0f} {record['status']}")
        bar.update(1)

    if todo:
        if cfg.workers == 1:
            _init_worker(cfg.agent, cfg.checkpoint, cfg.agent_kwargs, cfg.trace)
            for task in todo:
                finish(_run_task(task))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(min(cfg.workers, len(todo)), initializer=_init_worker, initargs=(cfg.agent, cfg.checkpoint, cfg.agent_kwargs, cfg.trace)) as pool:
                for record in pool.imap_unordered(_run_task, todo):
                    finish(record)
    bar.close()
    results = results_from_records(cfg, records)
    _atomic_write_json(out / RESULTS, results)
    return results
