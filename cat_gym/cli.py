"""The ``cat-gym`` console script."""

from __future__ import annotations

import argparse
import sys

from cat_gym.benchmark.table import add_parser as add_table_parser


def _demo(args: argparse.Namespace) -> int:
    from cat_gym.demo import DemoConfig, run_demo

    run_demo(DemoConfig(out=args.out, town=args.town, route=args.route, traffic=args.traffic, seed=args.seed, max_steps=args.max_steps))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from cat_gym.bench import BenchConfig, run_bench

    run_bench(BenchConfig(steps=args.steps, actor_counts=tuple(args.actors), town=args.town, out=args.out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cat-gym", description="cat-gym: CaT-style privileged-to-sensorimotor driving on a CPU")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="the main job on embedded defaults")
    demo.add_argument("--out", default="runs/demo", help="output folder (video, score record)")
    demo.add_argument("--town", default="Town05")
    demo.add_argument("--route", type=int, default=0, help="training route index of the town")
    demo.add_argument("--traffic", default="dense", choices=("empty", "regular", "dense"))
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--max-steps", type=int, default=1500, help="at most this many 0.1 s ticks")
    demo.set_defaults(func=_demo)

    bench = sub.add_parser("bench", help="simulator throughput against highway-env")
    bench.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    bench.add_argument("--actors", type=int, nargs="+", default=[50, 100, 200, 400], help="actor counts for the scaling table")
    bench.add_argument("--town", default="Town05")
    bench.add_argument("--out", default=None, help="write the results as JSON to this file")
    bench.set_defaults(func=_bench)
    add_table_parser(sub)
    return parser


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
