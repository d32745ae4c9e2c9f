"""``cat-gym bench --train KIND``: learning throughput of a trainer on this machine (DESIGN section 10).

Measured in one run, with the trainer's own task (data pipeline, model, loss, optimiser):

* ``samples_per_s``: end to end, the training loop of ``Trainer`` (DataLoader workers
  rendering observations from scene logs held in memory, forward, backward, Adam);
* ``data_fraction``: the share of that wall time spent waiting for a batch;
* ``model_samples_per_s``: forward, backward and Adam on batches already in memory
  (the model's ceiling on this machine, at the run's threads);
* ``gflop_per_sample``: the forward pass's floating-point operations per sample
  (``torch.utils.flop_counter``: matrix products and convolutions);
* ``matmul_gflop_per_s``: a plain fp32 matrix product's speed at the run's threads, measured
  in the run: the machine's speed at that moment (a shared machine's varies);
* ``reference``: the same model-only figure and GFLOP of a reference model in the
  same run, so a speed-up is read on one machine: for the teacher, the ``cpu`` teacher
  of before the trainer (a 7x7 stem, ResNet-18 stages and wider GRU heads); for the
  student and the LBC-like baseline, the teacher they distil, trained by behaviour
  cloning on the same batches (their step runs that teacher's forward pass besides their
  own); for behaviour cloning, the same camera model with the other choice of IPM
  alignment; for TCP-like none (null: no other model reads its one front camera).

Every kind of ``cat_gym.training.config.TRAINERS`` is measured: its config class and task.

Without ``data`` it drives the expert over a few ``train`` routes into
``runs/bench_data/`` first (kept for the next run).
"""

from __future__ import annotations

import shlex
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from cat_gym.files import atomic_write_json

BENCH_DATA = "runs/bench_data"
BENCH_ROUTES = list(range(0, 400, 50))
"""Train-suite routes of the bench's own scene logs: one in each of the eight towns."""
REFERENCE_TEACHER = {"stem": "conv7", "depth": "resnet18", "hidden_dim": 128, "refine_iterations": 3}
"""The ``cpu`` teacher's model settings before the trainer was rebuilt: the bench's reference."""


@dataclass
class TrainBenchConfig:
    kind: str = "teacher"
    data: str | None = None
    """Scene logs to read (None: the bench's own, ``BENCH_DATA``)."""
    preset: str = "cpu"
    batches: int = 30
    """Timed batches of each measurement (after 3 untimed ones)."""
    batch_size: int | None = None
    threads: int | None = None
    workers: int | None = None
    precision: str | None = None
    out: str | None = None


def _bench_logs(progress: bool) -> str:
    from cat_gym.data.collect import CollectConfig, collect

    collect(CollectConfig(suite="train", routes=BENCH_ROUTES, out=BENCH_DATA, workers=2), progress=progress)
    return BENCH_DATA


def forward_gflop(model: torch.nn.Module, batch: dict[str, torch.Tensor], forward) -> float:
    """GFLOP per sample of ``forward(model, batch)`` (matrix products and convolutions)."""
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        forward(model, batch)
    return counter.get_total_flops() / 1e9 / int(batch["command"].shape[0])


def matmul_gflops(size: int = 1024, repeats: int = 20) -> float:
    """fp32 GFLOP/s of a plain (size x size) matrix product at this process's threads: how fast the machine is right
    now, to read the figures of a run against."""
    a, b = torch.randn(size, size), torch.randn(size, size)
    for _ in range(3):
        a @ b
    t0 = time.perf_counter()
    for _ in range(repeats):
        a @ b
    return 2.0 * size**3 * repeats / (time.perf_counter() - t0) / 1e9


