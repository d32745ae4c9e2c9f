"""Pieces every cat-gym trainer shares: checkpoints, data identity, epoch sampling, logging.

Checkpoints are plain dicts of tensors, numbers, strings, lists and dicts, so that
``torch.load(path, weights_only=True)`` reads them (no pickled classes): a trained
agent is rebuilt from its ``model_config`` dict and ``model`` state dict. They are
written to a temporary file in the same folder and renamed onto their path
(``os.replace``), so a crash or a kill never leaves a half-written ``best.pt`` or
``last.pt``.

Layout of a checkpoint (``kind`` names the model: ``teacher``, ...)::

    {"format": "cat-gym checkpoint", "version": 1, "kind": str,
     "model_config": dict, "model": state dict, "weights_sha256": str (``weights_digest`` of "model"),
     "train_config": dict,
     "data": {"hash": str, "train_logs": [names], "val_logs": [names], ...},
     "epoch": int (epochs finished), "step": int (optimiser steps), "history": [per-epoch dicts],
     "best": dict | None, and in ``last.pt`` only: "optimizer", "scheduler" state dicts}

``load_checkpoint`` refuses, with a ValueError that says why, a file that is not one
(truncated, another format, pickled objects), of another version or kind, or whose
weights no longer match their recorded digest (changed after it was written).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Sampler

CHECKPOINT_FORMAT = "cat-gym checkpoint"
CHECKPOINT_VERSION = 1
LAST = "last.pt"
BEST = "best.pt"


def set_threads(threads: int) -> None:
    """Torch intra-op threads of this process (0 keeps torch's default).

    On a 2-core machine with another busy process, 2 threads ran the ``cpu`` teacher
    about 25 times slower than 1 (OpenMP threads wait for each other), so the trainers
    default to 1 there."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 0:
        raise ValueError(f"threads must be an integer >= 0 (0: torch's default), got {threads!r}")
    if threads:
        torch.set_num_threads(threads)


def atomic_torch_save(obj: Mapping[str, Any], path: str | os.PathLike) -> Path:
    """``torch.save`` to a temporary file beside ``path``, flushed to disk, then renamed onto it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save(dict(obj), f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def weights_digest(state_dict: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 of a state dict: every entry's name, dtype, shape and bytes, in order."""
    digest = hashlib.sha256()
    for name, value in state_dict.items():
        tensor = value.detach().cpu().contiguous() if isinstance(value, torch.Tensor) else torch.as_tensor(value)
        digest.update(f"{name}|{tensor.dtype}|{tuple(tensor.shape)}|".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes() if tensor.numel() else b"")
    return digest.hexdigest()


def make_checkpoint(kind: str, model: torch.nn.Module, model_config: Mapping[str, Any], **fields: Any) -> dict[str, Any]:
    """A checkpoint dict (see the module docstring); ``fields`` add or override entries."""
    state = model.state_dict()
    out: dict[str, Any] = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "kind": kind, "model_config": dict(model_config),
                           "model": state, "weights_sha256": weights_digest(state)}
    out.update(fields)
    return out


