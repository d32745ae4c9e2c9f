"""``cat-gym evaluate``: an agent over a suite, closed loop, in parallel, resumable.

Each (route, repetition) is one task. A task's seed comes from the evaluation
seed, the route's position in the suite and the repetition alone, so results do
not depend on the number of workers or on the order tasks finish in.

An agent with ``act_batch`` (a learned one: ``policies.teacher_agent.TeacherAgent``)
drives several routes in lockstep in each worker, one env per route: every tick one
forward pass for all of them (``agent.forward_batch`` routes at most; a finished
route's slot takes the next task at once), so the model's arithmetic is shared
instead of paid at batch 1 each tick. Its forward pass always runs at that batch
size, so a route's record is the same whatever shares its pass.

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

Backends: ``local`` (``workers`` spawned processes on this machine, or this process for
one) and ``ray`` (``workers`` Ray actors on a local instance or a cluster, each handed
batches of tasks; an actor lost with its node is replaced and its batch driven again).
Both write the same records: a task's record depends on its seed and route alone.
"""

from __future__ import annotations

import json
import os
import shlex
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from cat_gym.benchmark.suites import RouteSpec, get_suite, routes_text
from cat_gym.criteria.scoring import route_score_record, summarize
from cat_gym.files import atomic_write_json
from cat_gym.processes import run_in_slots, run_worker_processes

BACKENDS = ("local", "ray")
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
    backend: str = "local"
    """``local``: ``workers`` processes on this machine; ``ray``: ``workers`` Ray actors, on a
    local Ray instance or the cluster at ``ray_address`` (the same records either way)."""
    ray_address: str | None = None
    """``--backend ray``: the cluster to join (``auto``, ``ray://head:10001``); None: ``RAY_ADDRESS``
    if set, else a local instance with ``workers`` CPUs."""

    def identity(self) -> dict:
        """What must match for a resumed evaluation to continue this one."""
        return {"agent": self.agent, "suite": self.suite, "seed": self.seed, "checkpoint": self.checkpoint, "agent_kwargs": self.agent_kwargs}


def task_seed(seed: int, index: int, repetition: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index), int(repetition)]).generate_state(1)[0])


ENV_CLASSES = {"none": "cat_gym.envs.urban:CatUrbanEnv", "teacher": "cat_gym.envs.teacher:CatUrbanTeacherEnv",
               "student": "cat_gym.envs.student:CatUrbanStudentEnv", "both": "cat_gym.envs.student:CatUrbanBothEnv"}
"""The env class an agent of each ``observation`` drives in (``module:class``)."""


def make_agent_env(agent, traffic: str):
    """The env ``agent`` drives in: the class of its ``observation`` (``ENV_CLASSES``) with the
    ``traffic`` level and the agent's ``env_settings`` (a learned agent's BEV or camera sizes)."""
    import importlib

    module, cls = ENV_CLASSES[agent.observation].split(":")
    return getattr(importlib.import_module(module), cls)(traffic=traffic, **dict(getattr(agent, "env_settings", {}) or {}))


def lockstep_slots(agent) -> int:
    """Routes a worker drives in lockstep with ``agent``: its ``forward_batch`` if it has ``act_batch``, else 1."""
    return int(getattr(agent, "forward_batch", 1)) if hasattr(type(agent), "act_batch") else 1


def lockstep_actions(agent, drives: list) -> list:
    """The actions of the drives of one lockstep tick (each with ``agent``, ``env`` and ``obs``): one ``act_batch`` call
    of ``agent``'s class when it drives several routes at a time (``lockstep_slots``), else the one drive's ``act``."""
    if lockstep_slots(agent) > 1:
        return type(agent).act_batch([d.agent for d in drives], [d.obs for d in drives])
    return [drives[0].agent.act(drives[0].env, drives[0].obs)]


class _Drive:
    """One route under way in a worker: its task, env, agent and trace."""

    def __init__(self, spec: RouteSpec, repetition: int, seed: int, env, agent, trace):
        self.spec, self.repetition, self.seed, self.env, self.agent, self.trace = spec, repetition, seed, env, agent, trace
        self.t0 = time.perf_counter()
        self.traced: list[dict] = []
        self.obs = None