def model_throughput(trainer, model: torch.nn.Module, batches: list[dict[str, torch.Tensor]], optimizer) -> float:
    """Samples/s of ``trainer.train_step`` (forward, backward, optimiser) on ``batches`` already in memory."""
    model.train()
    for batch in batches[:3]:
        trainer.train_step(model, optimizer, batch, 0)
    t0 = time.perf_counter()
    count = 0
    for batch in batches[3:]:
        trainer.train_step(model, optimizer, batch, 0)
        count += int(batch["command"].shape[0])
    return count / max(time.perf_counter() - t0, 1e-9)


def bench_command(cfg: TrainBenchConfig) -> str:
    parts = [f"cat-gym bench --train {cfg.kind} --preset {cfg.preset} --batches {cfg.batches}"]
    for name in ("data", "batch_size", "threads", "workers", "precision", "out"):
        value = getattr(cfg, name)
        if value is not None:
            parts.append(f"--{name.replace('_', '-')} {shlex.quote(str(value))}")
    return " ".join(parts)


def _run_rl_bench(cfg: TrainBenchConfig, progress: bool) -> dict[str, Any]:
    """The RL expert's PPO (``baselines.rl_expert.bench``): ``batches`` timed updates, ``workers`` env processes."""
    if cfg.data is not None or cfg.precision is not None:
        raise ValueError("cat-gym bench --train rl learns from its envs: --data and --precision do not apply")
    from baselines.rl_expert.bench import bench_rl

    result = bench_rl(cfg.preset, updates=cfg.batches, threads=cfg.threads, workers=cfg.workers, batch_size=cfg.batch_size, progress=progress)
    result["command"] = bench_command(cfg)
    if cfg.out:
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(cfg.out, result)
    return result


def _reference(kind: str, task, train_cfg, data: str, overrides: dict[str, Any], trainer):
    """(description, model, trainer) of ``kind``'s reference model on the same batches, or None where there is none."""
    from dataclasses import replace

    from cat_gym.training.student import StudentTask
    from cat_gym.training.teacher import TeacherTask, TeacherTrainConfig
    from cat_gym.training.trainer import Trainer
    from policies.teacher import Teacher, TeacherConfig

    if kind == "teacher":
        reference_cfg = TeacherConfig.from_preset(train_cfg.preset, train_cfg.bev_channels, **REFERENCE_TEACHER)
        return {"model": REFERENCE_TEACHER}, Teacher(reference_cfg), trainer
    if isinstance(task, StudentTask):  # student, lbc: the teacher it distils, whose forward pass its step runs too
        channels = task.teacher_cfg.bev_channels
        teacher_cfg = TeacherTrainConfig(data=data, out="runs/bench_train", preset=train_cfg.preset, bev_channels=channels, **overrides)
        return ({"model": "the distilled teacher, behaviour cloning", "bev_channels": channels}, Teacher(task.teacher_cfg),
                Trainer(TeacherTask(teacher_cfg.resolved()), progress=False))
    if kind == "bc":  # the same camera model with the other choice of alignment: what the IPM alignment costs
        reference_task = type(task)(replace(train_cfg, alignment=not train_cfg.alignment))
        described = f"the same camera model {'without' if train_cfg.alignment else 'with'} the IPM alignment, behaviour cloning"
        return {"model": described}, reference_task.build_model(), Trainer(reference_task, progress=False)
    return None  # tcp: no other model reads its one front camera


