"""The ``cat-gym`` console script."""

from __future__ import annotations

import argparse
import json
import sys

from cat_gym.benchmark.paper import add_parser as add_paper_parser
from cat_gym.benchmark.report import add_parser as add_report_parser
from cat_gym.benchmark.suites import parse_routes
from cat_gym.benchmark.table import add_parser as add_table_parser
from cat_gym.training.config import TRAINERS


def _demo(args: argparse.Namespace) -> int:
    from cat_gym.demo import DemoConfig, run_demo

    run_demo(DemoConfig(out=args.out, suite=args.suite, video_route=args.video_route, workers=args.workers, seed=args.seed,
                        max_steps=args.max_steps, preset=args.preset))
    return 0


def _bench(args: argparse.Namespace) -> int:
    if args.train is not None:
        from cat_gym.training.bench import TrainBenchConfig, run_train_bench

        run_train_bench(TrainBenchConfig(kind=args.train, data=args.data, preset=args.preset, batches=args.batches, batch_size=args.batch_size,
                                         threads=args.threads, workers=args.workers, precision=args.precision, out=args.out))
        return 0
    if args.collect is not None:
        from cat_gym.data.collect import bench_collect

        bench_collect(args.collect, parse_routes(args.routes), suite=args.suite, checkpoint=args.checkpoint, out=args.out)
        return 0
    from cat_gym.bench import BenchConfig, run_bench

    run_bench(BenchConfig(steps=args.steps, actor_counts=tuple(args.actors), town=args.town, out=args.out))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from cat_gym.benchmark.table import make_table

    if args.open_loop:
        from cat_gym.benchmark.open_loop import OpenLoopConfig, evaluate_open_loop

        if args.data is None:
            raise ValueError("--open-loop needs --data: a folder of held-out scene logs (cat-gym collect)")
        out = args.out or "runs/open_loop"
        results = evaluate_open_loop(OpenLoopConfig(agent=args.agent, data=args.data, checkpoint=args.checkpoint, out=out, stride=args.stride,
                                                    batch_size=args.batch_size, workers=args.workers))
    else:
        from cat_gym.benchmark.evaluate import EvalConfig, evaluate

        if args.data is not None:
            raise ValueError("--data is for --open-loop evaluation; a closed-loop evaluation drives the routes of --suite")
        out = args.out or "runs/evaluate"
        routes = parse_routes(args.routes)
        agent_kwargs = json.loads(args.agent_kwargs) if args.agent_kwargs else {}
        if not isinstance(agent_kwargs, dict):
            raise ValueError(f"--agent-kwargs must be a JSON object of the agent's keyword arguments, got {args.agent_kwargs!r}")
        cfg = EvalConfig(agent=args.agent, suite=args.suite, repetitions=args.repetitions, out=out, workers=args.workers, seed=args.seed,
                         checkpoint=args.checkpoint, routes=routes, agent_kwargs=agent_kwargs, trace=args.trace, backend=args.backend,
                         ray_address=args.ray_address)
        results = evaluate(cfg)
    print(make_table([results], "markdown"))
    print(f"results: {out}/results.json")
    return 0


TRAIN_KINDS = tuple(TRAINERS)
"""Models of ``cat-gym train`` (DESIGN section 9; ``cat_gym.training.config.TRAINERS``)."""


def _trainer(kind: str):
    from cat_gym.training.config import trainer_parts

    config_cls, train, _ = trainer_parts(kind)
    return config_cls, train


def _train(args: argparse.Namespace) -> int:
    from cat_gym.training.config import config_from_args

    config_cls, train = _trainer(args.kind)
    summary = train(config_from_args(config_cls, args))
    shown = {key: summary[key] for key in ("out", "best", "epochs", "steps", "parameters") if key in summary}
    if summary.get("history"):
        shown["last_epoch"] = summary["history"][-1]
    print(json.dumps(shown, indent=2))
    print(f"best checkpoint: {summary.get('best_checkpoint', summary['out'] + '/best.pt')}")
    return 0


