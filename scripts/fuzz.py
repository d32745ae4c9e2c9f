#!/usr/bin/env python
"""The long fuzz profile: Hypothesis over every env id's settings and actions until a step budget is spent.

    python scripts/fuzz.py --steps 1000000 --workers 2 --out results/fuzz.json

Work is cut into chunks, one Hypothesis run of ``--examples`` episodes (``cat_gym.fuzzing``:
valid settings with action runs, then bad settings) per chunk, each with its own seed and env id
in turn. A failure is recorded with its chunk seed, env id and the falsifying example (no
shrinking), and fuzzing goes on. The JSON is rewritten after every chunk, so a killed run keeps
its figures; ``--resume`` continues after the chunks already in it.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
import traceback
import warnings
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_chunk(task: tuple[int, str, int, int]) -> dict:
    chunk, env_id, examples, max_steps = task
    warnings.simplefilter("ignore")
    from hypothesis import HealthCheck, Phase, given, seed, settings
    from hypothesis import strategies as st

    from cat_gym.fuzzing import action_runs, check_episode, check_invalid_setting, invalid_setting, valid_settings

    counts = {"steps": 0, "episodes": 0, "settings_refused": 0}
    common = settings(max_examples=examples, deadline=None, database=None, phases=(Phase.generate,), suppress_health_check=list(HealthCheck))

    @seed(chunk)
    @common
    @given(valid_settings(env_id), st.integers(0, 2**31 - 1), action_runs(max_runs=20, max_length=150))
    def episodes(env_settings, env_seed, runs):
        steps, begun = check_episode(env_id, env_settings, env_seed, runs, max_steps=max_steps)
        counts["steps"] += steps
        counts["episodes"] += begun

    @seed(chunk)
    @settings(common, max_examples=4 * examples)
    @given(invalid_setting(env_id))
    def refused(case):
        check_invalid_setting(env_id, *case)
        counts["settings_refused"] += 1

    t0 = time.perf_counter()
    failures = []
    for test in (episodes, refused):
        try:
            test()
        except BaseException as exc:  # noqa: BLE001 - every failure is recorded, fuzzing goes on
            if isinstance(exc, KeyboardInterrupt):
                raise
            failures.append({"chunk_seed": chunk, "env_id": env_id, "test": test.__name__, "error": f"{type(exc).__name__}: {exc}"[:4000],
                             "traceback": traceback.format_exc()[-4000:]})
    return {"chunk": chunk, "env_id": env_id, **counts, "failures": failures, "seconds": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="env steps to take in all")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--examples", type=int, default=20, help="episodes per chunk (and 4x as many bad settings)")
    parser.add_argument("--max-steps", type=int, default=2000, help="env steps per episode at most")
    parser.add_argument("--out", default="results/fuzz.json")
    parser.add_argument("--resume", action="store_true", help="continue the run in --out")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from cat_gym.files import atomic_write_json
    from cat_gym.fuzzing import ENV_IDS

    out = Path(args.out)
    previous = json.loads(out.read_text()) if args.resume and out.exists() else None
    chunks = list(previous["chunks"]) if previous else []
    command = "python scripts/fuzz.py " + " ".join(argv if argv is not None else sys.argv[1:])
    start = time.perf_counter()
    elapsed_before = previous["wall_s"] if previous else 0.0

    def totals() -> dict:
        failures = [f for c in chunks for f in c["failures"]]
        return {"command": command, "steps": sum(c["steps"] for c in chunks), "episodes": sum(c["episodes"] for c in chunks),
                "settings_refused": sum(c["settings_refused"] for c in chunks), "crashes": len(failures),
                "failure_seeds": sorted({(f["env_id"], f["chunk_seed"]) for f in failures}),
                "steps_per_env_id": {e: sum(c["steps"] for c in chunks if c["env_id"] == e) for e in ENV_IDS},
                "wall_s": round(elapsed_before + time.perf_counter() - start, 1), "failures": failures, "chunks": chunks}

    def tasks():
        k = max((c["chunk"] for c in chunks), default=-1) + 1
        while True:
            yield k, ENV_IDS[k % len(ENV_IDS)], args.examples, args.max_steps
            k += 1

    from cat_gym.processes import exit_with_parent

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(args.workers, initializer=exit_with_parent) as pool:
        for result in pool.imap_unordered(run_chunk, tasks()):
            chunks.append(result)
            summary = totals()
            atomic_write_json(out, summary)
            print(f"{summary['steps']:>9} steps, {summary['episodes']} episodes, {summary['settings_refused']} bad settings refused, "
                  f"{summary['crashes']} crashes ({result['env_id']} chunk {result['chunk']}: {result['steps']} steps in {result['seconds']} s)",
                  flush=True)
            if summary["steps"] >= args.steps:
                pool.terminate()
                break
    summary = totals()
    atomic_write_json(out, summary)
    return 1 if summary["crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