def run_train_bench(cfg: TrainBenchConfig, progress: bool = True) -> dict[str, Any]:
    """Measure (see the module docstring); writes ``cfg.out`` as JSON when given."""
    if cfg.kind == "rl":
        return _run_rl_bench(cfg, progress)
    from cat_gym.training.common import EpochSampler, set_threads
    from cat_gym.training.config import trainer_parts
    from cat_gym.training.trainer import Trainer, batch_sampler_loader

    config_cls, _, task_cls = trainer_parts(cfg.kind)
    data = cfg.data or _bench_logs(progress)
    overrides = {k: getattr(cfg, k) for k in ("batch_size", "threads", "workers", "precision") if getattr(cfg, k) is not None}
    train_cfg = config_cls(data=data, out="runs/bench_train", preset=cfg.preset, val_fraction=0.1, **overrides).resolved()
    task = task_cls(train_cfg)
    set_threads(train_cfg.threads)
    threads = torch.get_num_threads()
    trainer = Trainer(task, progress=False)
    train_set, _, _ = task.datasets()
    needed = (cfg.batches + 3) * train_cfg.batch_size
    sampler = EpochSampler(len(train_set), needed, train_cfg.seed, chunk=train_cfg.sample_chunk, tag_epoch=True)
    loader = batch_sampler_loader(train_set, train_cfg.batch_size, train_cfg.workers, sampler)

    torch.manual_seed(0)
    model = task.build_model()
    optimizer = torch.optim.Adam(model.parameters(), lr=train_cfg.lr)
    # end to end: the trainer's loop over the DataLoader
    kept: list[dict[str, torch.Tensor]] = []
    wait_s, count, t0 = 0.0, 0, None
    t_wait = time.perf_counter()
    for k, batch in enumerate(loader):
        if k == 3:
            t0, wait_s, count = time.perf_counter(), 0.0, 0
            t_wait = t0
        wait_s += time.perf_counter() - t_wait
        trainer.train_step(model, optimizer, batch, 0)
        if len(kept) < 13:
            kept.append(batch)
        count += int(batch["command"].shape[0])
        t_wait = time.perf_counter()
    wall = time.perf_counter() - t0
    del loader
    result: dict[str, Any] = {"kind": cfg.kind, "preset": cfg.preset, "threads": threads, "workers": train_cfg.workers,
                              "batch_size": train_cfg.batch_size, "precision": train_cfg.precision, "batches": cfg.batches,
                              "samples_per_s": round(count / wall, 1), "data_fraction": round(wait_s / wall, 3)}
    result["model_samples_per_s"] = round(model_throughput(trainer, model, kept, optimizer), 1)
    result["matmul_gflop_per_s"] = round(matmul_gflops(), 1)
    result["gflop_per_sample"] = round(forward_gflop(model, kept[0], task.forward), 4)
    result["parameters"] = sum(p.numel() for p in model.parameters())
    # the reference model, same batches, same threads and precision
    torch.manual_seed(0)
    reference = _reference(cfg.kind, task, train_cfg, data, overrides, trainer)
    result["reference"] = None
    if reference is not None:
        described, reference_model, reference_trainer = reference
        reference_optimizer = torch.optim.Adam(reference_model.parameters(), lr=train_cfg.lr)
        reference_speed = model_throughput(reference_trainer, reference_model, kept, reference_optimizer)
        result["reference"] = {**described, "model_samples_per_s": round(reference_speed, 1),
                               "gflop_per_sample": round(forward_gflop(reference_model, kept[0], reference_trainer.task.forward), 4),
                               "parameters": sum(p.numel() for p in reference_model.parameters())}
        result["model_speedup"] = round(result["model_samples_per_s"] / result["reference"]["model_samples_per_s"], 2)
    result["command"] = bench_command(cfg)
    task.close()
    if progress:
        print(f"cat-gym bench --train {cfg.kind} ({cfg.preset}, {threads} thread(s), {train_cfg.workers} worker(s), batch "
              f"{train_cfg.batch_size}, {train_cfg.precision}): {result['samples_per_s']:.0f} samples/s end to end "
              f"(data {100 * result['data_fraction']:.0f} % of the time), model alone {result['model_samples_per_s']:.0f} samples/s, "
              f"{result['gflop_per_sample']:.3f} GFLOP/sample forward" + ("" if result["reference"] is None else
              f"; reference model {result['reference']['model_samples_per_s']:.0f} samples/s, "
              f"{result['reference']['gflop_per_sample']:.3f} GFLOP/sample"))
    if cfg.out:
        Path(cfg.out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(cfg.out, result)
    return result

