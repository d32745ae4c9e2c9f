"""The ``cat-gym`` console script."""

from __future__ import annotations

import argparse
import json
import sys

from cat_gym.benchmark.table import add_parser as add_table_parser


def _demo(args: argparse.Namespace) -> int:
    from cat_gym.demo import DemoConfig, run_demo

    run_demo(DemoConfig(out=args.out, suite=args.suite, video_route=args.video_route, workers=args.workers, seed=args.seed,
                        max_steps=args.max_steps, preset=args.preset))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from cat_gym.bench import BenchConfig, run_bench

    run_bench(BenchConfig(steps=args.steps, actor_counts=tuple(args.actors), town=args.town, out=args.out))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from cat_gym.benchmark.evaluate import EvalConfig, evaluate
    from cat_gym.benchmark.table import make_table

    routes = _parse_routes(args.routes)
    cfg = EvalConfig(agent=args.agent, suite=args.suite, repetitions=args.repetitions, out=args.out, workers=args.workers, seed=args.seed,
                     checkpoint=args.checkpoint, routes=routes)
    results = evaluate(cfg)
    print(make_table([results], "markdown"))
    print(f"results: {args.out}/results.json")
    return 0


def _parse_routes(text: str | None) -> list[int] | None:
    if not text:
        return None
    routes: list[int] = []
    for part in text.split(","):
        if ":" in part:
            a, b = part.split(":")
            routes.extend(range(int(a), int(b)))
        else:
            routes.append(int(part))
    return routes


def _collect(args: argparse.Namespace) -> int:
    from cat_gym.data.collect import CollectConfig, collect

    summary = collect(CollectConfig(suite=args.suite, out=args.out, workers=args.workers, agent=args.agent, seed=args.seed,
                                    weather_every=args.weather_every, routes=_parse_routes(args.routes)))
    print(json.dumps({k: v for k, v in summary.items() if k != "config"}, indent=2))
    return 1 if summary["errors"] else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cat-gym", description="cat-gym: CaT-style privileged-to-sensorimotor driving on a CPU")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the main job on embedded defaults")
    demo.add_argument("--out", default="runs/demo", help="output folder (evaluations, table, video, score record)")
    demo.add_argument("--suite", default="quick", help="suite the agents are evaluated on")
    demo.add_argument("--video-route", type=int, default=2, help="position in the suite of the filmed route")
    demo.add_argument("--workers", type=int, default=2)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--max-steps", type=int, default=1500, help="at most this many 0.1 s ticks of the filmed drive")
    demo.add_argument("--preset", default="paper", choices=("paper", "cpu"), help="camera size of the filmed drive")
    demo.set_defaults(func=_demo)

    bench = sub.add_parser("bench", help="simulator throughput against highway-env")
    bench.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    bench.add_argument("--actors", type=int, nargs="+", default=[50, 100, 200, 400], help="actor counts for the scaling table")
    bench.add_argument("--town", default="Town05")
    bench.add_argument("--out", default=None, help="write the results as JSON to this file")
    bench.set_defaults(func=_bench)
    ev = sub.add_parser("evaluate", help="run an agent over a route suite (closed loop, resumable)")
    ev.add_argument("--agent", default="expert", help="agent name (expert, route_follower, ...) or module:factory")
    ev.add_argument("--suite", default="quick", help="train, longest6, town0205 or quick")
    ev.add_argument("--repetitions", type=int, default=1, help="repetitions of the suite (traffic seeds)")
    ev.add_argument("--out", default="runs/evaluate", help="output folder (records.jsonl, results.json); rerun to resume")
    ev.add_argument("--workers", type=int, default=max(1, min(2, _cpus())), help="worker processes")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--checkpoint", default=None, help="checkpoint of a trained agent")
    ev.add_argument("--routes", default=None, help="only these suite positions, e.g. 0,3,5:9")
    ev.set_defaults(func=_evaluate)
    co = sub.add_parser("collect", help="drive the expert over a suite and write scene logs (resumable)")
    co.add_argument("--suite", default="train")
    co.add_argument("--out", default="data/train", help="folder of the scene logs (one .h5 per route)")
    co.add_argument("--workers", type=int, default=max(1, min(2, _cpus())))
    co.add_argument("--agent", default="expert", help="a privileged agent")
    co.add_argument("--seed", type=int, default=0)
    co.add_argument("--weather-every", type=int, default=20, help="ticks between weather changes (0: never)")
    co.add_argument("--routes", default=None, help="only these suite positions, e.g. 0:100")
    co.set_defaults(func=_collect)
    add_table_parser(sub)
    return parser


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ValueError as exc:
        print(f"cat-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
