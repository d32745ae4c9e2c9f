"""``cat-gym train teacher``: behaviour cloning of the expert's waypoints by the privileged teacher.

Read top to bottom: the config (one comment per field), the presets of the
schedule, then ``train_teacher``.

* Data: scene logs rendered on the fly (``SceneLogDataset``, ``observation="teacher"``
  at the model's BEV size and channel set), only ticks whose 2.5 s future is logged.
  Train and validation logs are split by route (``split_by_route``), or the
  validation logs come from their own folder (``val_data``).
* Loss: ``policies.losses.teacher_bc_loss`` (L1 on the recorded command's branch,
  first pass and every refinement, + 0.1 x command BCE, + 0.5 x the brake
  classifier's BCE against the expert's ``target_speed`` label). Adam, the learning
  rate halved every ``lr_step_epochs``.
* Each epoch: TensorBoard scalars (``losses/*``, ``charts/*``, ``eval/*``) under
  ``<out>/tensorboard``, the validation ADE / FDE of the recorded branch, then
  ``<out>/last.pt`` (everything needed to resume) and, when the validation ADE is
  the best so far, ``<out>/best.pt`` (weights, config, data identity, metrics; no
  optimiser state, so it is the small file an agent loads). ``<out>/history.json``
  holds the per-epoch metrics.
* Resume: run the same command again; it continues after the last finished epoch
  (an epoch cut by a kill is redone). A different model, schedule or data set in
  the same ``--out`` is refused; ``fresh=True`` starts over.
"""

from __future__ import annotations

import json
import math
import shlex
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from cat_gym.data.dataset import PoseAugmented, SceneLogDataset, log_paths, split_by_route
from cat_gym.data.scene_log import WAYPOINT_COUNT
from cat_gym.training.common import (
    BEST,
    LAST,
    EpochSampler,
    atomic_torch_save,
    atomic_write_json,
    config_differences,
    data_hash,
    evenly_spaced,
    load_checkpoint,
    make_checkpoint,
    set_threads,
    summary_writer,
)

KIND = "teacher"

SCHEDULE_PRESETS: dict[str, dict[str, Any]] = {
    # CaT / LAV: 80 epochs over the whole data set, batch 512, Adam 3e-4 halved every 30 epochs
    "paper": {"epochs": 80, "batch_size": 512, "lr": 3e-4, "lr_step_epochs": 30, "samples_per_epoch": None, "val_samples": None,
              "workers": 4, "threads": 0, "sample_chunk": 1},
    # 15 epochs of 16,000 random samples (240,000 in all) at batch 64: about 130 samples/s on 2 cores
    # (1 training thread, 1 rendering worker) is 31 minutes, plus about 1 minute of validation
    "cpu": {"epochs": 15, "batch_size": 64, "lr": 3e-4, "lr_step_epochs": 6, "samples_per_epoch": 16_000, "val_samples": 2_000,
            "workers": 1, "threads": 1, "sample_chunk": 8},
}
"""Schedule per size preset (the model's widths are ``policies.teacher.TEACHER_PRESETS``)."""