def load_checkpoint(path: str | os.PathLike, kind: str | None = None) -> dict[str, Any]:
    """Read a checkpoint with ``torch.load(weights_only=True)`` onto the CPU.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: not a cat-gym checkpoint, another version, (with ``kind``) of another model, or
            weights that do not match their recorded digest (``weights_sha256``; a checkpoint
            without one is not checked).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a truncated file, or one holding pickled objects
        raise ValueError(f"{path} is not a readable cat-gym checkpoint ({type(exc).__name__}: {exc})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a cat-gym checkpoint")
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{path}: checkpoint version {ckpt.get('version')}, this cat-gym reads version {CHECKPOINT_VERSION}")
    if kind is not None and ckpt.get("kind") != kind:
        raise ValueError(f"{path} holds a {ckpt.get('kind')!r} model, not a {kind!r} one")
    if not isinstance(ckpt.get("model"), Mapping) or not isinstance(ckpt.get("model_config"), Mapping):
        raise ValueError(f"{path} is a cat-gym checkpoint without its model weights or model config")
    recorded = ckpt.get("weights_sha256")
    if recorded is not None and recorded != weights_digest(ckpt["model"]):
        raise ValueError(f"{path}: the weights do not match the digest recorded when it was written (changed or corrupted since)")
    return ckpt


def load_model(path: str | os.PathLike, kind: str, build) -> tuple[torch.nn.Module, dict[str, Any]]:
    """(model in eval mode, checkpoint dict) of a checkpoint of ``kind``: ``build(model_config)`` makes the
    model, which then takes the weights. ValueError for a file ``load_checkpoint`` refuses or weights that do
    not fit their model config."""
    ckpt = load_checkpoint(path, kind=kind)
    try:
        model = build(ckpt["model_config"])
        model.load_state_dict(ckpt["model"])
    except (TypeError, ValueError, KeyError, RuntimeError) as exc:
        raise ValueError(f"{path}: its {kind} weights do not fit its model config ({type(exc).__name__}: {str(exc)[:300]})") from exc
    model.eval()
    return model, ckpt


def data_hash(paths: Sequence[str | os.PathLike], ticks: Sequence[int] | None = None) -> str:
    """A short SHA-256 identity of a set of scene logs: each file's name, size and tick count.

    Not a hash of the bytes (that would read gigabytes at every start): a log is
    written once, atomically, so name, size and ticks identify it."""
    digest = hashlib.sha256()
    counts = list(ticks) if ticks is not None else [None] * len(paths)
    for path, n in sorted(zip((Path(p) for p in paths), counts), key=lambda item: item[0].name):
        digest.update(f"{path.name}\t{path.stat().st_size}\t{n}\n".encode())
    return digest.hexdigest()[:16]


class EpochSampler(Sampler[int]):
    """Indices of one epoch: a fresh random order (or random subset) drawn from ``(seed, epoch)``.

    ``num_samples`` None takes every index once per epoch (a permutation); a number
    draws that many without replacement when the dataset is large enough (with
    replacement otherwise), so an epoch has a fixed cost whatever the data size.
    Call ``set_epoch`` before iterating; a resumed run draws the same epochs again.
    With ``tag_epoch`` it yields ``(epoch, index)`` pairs, so that a dataset can draw its
    augmentations from (seed, epoch, index) whatever process renders the sample
    (``cat_gym.data.dataset.PoseAugmented``).
    """

    def __init__(self, size: int, num_samples: int | None = None, seed: int = 0, chunk: int = 1, group: int = 32, tag_epoch: bool = False):
        if size < 1:
            raise ValueError("the dataset is empty: no sample to draw")
        if num_samples is not None and (isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1):
            raise ValueError(f"samples per epoch must be None or a positive integer, got {num_samples!r}")
        for name, value in (("chunk", chunk), ("group", group)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        self.size, self.num_samples, self.seed, self.epoch = int(size), num_samples, int(seed), 0
        self.chunk, self.group = int(chunk), int(group)
        self.tag_epoch = bool(tag_epoch)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return self.size if self.num_samples is None else self.num_samples

    def __iter__(self) -> Iterator[int] | Iterator[tuple[int, int]]:
        rng = np.random.default_rng([self.seed, self.epoch])
        if self.chunk > 1:
            order = self._chunked(rng)
        elif self.num_samples is None:
            order = rng.permutation(self.size)
        else:
            order = rng.choice(self.size, size=self.num_samples, replace=self.num_samples > self.size)
        if self.tag_epoch:
            return ((self.epoch, i) for i in order.tolist())
        return iter(order.tolist())

    def _chunked(self, rng: np.random.Generator) -> np.ndarray:
        """Random blocks of ``chunk`` consecutive indices, interleaved ``group`` blocks at a
        time: block 1 tick 1, block 2 tick 1, ..., block 1 tick 2, ... A scene log is read
        nearly in order within each block (its snapshots cached), which is many times faster
        than a fresh random tick per sample, while a batch still mixes ``group`` places."""
        c = self.chunk
        blocks = -(-self.size // c)
        want = len(self)
        out, got = [], 0
        while got < want:  # every block once in random order, then again (more samples than ticks)
            starts = rng.permutation(blocks) * c
            for g in range(0, len(starts), self.group):
                idx = (starts[g : g + self.group][None, :] + np.arange(c)[:, None]).reshape(-1)  # (chunk, group): tick-major
                idx = idx[idx < self.size]
                out.append(idx)
                got += len(idx)
                if got >= want:
                    break
        return np.concatenate(out)[:want]


def evenly_spaced(size: int, count: int | None, chunk: int = 1) -> list[int]:
    """``count`` indices spread evenly over ``range(size)`` (all of them when ``count`` is None or larger),
    in runs of ``chunk`` consecutive ones (cheap to read from scene logs)."""
    if count is None or count >= size:
        return list(range(size))
    chunk = max(1, min(int(chunk), count))
    starts = np.linspace(0, size - chunk, num=max(1, count // chunk)).round().astype(np.int64)
    idx = (starts[:, None] + np.arange(chunk)[None, :]).reshape(-1)
    return sorted(set(idx.tolist()))[:count]


def config_differences(saved: Mapping[str, Any], current: Mapping[str, Any], defaults: Mapping[str, Any] | None = None) -> list[str]:
    """``key: saved -> current`` for each key whose value differs (lists and tuples compare equal). A key that ``saved``
    lacks and whose current value is its entry in ``defaults`` is no difference: a setting added since, at its default."""

    def plain(value: Any) -> Any:
        return json.loads(json.dumps(value))

    defaults = defaults or {}
    out = []
    for key in sorted(set(saved) | set(current)):
        if key not in saved and key in defaults and plain(current.get(key)) == plain(defaults[key]):
            continue
        if plain(saved.get(key)) != plain(current.get(key)):
            out.append(f"{key}: {saved.get(key)!r} -> {current.get(key)!r}")
    return out


def field_defaults(config: Any) -> dict[str, Any]:
    """The default of each field of a dataclass instance (``config_differences``' ``defaults``); {} for anything else."""
    if not dataclasses.is_dataclass(config):
        return {}
    return {f.name: f.default for f in dataclasses.fields(config) if f.default is not dataclasses.MISSING}


def summary_writer(log_dir: str | os.PathLike, purge_step: int | None = None):
    """A TensorBoard ``SummaryWriter`` on ``log_dir`` (``tensorboard --logdir <out>``).

    ``purge_step``: a resumed run drops the points its killed predecessor logged from
    this step on (after the last checkpoint), so curves do not fold back."""
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(log_dir), purge_step=purge_step)