class _Worker:
    """Holds an agent and the envs of a process's drives (one env per lockstep slot and traffic)."""

    def __init__(self, agent, trace: bool = False):
        self.agent = agent
        self.envs: dict[tuple, Any] = {}
        self.trace = trace
        self.slots = lockstep_slots(agent)

    def env_for(self, spec: RouteSpec, slot: int = 0):
        key = (slot, spec.traffic)
        if key not in self.envs:
            self.envs[key] = make_agent_env(self.agent, spec.traffic)
        return self.envs[key]

    def start(self, spec: RouteSpec, repetition: int, seed: int, slot: int) -> _Drive | dict:
        """A drive reset and ready for its first action, or its failure record."""
        from cat_gym.benchmark.trace import InfractionTrace

        env = None
        try:
            env = self.env_for(spec, slot)
            agent = self.agent.spawn() if self.slots > 1 else self.agent
            drive = _Drive(spec, repetition, seed, env, agent, InfractionTrace() if self.trace else None)
            route = spec.build_route()
            drive.obs, _ = env.reset(seed=seed, options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
            agent.reset(env)
            if drive.trace is not None:
                drive.trace.reset()
            return drive
        except Exception as exc:
            return self._finish(spec, repetition, seed, time.perf_counter(), _failed_record(spec, env, exc), [])

    def _finish(self, spec: RouteSpec, repetition: int, seed: int, t0: float, record: dict, traced: list[dict] | None) -> dict:
        record = dict(record)
        if self.trace:
            record["trace"] = traced or []
        record.update(route=spec.name, town=spec.town, weather=spec.weather, repetition=int(repetition), suite_index=spec.index, seed=int(seed))
        record["wall_s"] = round(time.perf_counter() - t0, 3)
        return record

    def step(self, drives: list[_Drive]) -> list[tuple[_Drive, dict]]:
        """One tick of every drive (one ``act_batch`` call when there are several); the
        drives that ended, with their records."""
        ended: list[tuple[_Drive, dict]] = []
        try:
            actions = lockstep_actions(self.agent, drives)
        except Exception as exc:  # the agent failed: every route of its pass fails
            return [(d, self._finish(d.spec, d.repetition, d.seed, d.t0, _failed_record(d.spec, d.env, exc), d.traced)) for d in drives]
        for drive, action in zip(drives, actions):
            try:
                drive.obs, _, terminated, truncated, info = drive.env.step(action)
                if drive.trace is not None:
                    drive.traced += drive.trace.after_step(drive.env, action, getattr(drive.agent, "info", None))
                if terminated or truncated:
                    record = info.get("score") or drive.env.score_record("failed")
                    if drive.trace is not None:
                        drive.traced += drive.trace.finish(drive.env)
                    ended.append((drive, self._finish(drive.spec, drive.repetition, drive.seed, drive.t0, record, drive.traced)))
            except Exception as exc:  # a crash of the simulator is that route's failure
                ended.append((drive, self._finish(drive.spec, drive.repetition, drive.seed, drive.t0, _failed_record(drive.spec, drive.env, exc),
                                                  drive.traced)))
        return ended

    def run_all(self, next_task, emit) -> None:
        """Drive the tasks ``next_task()`` hands out (None: no more) in up to ``slots`` lockstep
        slots, calling ``emit(record)`` as each route ends."""
        run_in_slots(self.slots, next_task, lambda task, slot: self.start(*task, slot=slot), self.step, emit)


def _run_processes(cfg: EvalConfig, todo: list, finish, unfinished: int) -> None:
    """The local backend: ``cfg.workers`` spawned processes take tasks from a queue."""
    run_worker_processes(cfg.workers, _worker_process, (cfg.agent, cfg.checkpoint, cfg.agent_kwargs, cfg.trace), todo, finish,
                         f"the evaluation ({unfinished} route(s) unfinished)")


class RayRouteWorker:
    """A Ray actor's body (``--backend ray``): one agent and its envs, driving the tasks it is handed."""

    def __init__(self, agent: str, checkpoint: str | None, agent_kwargs: dict, trace: bool):
        import cat_gym  # noqa: F401  (registers the ids in the actor's process)
        from policies.agents import make_agent

        self.worker = _Worker(make_agent(agent, checkpoint, agent_kwargs), trace)

    def slots(self) -> int:
        return self.worker.slots

    def run(self, tasks: list) -> list[dict]:
        """The records of ``tasks``, driven in the worker's lockstep slots."""
        records: list[dict] = []
        pending = iter(tasks)
        self.worker.run_all(lambda: next(pending, None), records.append)
        return records


def _run_ray(cfg: EvalConfig, agent, todo: list, finish) -> None:
    """The Ray backend: ``cfg.workers`` actors, each handed batches of as many tasks as its agent
    drives in lockstep, the next batch as soon as one comes back (``cat_gym.ray_backend``)."""
    from cat_gym.ray_backend import map_unordered

    size = lockstep_slots(agent)
    batches = [todo[i:i + size] for i in range(0, len(todo), size)]
    for records in map_unordered(RayRouteWorker, (cfg.agent, cfg.checkpoint, cfg.agent_kwargs, cfg.trace), batches, cfg.workers,
                                 cfg.ray_address):
        for record in records:
            finish(record)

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


def _worker_process(agent: str, checkpoint: str | None, agent_kwargs: dict, trace: bool, tasks, results) -> None:
    """A worker process: drives tasks from the ``tasks`` queue, puts each record on ``results``, then None."""
    from cat_gym.processes import exit_with_parent

    exit_with_parent()  # before any work: the parent may have died while this process started
    import cat_gym  # noqa: F401  (registers the ids in a fresh process)
    from policies.agents import make_agent

    try:
        worker = _Worker(make_agent(agent, checkpoint, agent_kwargs), trace)
        worker.run_all(tasks.get, results.put)
    finally:
        results.put(None)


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


def file_sha256(path: str | os.PathLike) -> str:
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def git_commit() -> str | None:
    """The commit of the cat-gym checkout this runs from (None outside a git checkout); ``+dirty`` with uncommitted changes."""
    import subprocess

    from cat_gym.files import PROJECT_ROOT as root

    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return commit + ("+dirty" if dirty else "")


def provenance(cfg: EvalConfig, checkpoint: str | None) -> dict:
    """DESIGN section 11: the command, commit, version and date of an evaluation, and the checkpoint file it drove."""
    return run_provenance(eval_command(cfg), checkpoint)


def run_provenance(command: str, checkpoint: str | None) -> dict:
    """The provenance of any results file made by ``command`` (closed or open loop), with the checkpoint it used."""
    import datetime

    from cat_gym import __version__

    out = {"command": command, "commit": git_commit(), "cat_gym_version": __version__,
           "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")}
    if checkpoint is not None:
        out.update(checkpoint=Path(checkpoint).name, checkpoint_sha256=file_sha256(checkpoint))
    return out