@dataclass
class TeacherTrainConfig:
    data: str = "data/train"
    """Folder (or file) of scene logs to train on."""
    out: str = "runs/teacher"
    """Run folder: checkpoints, TensorBoard logs, history."""
    preset: str = "cpu"
    """Size preset of the model and schedule: paper or cpu."""
    bev_channels: str = "full"
    """BEV channel set, the privileged rows of CaT's Table 1: basic, history, forecast, full."""
    val_data: str | None = None
    """Separate validation logs; None: split ``data`` by route."""
    val_fraction: float = 0.1
    """Share of the routes of ``data`` held out for validation (without ``val_data``)."""
    epochs: int | None = None
    """Epochs (None: the preset's)."""
    batch_size: int | None = None
    lr: float | None = None
    """Adam learning rate at the start."""
    lr_step_epochs: int | None = None
    """The learning rate is halved every this many epochs."""
    lr_gamma: float = 0.5
    samples_per_epoch: int | None = None
    """Random samples per epoch (None: the preset's; 0: every training sample once)."""
    val_samples: int | None = None
    """Validation samples, evenly spaced over the validation logs (None: the preset's; 0: all)."""
    workers: int | None = None
    """DataLoader worker processes rendering the BEV (None: the preset's; 0: render in this process)."""
    threads: int | None = None
    """Torch threads of the training process (None: the preset's; 0: torch's default)."""
    sample_chunk: int | None = None
    """Samples are drawn in random blocks of this many consecutive ticks, 32 blocks
    interleaved (None: the preset's, cpu 8, paper 1). A fresh random tick costs a scene-log
    read of its history (about 53 samples/s per rendering worker at the cpu preset); a block
    reads on from the cached snapshots."""
    keep_stationary: float = 0.3
    """Share of the training ticks where the expert stands and stays (waits at lights and
    in queues, a quarter of the logs, labels all zero) kept in the training set. Kept
    whole, they teach that a standing car stays standing: the inertia problem
    (Codevilla et al. 2019), a teacher that does not pull away. Validation keeps every tick."""
    turn_repeat: int = 3
    """Each training tick whose logged future bends more than ``turn_lateral_m`` sideways is
    seen this many times as often (1: as often as any other, the setting before
    2026-12-13). At 2 m, 15 % of the ticks of data/train are turns (18 % of those kept
    after thinning the waits). Trained with 1, the teacher's paths bent less than the
    expert's where those bend (open loop ``turns``: 0.77 of the logged sideways offset),
    and after right turns it ended in the oncoming lane; with 3, 0.85."""
    turn_lateral_m: float = 2.0
    """A tick is a turn when its position 2.5 s on lies more than this sideways of its heading."""
    pose_fraction: float = 0.5
    """Share of the moving training samples seen from a displaced ego pose with labels
    that lead back to the logged path (``PoseAugmented``); 0 turns the augmentation off."""
    pose_lateral_m: float = 2.5
    """Largest sideways displacement (uniform in +-this). 1.0 before 2026-12-14: teachers
    trained so drifted 2-3.6 m into the oncoming lane, further off than any training
    pose, and drove on there (results/teacher_v5_brake/)."""
    pose_yaw_deg: float = 15.0
    """Largest heading displacement (uniform in +-this; 10 before 2026-12-14)."""
    pose_lead_back: int = 4
    """The labels of a displaced pose reach the logged path at this waypoint (4: 1 s on, the
    controller's aim point; 10, the last, before 2026-12-14). With 10 the label of the aim
    waypoint took back only 0.4 of the displacement; the sixth teacher, whose aim point sat
    0.3-0.6 m inside bends, then settled 1-2 m inside long bends, into the oncoming lane
    (results/teacher_v6/longest6_trace.jsonl), where the same controller fed route waypoints
    that are back on the route at once drives as well as the expert (``expert_plan``)."""
    speed_dropout: float = 0.5
    """Share of the training samples whose speed input reads 0. A teacher fed the true speed
    leaned on it: on the same BEV its waypoints stepped 0.02-0.11 m from standstill and
    0.4-0.6 m at 4 m/s, so once stopped it stayed stopped. With the speed often unknown,
    a speed of 0 says little and the BEV decides whether to go."""
    seed: int = 0
    log_every: int = 20
    """Optimiser steps between TensorBoard points."""
    fresh: bool = False
    """Start over even if ``out`` holds a run (its checkpoints are overwritten)."""
    model_overrides: dict | None = None
    """Fields of ``TeacherConfig`` to change from the preset's (e.g. ``{"base_width": 8}`` for tests)."""

    def resolved(self) -> TeacherTrainConfig:
        """A copy with every None taken from the preset, checked (ValueError names the field)."""
        if self.preset not in SCHEDULE_PRESETS:
            raise ValueError(f"preset={self.preset!r} is invalid: expected one of {tuple(SCHEDULE_PRESETS)}")
        values = asdict(self)
        for key, value in SCHEDULE_PRESETS[self.preset].items():
            if values[key] is None:
                values[key] = value
        for key in ("samples_per_epoch", "val_samples"):
            if values[key] == 0:
                values[key] = None
        cfg = TeacherTrainConfig(**values)
        if isinstance(cfg.pose_lead_back, bool) or not isinstance(cfg.pose_lead_back, int) or not 1 <= cfg.pose_lead_back <= WAYPOINT_COUNT:
            raise ValueError(f"pose_lead_back must be a waypoint number in 1..{WAYPOINT_COUNT}, got {cfg.pose_lead_back!r}")
        for key in ("epochs", "batch_size", "lr_step_epochs", "log_every", "sample_chunk", "turn_repeat"):
            value = getattr(cfg, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
        for key in ("workers", "threads"):
            value = getattr(cfg, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{key} must be an integer >= 0, got {value!r}")
        if not (isinstance(cfg.lr, (int, float)) and cfg.lr > 0):
            raise ValueError(f"lr must be a number > 0, got {cfg.lr!r}")
        for key in ("keep_stationary", "pose_fraction", "speed_dropout"):
            value = getattr(cfg, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{key} must be a number in [0, 1], got {value!r}")
        for key in ("pose_lateral_m", "pose_yaw_deg", "turn_lateral_m"):
            value = getattr(cfg, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"{key} must be a number >= 0, got {value!r}")
        if not 0.0 < cfg.lr_gamma <= 1.0:
            raise ValueError(f"lr_gamma must be in (0, 1], got {cfg.lr_gamma!r}")
        return cfg

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the run in ``out`` (not ``epochs``: a finished run can be extended)."""
        keep = ("preset", "bev_channels", "val_fraction", "batch_size", "lr", "lr_step_epochs", "lr_gamma", "samples_per_epoch", "val_samples",
                "sample_chunk", "keep_stationary", "turn_repeat", "turn_lateral_m", "pose_fraction", "pose_lateral_m", "pose_yaw_deg", "pose_lead_back", "speed_dropout",
                "seed", "model_overrides")
        return {key: getattr(self, key) for key in keep}


_ALWAYS_WRITTEN = ("data", "preset", "bev_channels", "out", "val_data", "fresh")
"""Settings that ``train_command`` writes in its fixed part (or, ``fresh``, never)."""


def train_command(cfg: TeacherTrainConfig) -> str:
    """The ``cat-gym train teacher`` command line of ``cfg``: its data, preset, channels and
    output, and a flag for every setting that differs from the preset's default."""
    from cat_gym.cli import train_setting_flags

    cfg = cfg.resolved()
    default = TeacherTrainConfig(preset=cfg.preset).resolved()
    parts = [f"cat-gym train teacher --data {cfg.data} --preset {cfg.preset} --bev-channels {cfg.bev_channels} --out {cfg.out}"]
    if cfg.val_data:
        parts.append(f"--val-data {cfg.val_data}")
    for key, flag in train_setting_flags().items():
        value = getattr(cfg, key)
        if key in _ALWAYS_WRITTEN or (key == "val_fraction" and cfg.val_data):
            continue
        if value != getattr(default, key):
            parts.append(f"{flag} {0 if value is None else value}")
    if cfg.model_overrides:
        parts.append(f"--model {shlex.quote(json.dumps(cfg.model_overrides))}")
    return " ".join(parts)


LEGACY_SETTINGS = {"turn_repeat": 1, "turn_lateral_m": 2.0, "pose_lead_back": 10}
"""What runs made before a setting existed did: their checkpoints lack it."""


def saved_identity(train_config: dict[str, Any]) -> dict[str, Any]:
    """The ``identity`` of a checkpoint's ``train_config``, with the settings it predates filled in (``LEGACY_SETTINGS``)."""
    return {**LEGACY_SETTINGS, **train_config.get("identity", {})}


def _model_config(cfg: TeacherTrainConfig):
    from policies.teacher import TeacherConfig

    return TeacherConfig.from_preset(cfg.preset, cfg.bev_channels, **(cfg.model_overrides or {}))


def _split(cfg: TeacherTrainConfig) -> tuple[list[Path], list[Path]]:
    if cfg.val_data is not None:
        return log_paths(cfg.data), log_paths(cfg.val_data)
    train, val = split_by_route(cfg.data, cfg.val_fraction, seed=cfg.seed)
    if not val:
        raise ValueError(f"{cfg.data} holds {len(train)} scene log(s): at least 2 are needed to hold one route out for validation "
                         "(or give --val-data)")
    return train, val


def _thinned_indices(stationary: np.ndarray, keep_stationary: float, seed: int) -> np.ndarray:
    """Sample indices with only a random ``keep_stationary`` share of the standing-and-staying
    ticks (``stationary``, ``SceneLogDataset.stationary_mask``), in order."""
    if keep_stationary >= 1.0:
        return np.arange(len(stationary))
    keep = ~stationary | (np.random.default_rng([seed, 1]).random(len(stationary)) < keep_stationary)
    return np.flatnonzero(keep)


def _with_turns_repeated(turning: np.ndarray, indices: np.ndarray, repeat: int) -> np.ndarray:
    """``indices`` followed by ``repeat - 1`` more copies of those of them that are turns
    (``turning``, ``SceneLogDataset.turning_mask``), each copy in order so that random blocks
    of consecutive positions stay blocks of consecutive ticks."""
    if repeat <= 1:
        return indices
    turns = indices[turning[indices]]
    return np.concatenate([indices] + [turns] * (repeat - 1))


def _loader(dataset, batch_size: int, workers: int, sampler=None) -> DataLoader:
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers, persistent_workers=workers > 0,
                      prefetch_factor=4 if workers > 0 else None, drop_last=False)


@torch.no_grad()
def validate(model, loader: DataLoader) -> dict[str, float]:
    """Validation metrics of the recorded command's branch: the loss terms, ADE and FDE (metres),
    command accuracy; with a brake classifier its accuracy, precision and recall (at probability 0.5)
    and the share of samples where the expert brakes."""
    from cat_gym.benchmark.open_loop import displacement_errors
    from policies.losses import brake_labels, teacher_bc_loss
    from policies.teacher import select_command

    model.eval()
    sums: dict[str, float] = {}
    brake_counts = np.zeros(3)  # true positives, predicted positives, actual positives
    count = 0
    for batch in loader:
        out = model(batch["bev"], batch["speed"], batch["goal"])
        losses = teacher_bc_loss(out, batch["waypoints"], batch["command"], target_speed=batch.get("target_speed"))
        ade, fde = displacement_errors(select_command(out["waypoints"], batch["command"]), batch["waypoints"])
        n = int(batch["command"].shape[0])
        values = {f"loss_{k}": float(v) * n for k, v in losses.items()}
        values.update(ade_m=float(ade.sum()), fde_m=float(fde.sum()),
                      command_accuracy=float((out["command_logits"].argmax(1) == batch["command"]).sum()))
        if "brake_logit" in out:
            said, meant = out["brake_logit"] > 0.0, brake_labels(batch["target_speed"]) > 0.5
            values["brake_accuracy"] = float((said == meant).sum())
            brake_counts += [float((said & meant).sum()), float(said.sum()), float(meant.sum())]
        for key, value in values.items():
            sums[key] = sums.get(key, 0.0) + value
        count += n
    model.train()
    metrics = {key: value / max(count, 1) for key, value in sums.items()}
    if "brake_accuracy" in metrics:
        tp, said, meant = (float(c) for c in brake_counts)  # plain floats: checkpoints are read with weights_only=True
        metrics.update(brake_precision=tp / max(said, 1.0), brake_recall=tp / max(meant, 1.0), brake_share=meant / max(count, 1))
    return metrics


def train_teacher(cfg: TeacherTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the teacher; returns the run summary (also ``<out>/summary.json``)."""
    from policies.losses import teacher_bc_loss
    from policies.teacher import Teacher

    cfg = cfg.resolved()
    set_threads(cfg.threads)
    model_cfg = _model_config(cfg)
    out = Path(cfg.out)
    train_paths, val_paths = _split(cfg)
    dataset_kw = {**model_cfg.dataset_settings(), "require_valid_waypoints": True}
    train_set = SceneLogDataset(train_paths, **dataset_kw)
    val_full = SceneLogDataset(val_paths, **dataset_kw)
    if len(train_set) == 0 or len(val_full) == 0:
        raise ValueError(f"no usable sample: the training logs hold {len(train_set)} and the validation logs {len(val_full)} ticks "
                         "with a logged 2.5 s future")
    if model_cfg.brake_head:
        for name, dataset in (("training", train_set), ("validation", val_full)):
            if "target_speed" not in dataset.label_names:
                raise ValueError(f"the {name} logs carry no target_speed label (extra labels: {list(dataset.label_names) or 'none'}), which "
                                 "the brake classifier learns from: collect them with the expert (`cat-gym collect`), or train without "
                                 """the classifier: --model '{"brake_head": false}'""")
    val_set = Subset(val_full, evenly_spaced(len(val_full), cfg.val_samples, cfg.sample_chunk))
    stationary, turning = train_set.stationary_and_turning_masks(cfg.turn_lateral_m)
    kept = _thinned_indices(stationary, cfg.keep_stationary, cfg.seed)
    train_indices = _with_turns_repeated(turning, kept, cfg.turn_repeat)
    train_data = PoseAugmented(train_set, train_indices, fraction=cfg.pose_fraction, lateral_m=cfg.pose_lateral_m,
                               yaw_deg=cfg.pose_yaw_deg, seed=cfg.seed, lead_back=cfg.pose_lead_back)
    data = {"hash": data_hash(train_paths + val_paths, list(train_set.ticks_per_log) + list(val_full.ticks_per_log)),
            "train_logs": [p.name for p in train_paths], "val_logs": [p.name for p in val_paths],
            "train_samples": len(train_set), "train_samples_kept": len(kept),
            "train_positions": len(train_data), "val_samples": len(val_set), "data": str(cfg.data), "val_data": cfg.val_data}

    torch.manual_seed(cfg.seed)
    model = Teacher(model_cfg)
    optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
    start_epoch, step, history, best = 0, 0, [], None
    last_path = out / LAST
    if last_path.exists() and not cfg.fresh:
        ckpt = load_checkpoint(last_path, KIND)
        problems = config_differences(ckpt["model_config"], model_cfg.as_dict())
        problems += config_differences(saved_identity(ckpt["train_config"]), cfg.identity())
        if ckpt["data"]["hash"] != data["hash"]:
            problems.append(f"data: {ckpt['data']['hash']} -> {data['hash']} (other scene logs)")
        if problems:
            raise ValueError(f"{out} holds a teacher run with other settings ({'; '.join(problems)}); "
                             "use another --out, or --fresh to start over there")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        start_epoch, step, history, best = int(ckpt["epoch"]), int(ckpt["step"]), list(ckpt["history"]), ckpt.get("best")
    out.mkdir(parents=True, exist_ok=True)

    sampler = EpochSampler(len(train_data), cfg.samples_per_epoch, cfg.seed, chunk=cfg.sample_chunk)
    train_loader = _loader(train_data, cfg.batch_size, cfg.workers, sampler)
    val_loader = _loader(val_set, cfg.batch_size, cfg.workers)
    writer = summary_writer(out / "tensorboard", purge_step=step if step else None)
    train_config = {**asdict(cfg), "identity": cfg.identity()}
    n_params = sum(p.numel() for p in model.parameters())
    if start_epoch == 0:
        writer.add_text("config", "```\n" + json.dumps({"train": train_config, "model": model_cfg.as_dict(), "data": {
            k: v for k, v in data.items() if not k.endswith("_logs")}, "parameters": n_params}, indent=2) + "\n```")
    model.train()
    try:
        for epoch in range(start_epoch, cfg.epochs):
            sampler.set_epoch(epoch)
            lr = optimizer.param_groups[0]["lr"]
            sums = {"total": 0.0, "first_pass": 0.0, "refine": 0.0, "command": 0.0, **({"brake": 0.0} if model_cfg.brake_head else {})}
            seen, wait_s = 0, 0.0
            t_epoch = t_log = time.perf_counter()
            seen_log = 0
            bar = tqdm(total=len(sampler), desc=f"teacher epoch {epoch + 1}/{cfg.epochs}", unit="sample", disable=not progress, leave=False)
            t_wait = time.perf_counter()
            dropout = torch.Generator().manual_seed(cfg.seed * 100_003 + epoch)
            for batch in train_loader:
                wait_s += time.perf_counter() - t_wait
                speed = batch["speed"]
                if cfg.speed_dropout > 0.0:
                    speed = speed.masked_fill(torch.rand(speed.shape[0], 1, generator=dropout) < cfg.speed_dropout, 0.0)
                output = model(batch["bev"], speed, batch["goal"])
                losses = teacher_bc_loss(output, batch["waypoints"], batch["command"], target_speed=batch.get("target_speed"))
                optimizer.zero_grad(set_to_none=True)
                losses["total"].backward()
                optimizer.step()
                values = {key: value.detach().item() for key, value in losses.items()}
                n = int(batch["command"].shape[0])
                step += 1
                seen += n
                seen_log += n
                for key in sums:
                    sums[key] += values[key] * n
                if not math.isfinite(values["total"]):
                    raise FloatingPointError(f"the loss became {values['total']} at step {step} (epoch {epoch + 1})")
                if step % cfg.log_every == 0:
                    now = time.perf_counter()
                    for key in sums:
                        writer.add_scalar(f"losses/{key}", values[key], step)
                    writer.add_scalar("charts/learning_rate", lr, step)
                    writer.add_scalar("charts/samples_per_s", seen_log / max(now - t_log, 1e-9), step)
                    writer.add_scalar("charts/epoch", epoch + seen / len(sampler), step)
                    t_log, seen_log = now, 0
                bar.update(n)
                bar.set_postfix_str(f"loss {values['total']:.3f} {seen / max(time.perf_counter() - t_epoch, 1e-9):.0f}/s")
                t_wait = time.perf_counter()
            bar.close()
            train_s = time.perf_counter() - t_epoch
            t_val = time.perf_counter()
            metrics = validate(model, val_loader)
            val_s = time.perf_counter() - t_val
            scheduler.step()
            record = {"epoch": epoch + 1, "step": step, "lr": lr, **{f"train_{k}": v / max(seen, 1) for k, v in sums.items()},
                      **{f"val_{k}": v for k, v in metrics.items()}, "train_samples": seen, "train_s": round(train_s, 1),
                      "samples_per_s": round(seen / max(train_s, 1e-9), 1), "data_wait_fraction": round(wait_s / max(train_s, 1e-9), 3),
                      "val_s": round(val_s, 1)}
            history.append(record)
            for key, value in metrics.items():
                writer.add_scalar(f"eval/{key}", value, step)
            writer.add_scalar("charts/epoch_samples_per_s", record["samples_per_s"], step)
            writer.add_scalar("charts/data_wait_fraction", record["data_wait_fraction"], step)
            writer.flush()
            is_best = best is None or metrics["ade_m"] < best["val_ade_m"]
            if is_best:
                best = {"epoch": epoch + 1, "val_ade_m": metrics["ade_m"], "val_fde_m": metrics["fde_m"]}
            common = {"train_config": train_config, "data": data, "epoch": epoch + 1, "step": step, "history": history, "best": best,
                      "parameters": n_params}
            if is_best:
                atomic_torch_save(make_checkpoint(KIND, model, model_cfg.as_dict(), **common), out / BEST)
            atomic_torch_save(make_checkpoint(KIND, model, model_cfg.as_dict(), **common, optimizer=optimizer.state_dict(),
                                              scheduler=scheduler.state_dict()), last_path)
            atomic_write_json(out / "history.json", history)
            if progress:
                tqdm.write(f"epoch {epoch + 1}/{cfg.epochs}: train loss {record['train_total']:.3f}, val ADE {metrics['ade_m']:.3f} m, "
                           f"FDE {metrics['fde_m']:.3f} m, {record['samples_per_s']:.0f} samples/s" + (" (best)" if is_best else ""))
    finally:
        writer.close()
        for dataset in (train_set, val_full):
            dataset.close()
    summary = {"out": str(out), "best": best, "epochs": cfg.epochs, "steps": step, "parameters": n_params, "model_config": model_cfg.as_dict(),
               "data": {k: v for k, v in data.items() if not k.endswith("_logs")}, "history": history,
               "command": train_command(cfg)}
    atomic_write_json(out / "summary.json", summary)
    return summary