def _collect(args: argparse.Namespace) -> int:
    from cat_gym.data.collect import CollectConfig, collect

    summary = collect(CollectConfig(suite=args.suite, out=args.out, workers=args.workers, agent=args.agent, seed=args.seed,
                                    weather_every=args.weather_every, routes=parse_routes(args.routes), label=args.label,
                                    checkpoint=args.checkpoint, expert_share=args.expert_share, mix_every=args.mix_every,
                                    backend=args.backend, ray_address=args.ray_address))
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

    bench = sub.add_parser("bench", help="simulator throughput against highway-env, or (--train KIND) a trainer's learning throughput")
    bench.add_argument("--steps", type=int, default=2000, help="timed steps per measurement")
    bench.add_argument("--actors", type=int, nargs="+", default=[50, 100, 200, 400], help="actor counts for the scaling table")
    bench.add_argument("--town", default="Town05")
    bench.add_argument("--out", default=None, help="write the results as JSON to this file")
    bench.add_argument("--train", default=None, choices=TRAIN_KINDS, help="measure this trainer's samples/s instead (end to end and model alone)")
    bench.add_argument("--data", default=None, help="--train: scene logs to read (default: a few train routes collected into runs/bench_data)")
    bench.add_argument("--preset", default="cpu", choices=("paper", "cpu"), help="--train: size preset")
    bench.add_argument("--batches", type=int, default=30, help="--train: timed batches per measurement (rl: timed PPO updates)")
    bench.add_argument("--batch-size", type=int, default=None, help="--train: default the preset's")
    bench.add_argument("--threads", type=int, default=None, help="--train: torch threads (default the preset's)")
    bench.add_argument("--workers", type=int, default=None, help="--train: DataLoader workers (rl: env processes; default the preset's)")
    bench.add_argument("--precision", default=None, choices=("fp32", "bf16"), help="--train: default the preset's")
    bench.add_argument("--collect", default=None, metavar="AGENT",
                       help="measure a DAgger collection driven by this learned agent instead: lockstep against one route at a time")
    bench.add_argument("--suite", default="train", help="--collect: the suite of the routes")
    bench.add_argument("--routes", default=None, help="--collect: suite positions (0,3,5:9; default train routes 3100:3116)")
    bench.add_argument("--checkpoint", default=None, help="--collect: the driver's checkpoint (default the one it ships)")
    bench.set_defaults(func=_bench)
    ev = sub.add_parser("evaluate", help="run an agent over a route suite (closed loop, resumable)")
    ev.add_argument("--agent", default="expert", help="agent name (expert, route_follower, ...) or module:factory")
    ev.add_argument("--suite", default="quick", help="train, longest6, town0205 or quick")
    ev.add_argument("--repetitions", type=int, default=1, help="repetitions of the suite (traffic seeds)")
    ev.add_argument("--out", default=None, help="output folder (records.jsonl, results.json); rerun to resume (default runs/evaluate, "
                    "runs/open_loop with --open-loop)")
    ev.add_argument("--workers", type=int, default=max(1, min(2, _cpus())), help="worker processes (open loop: BEV rendering workers)")
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--checkpoint", default=None, help="checkpoint of a trained agent (teacher: default the shipped one)")
    ev.add_argument("--routes", default=None, help="only these suite positions, e.g. 0,3,5:9")
    ev.add_argument("--agent-kwargs", default=None,
                    help='JSON keyword arguments of the agent, e.g. \'{"controller": {"aim_index": 2}}\' for the teacher')
    ev.add_argument("--backend", default="local", choices=("local", "ray"), help="local: --workers processes here; ray: --workers Ray "
                    "actors (pip install 'cat-gym[ray]'), the same records")
    ev.add_argument("--ray-address", default=None, help="--backend ray: the cluster (auto, ray://head:10001); default RAY_ADDRESS or a "
                    "local instance")
    ev.add_argument("--trace", action="store_true", help="write the context of each counted infraction (ego, other actor, last 3 s "
                    "of speed, action and the agent's info) to trace.jsonl in --out")
    ev.add_argument("--open-loop", action="store_true", help="open loop on held-out scene logs (--data): ADE, FDE, collision rate")
    ev.add_argument("--data", default=None, help="scene logs of the open-loop evaluation")
    ev.add_argument("--stride", type=int, default=1, help="open loop: every stride-th tick of each log")
    ev.add_argument("--batch-size", type=int, default=64, help="open loop: samples per forward pass")
    ev.set_defaults(func=_evaluate)
    tr = sub.add_parser("train", help="train a model (resumable: rerun the same command)")
    train_kinds = tr.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind in TRAIN_KINDS:
        from cat_gym.training.config import add_config_flags

        config_cls, _ = _trainer(kind)
        kind_parser = train_kinds.add_parser(kind, help=(config_cls.__doc__ or "").strip().splitlines()[0])
        add_config_flags(kind_parser, config_cls)
        kind_parser.set_defaults(func=_train)
    co = sub.add_parser("collect", help="drive the expert (or another agent, the expert labelling) over a suite and write scene logs (resumable)")
    co.add_argument("--suite", default="train")
    co.add_argument("--out", default="data/train", help="folder of the scene logs (one .h5 per route)")
    co.add_argument("--workers", type=int, default=max(1, min(2, _cpus())))
    co.add_argument("--agent", default="expert", help="the driver: a privileged agent, or any agent with --label expert")
    co.add_argument("--seed", type=int, default=0)
    co.add_argument("--weather-every", type=int, default=20, help="ticks between weather changes (0: never)")
    co.add_argument("--routes", default=None, help="only these suite positions, e.g. 0:100")
    co.add_argument("--label", default=None, choices=("expert",), help="expert: the agent drives and the expert labels every tick "
                    "(its plan is the logs' waypoint label; DAgger)")
    co.add_argument("--checkpoint", default=None, help="--label expert: the driving agent's checkpoint (default: the one it ships)")
    co.add_argument("--expert-share", type=float, default=0.0, help="--label expert: probability that the expert's own action drives "
                    "a segment of --mix-every ticks (decay it over DAgger iterations)")
    co.add_argument("--mix-every", type=int, default=20, help="--label expert: ticks per segment of one driver")
    co.add_argument("--backend", default="local", choices=("local", "ray"), help="local: --workers processes here; ray: --workers Ray "
                    "actors that send their logs back (pip install 'cat-gym[ray]')")
    co.add_argument("--ray-address", default=None, help="--backend ray: the cluster (auto, ray://head:10001); default RAY_ADDRESS or a "
                    "local instance")
    co.set_defaults(func=_collect)
    add_table_parser(sub)
    add_paper_parser(sub)
    add_report_parser(sub)
    return parser


def _cpus() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"cat-gym {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