def results_from_records(cfg: EvalConfig, records: list[dict], meta: dict | None = None) -> dict:
    ordered = sorted(records, key=lambda r: (r["repetition"], r.get("suite_index", 0), r["route"]))
    score_keys = ("route", "town", "weather", "repetition", "length_m", "driven_m", "outside_lane_pct", "rc", "is", "ds", "status", "infractions")
    routes = [{**{k: r[k] for k in score_keys}, **({"error": r["error"]} if "error" in r else {})} for r in ordered]
    return {"agent": cfg.agent, "suite": cfg.suite, "repetitions": cfg.repetitions, "seed": cfg.seed, "checkpoint": cfg.checkpoint,
            "routes": routes, "summary": summarize(routes) if routes else {},
            "wall_s": round(sum(r.get("wall_s", 0.0) for r in ordered), 1),
            "agent_kwargs": cfg.agent_kwargs, "command": eval_command(cfg), **(meta or {})}


def eval_command(cfg: EvalConfig) -> str:
    """The ``cat-gym evaluate`` command line of ``cfg``."""
    return (f"cat-gym evaluate --agent {cfg.agent} --suite {cfg.suite} --repetitions {cfg.repetitions} --seed {cfg.seed}"
            + (f" --routes {routes_text(cfg.routes)}" if cfg.routes else "")
            + (f" --checkpoint {cfg.checkpoint}" if cfg.checkpoint else "")
            + (f" --agent-kwargs {shlex.quote(json.dumps(cfg.agent_kwargs))}" if cfg.agent_kwargs else "")
            + (" --trace" if cfg.trace else "") + (f" --backend {cfg.backend}" if cfg.backend != "local" else "")
            + (f" --ray-address {shlex.quote(cfg.ray_address)}" if cfg.ray_address else "") + f" --out {cfg.out}")


def evaluate(cfg: EvalConfig, progress: bool = True) -> dict:
    """Run (or resume) an evaluation; returns the results dict (also in ``out/results.json``)."""
    if cfg.repetitions < 1:
        raise ValueError(f"repetitions must be >= 1, got {cfg.repetitions}")
    if cfg.workers < 1:
        raise ValueError(f"workers must be >= 1, got {cfg.workers}")
    if cfg.backend not in BACKENDS:
        raise ValueError(f"backend={cfg.backend!r} is invalid: expected one of {BACKENDS}")
    specs = get_suite(cfg.suite, cfg.routes)
    from policies.agents import make_agent

    agent = make_agent(cfg.agent, cfg.checkpoint, cfg.agent_kwargs)  # a bad name or checkpoint fails here, not in every worker
    checkpoint = getattr(agent, "checkpoint", None)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    meta_path = out / META
    if meta_path.exists():
        previous = json.loads(meta_path.read_text())
        if previous.get("identity") != cfg.identity():
            raise ValueError(f"{out} holds an evaluation with other settings ({previous.get('identity')}); use another --out folder")
    previous_s = float(json.loads(meta_path.read_text()).get("elapsed_s", 0.0)) if meta_path.exists() else 0.0
    meta = {"provenance": provenance(cfg, checkpoint), "elapsed_s": previous_s}
    atomic_write_json(meta_path, {"identity": cfg.identity(), "config": asdict(cfg), "elapsed_s": previous_s})
    started = time.perf_counter()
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
        meta["elapsed_s"] = round(previous_s + time.perf_counter() - started, 1)
        atomic_write_json(out / RESULTS, results_from_records(cfg, records, meta))
        bar.set_postfix_str(f"{record['route']} DS {record['ds']:.0f} {record['status']}")
        bar.update(1)

    if todo:
        if cfg.backend == "ray":
            _run_ray(cfg, agent, todo, finish)
        elif cfg.workers == 1:
            pending = iter(todo)
            _Worker(agent, cfg.trace).run_all(lambda: next(pending, None), finish)
        else:
            _run_processes(cfg, todo, finish, len(wanted) - len(records))
    bar.close()
    meta["elapsed_s"] = round(previous_s + time.perf_counter() - started, 1)
    atomic_write_json(meta_path, {"identity": cfg.identity(), "config": asdict(cfg), "elapsed_s": meta["elapsed_s"]})
    results = results_from_records(cfg, records, meta)
    atomic_write_json(out / RESULTS, results)
    return results
