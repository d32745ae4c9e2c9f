"""The one training loop of every learned agent (DESIGN section 10).

An agent's training is a ``TrainConfig`` subclass (its settings; each field's
docstring is its ``cat-gym train KIND`` flag's help, ``cat_gym.training.config``) and a
``TrainingTask`` (its model, data and loss terms). ``Trainer(task).fit()`` runs it:

* Data: the task's training and validation datasets (``TrainingTask.datasets``),
  drawn by ``EpochSampler`` (a fresh random order or subset each epoch, from the seed
  and the epoch alone), in ``workers`` DataLoader processes.
* Optimisation: Adam, the learning rate multiplied by ``lr_gamma`` every
  ``lr_step_epochs`` epochs; the task's ``loss`` returns its terms and their
  weighted ``total``. ``precision="bf16"`` runs the forward pass under CPU autocast.
* Each epoch: the task's validation metrics, TensorBoard scalars under ``train/``,
  ``val/`` and ``perf/`` in ``<out>/tensorboard``, then ``<out>/last.pt``
  (everything needed to resume) and, when the task's ``best_metric`` is the lowest
  so far, ``<out>/best.pt`` (no optimiser state: the small file an agent loads).
  ``<out>/history.json`` holds the per-epoch records, ``<out>/summary.json`` the run.
  Both checkpoints are written atomically (``common.atomic_torch_save``).
* Start: a new model seeded with ``seed``, or the weights of the checkpoint ``init``.
* Resume: run the same command again; it continues after the last finished epoch
  (an epoch cut by a kill is redone, drawing the same samples and augmentations).
  A run with other settings (``TrainConfig.identity``), another model or other data
  in the same ``out`` is refused; ``fresh`` starts over.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any, Protocol

import torch
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from cat_gym.files import atomic_write_json
from cat_gym.training.common import (
    BEST,
    LAST,
    EpochSampler,
    atomic_torch_save,
    config_differences,
    field_defaults,
    load_checkpoint,
    make_checkpoint,
    set_threads,
    summary_writer,
)
from cat_gym.training.config import TrainConfig

class TrainingTask(Protocol):
    """What an agent's training gives the ``Trainer``.

    ``cfg`` is its resolved ``TrainConfig``; ``kind`` names the checkpoint's model
    (``teacher``, ...); ``best_metric`` is the validation metric (lower is better) that
    picks ``best.pt``; ``loss_names`` are the keys of ``loss`` averaged per epoch.
    """

    kind: str
    cfg: TrainConfig
    best_metric: str
    loss_names: tuple[str, ...]

    def model_config(self) -> dict[str, Any]:
        """The plain dict a checkpoint stores to rebuild the model."""

    def build_model(self) -> torch.nn.Module:
        """A new model (the trainer seeds torch first)."""

    def datasets(self) -> tuple[Dataset, Dataset, dict[str, Any]]:
        """(training set, validation set, data identity: at least ``hash``)."""

    def loss(self, model: torch.nn.Module, batch: Mapping[str, torch.Tensor], epoch: float) -> dict[str, torch.Tensor]:
        """The loss terms of a training batch and their weighted ``total``; ``epoch``: the epochs done before this batch,
        counting the share of the current one (schedules inside the loss, such as the student's coaching, read it)."""

    def validation_sums(self, model: torch.nn.Module, batch: Mapping[str, torch.Tensor]) -> tuple[dict[str, float], int]:
        """Per-metric sums over a validation batch (the model in eval mode, no grad) and its sample count."""

    def finish_validation(self, metrics: dict[str, float]) -> dict[str, float]:
        """The epoch's validation metrics from the means of the sums (ratios added here)."""

    def command(self) -> str:
        """The ``cat-gym train`` command line that repeats this run."""

    def close(self) -> None:
        """Release open files."""


def batch_sampler_loader(dataset: Dataset, batch_size: int, workers: int, sampler=None, generator: torch.Generator | None = None) -> DataLoader:
    """The trainers' DataLoader: ``workers`` persistent processes, each with 4 batches in flight."""
    return DataLoader(dataset, batch_size=batch_size, sampler=sampler, num_workers=workers, persistent_workers=workers > 0,
                      prefetch_factor=4 if workers > 0 else None, drop_last=False, generator=generator)


class Trainer:
    """Runs a ``TrainingTask`` (see the module docstring)."""

    def __init__(self, task: TrainingTask, progress: bool = True):
        self.task, self.cfg, self.progress = task, task.cfg, progress

    def _resume(self, model, optimizer, scheduler, data: dict[str, Any], out: Path) -> tuple[int, int, list, dict | None]:
        last_path = out / LAST
        if not last_path.exists() or self.cfg.fresh:
            return 0, 0, [], None
        ckpt = load_checkpoint(last_path, self.task.kind)
        problems = config_differences(ckpt["model_config"], self.task.model_config(), self._model_defaults())
        problems += config_differences(ckpt["train_config"].get("identity", {}), self.cfg.identity(), field_defaults(self.cfg))
        if ckpt["data"]["hash"] != data["hash"]:
            problems.append(f"data: {ckpt['data']['hash']} -> {data['hash']} (other scene logs)")
        for key in sorted(k for k in data if k.endswith("_sha256")):  # the files a run distils (a teacher, an RL expert)
            if ckpt["data"].get(key) != data[key]:
                problems.append(f"{key}: {ckpt['data'].get(key)} -> {data[key]} (another file)")
        if problems:
            raise ValueError(f"{out} holds a {self.task.kind} run with other settings ({'; '.join(problems)}); "
                             "use another --out, or --fresh to start over there")
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        scheduler.load_state_dict(ckpt["scheduler"])
        return int(ckpt["epoch"]), int(ckpt["step"]), list(ckpt["history"]), ckpt.get("best")

    def _model_defaults(self) -> dict[str, Any]:
        """The defaults of the task's model config fields (a checkpoint made before a field existed had its default)."""
        return field_defaults(getattr(self.task, "model_cfg", None))

    def _initialise(self, model: torch.nn.Module, path: str) -> None:
        """Load the weights of checkpoint ``path`` (``TrainConfig.init``) into a new model."""
        ckpt = load_checkpoint(path, self.task.kind)
        problems = config_differences(ckpt["model_config"], self.task.model_config(), self._model_defaults())
        if problems:
            raise ValueError(f"init={path} holds another {self.task.kind} model ({'; '.join(problems)}): it cannot start this run")
        model.load_state_dict(ckpt["model"])

    def validate(self, model: torch.nn.Module, loader: DataLoader) -> dict[str, float]:
        sums: dict[str, float] = {}
        count = 0
        model.eval()
        with torch.no_grad(), self._autocast():
            for batch in loader:
                values, n = self.task.validation_sums(model, batch)
                for key, value in values.items():
                    sums[key] = sums.get(key, 0.0) + float(value)
                count += n
        model.train()
        return self.task.finish_validation({key: value / max(count, 1) for key, value in sums.items()})

    def _autocast(self):
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.cfg.precision == "bf16")

    def train_step(self, model: torch.nn.Module, optimizer: torch.optim.Optimizer, batch: Mapping[str, torch.Tensor],
                   epoch: float) -> dict[str, torch.Tensor]:
        """One optimiser step on ``batch`` (the task's loss under the config's precision); returns the loss terms."""
        with self._autocast():
            losses = self.task.loss(model, batch, epoch)
        optimizer.zero_grad(set_to_none=True)
        losses["total"].backward()
        optimizer.step()
        return losses

    def fit(self) -> dict[str, Any]:
        """Train (or resume); returns the run summary (also ``<out>/summary.json``)."""
        cfg, task = self.cfg, self.task
        set_threads(cfg.threads)
        out = Path(cfg.out)
        train_set, val_set, data = task.datasets()
        torch.manual_seed(cfg.seed)
        model = task.build_model()
        optimizer = torch.optim.Adam(model.parameters(), lr=cfg.lr)
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_step_epochs, gamma=cfg.lr_gamma)
        start_epoch, step, history, best = self._resume(model, optimizer, scheduler, data, out)
        if start_epoch == 0 and cfg.init is not None:
            self._initialise(model, cfg.init)
        out.mkdir(parents=True, exist_ok=True)
        sampler = EpochSampler(len(train_set), cfg.samples_per_epoch or None, cfg.seed, chunk=getattr(cfg, "sample_chunk", 1) or 1, tag_epoch=True)
        train_loader = batch_sampler_loader(train_set, cfg.batch_size, cfg.workers, sampler)
        val_loader = batch_sampler_loader(val_set, cfg.batch_size, cfg.workers)
        writer = summary_writer(out / "tensorboard", purge_step=step if step else None)
        train_config = {**asdict(cfg), "identity": cfg.identity()}
        n_params = sum(p.numel() for p in model.parameters())
        if start_epoch == 0:
            writer.add_text("config", "```\n" + json.dumps({"train": train_config, "model": task.model_config(), "data": {
                k: v for k, v in data.items() if not k.endswith("_logs")}, "parameters": n_params}, indent=2) + "\n```")
        model.train()
        try:
            for epoch in range(start_epoch, cfg.epochs):
                step, record = self._epoch(model, optimizer, train_loader, sampler, writer, epoch, step)
                t_val = time.perf_counter()
                metrics = self.validate(model, val_loader)
                record.update({f"val_{k}": v for k, v in metrics.items()}, val_s=round(time.perf_counter() - t_val, 1))
                scheduler.step()
                history.append(record)
                for key, value in metrics.items():
                    writer.add_scalar(f"val/{key}", value, step)
                writer.add_scalar("perf/epoch_samples_per_s", record["samples_per_s"], step)
                writer.add_scalar("perf/data_fraction", record["data_fraction"], step)
                writer.flush()
                is_best = best is None or metrics[task.best_metric] < best[f"val_{task.best_metric}"]
                if is_best:
                    best = {"epoch": epoch + 1, **{f"val_{k}": v for k, v in metrics.items()}}
                common = {"train_config": train_config, "data": data, "epoch": epoch + 1, "step": step, "history": history, "best": best,
                          "parameters": n_params, "command": task.command()}
                if is_best:
                    atomic_torch_save(make_checkpoint(task.kind, model, task.model_config(), **common), out / BEST)
                atomic_torch_save(make_checkpoint(task.kind, model, task.model_config(), **common, optimizer=optimizer.state_dict(),
                                                  scheduler=scheduler.state_dict()), out / LAST)
                atomic_write_json(out / "history.json", history)
                if self.progress:
                    losses = ", ".join(f"{k} {record[f'train_{k}']:.3f}" for k in task.loss_names[:2])
                    tqdm.write(f"{task.kind} epoch {epoch + 1}/{cfg.epochs}: {losses}, val {task.best_metric} {metrics[task.best_metric]:.3f}, "
                               f"{record['samples_per_s']:.0f} samples/s, data {100 * record['data_fraction']:.0f} %" + (" (best)" if is_best else ""))
        finally:
            writer.close()
            task.close()
        summary = {"out": str(out), "kind": task.kind, "best": best, "epochs": cfg.epochs, "steps": step, "parameters": n_params,
                   "model_config": task.model_config(), "data": {k: v for k, v in data.items() if not k.endswith("_logs")},
                   "history": history, "command": task.command()}
        atomic_write_json(out / "summary.json", summary)
        return summary

    def _epoch(self, model, optimizer, loader: DataLoader, sampler: EpochSampler, writer, epoch: int, step: int) -> tuple[int, dict]:
        cfg, task = self.cfg, self.task
        sampler.set_epoch(epoch)
        lr = optimizer.param_groups[0]["lr"]
        sums = dict.fromkeys(task.loss_names, 0.0)
        seen = seen_log = 0
        wait_s = 0.0
        t_epoch = t_log = t_wait = time.perf_counter()
        bar = tqdm(total=len(sampler), desc=f"{task.kind} epoch {epoch + 1}/{cfg.epochs}", unit="sample", disable=not self.progress, leave=False)
        for batch in loader:
            wait_s += time.perf_counter() - t_wait
            losses = self.train_step(model, optimizer, batch, epoch + seen / max(len(sampler), 1))
            values = {key: losses[key].detach().item() for key in task.loss_names}
            if not math.isfinite(values["total"]):
                raise FloatingPointError(f"the loss became {values['total']} at step {step + 1} (epoch {epoch + 1})")
            n = int(next(iter(batch.values())).shape[0])
            step += 1
            seen += n
            seen_log += n
            for key in sums:
                sums[key] += values[key] * n
            if step % cfg.log_every == 0:
                now = time.perf_counter()
                for key in sums:
                    writer.add_scalar(f"train/{key}", values[key], step)
                writer.add_scalar("train/learning_rate", lr, step)
                writer.add_scalar("train/epoch", epoch + seen / len(sampler), step)
                writer.add_scalar("perf/samples_per_s", seen_log / max(now - t_log, 1e-9), step)
                t_log, seen_log = now, 0
            bar.update(n)
            bar.set_postfix_str(f"loss {values['total']:.3f} {seen / max(time.perf_counter() - t_epoch, 1e-9):.0f}/s")
            t_wait = time.perf_counter()
        bar.close()
        train_s = time.perf_counter() - t_epoch
        record = {"epoch": epoch + 1, "step": step, "lr": lr, **{f"train_{k}": v / max(seen, 1) for k, v in sums.items()},
                  "train_samples": seen, "train_s": round(train_s, 1), "samples_per_s": round(seen / max(train_s, 1e-9), 1),
                  "data_fraction": round(wait_s / max(train_s, 1e-9), 3)}
        return step, record
