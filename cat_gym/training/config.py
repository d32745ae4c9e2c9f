"""Training configs as command lines: flags generated from a config dataclass, and back.

Each learned agent's training config is a dataclass whose fields carry a docstring
(the string literal right below the field, as in CleanRL's argument dataclasses).
``add_config_flags`` turns every field into a ``--field-name`` flag whose help is that
docstring, ``config_from_args`` builds the config from parsed arguments (flags not
given keep the dataclass default), and ``command_line`` writes the flags of the fields
that differ from a reference config, so a recorded command parses back to the same
settings. The command line depends on this module and the trainers, never the reverse.

``TrainConfig`` holds the settings every trainer shares (this module imports nothing
heavy, so the command line builds its flags without loading torch).

Field types understood: ``str``, ``int``, ``float``, ``bool`` (``--name`` / ``--no-name``),
their ``X | None`` forms (``None`` is written as an absent flag), and
``dict | None`` (a JSON object).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import json
import shlex
import textwrap
import typing
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any, ClassVar


def flag_name(field: str) -> str:
    """``bev_channels`` -> ``--bev-channels``."""
    return "--" + field.replace("_", "-")


@lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of dataclass ``cls`` and of its bases (the string literal right below the field)."""
    docs: dict[str, str] = {}
    names = {f.name for f in dataclasses.fields(cls)}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):  # no source (a frozen app): flags without help
            continue
        body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
        for node, after in zip(body, body[1:] + [None]):
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id in names and isinstance(after, ast.Expr) \
                    and isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                docs[node.target.id] = " ".join(after.value.value.split())
    return docs


def _kind(cls: type, field: dataclasses.Field) -> str:
    """``str``, ``int``, ``float``, ``bool`` or ``dict`` of a field's (possibly optional) type."""
    hints = typing.get_type_hints(cls)
    hint = hints[field.name]
    args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
    base = typing.get_origin(args[0]) or args[0]
    if base in (str, int, float, bool, dict):
        return base.__name__
    raise TypeError(f"{cls.__name__}.{field.name}: a flag of type {hint} is not supported")


def _parse_json_object(text: str) -> dict:
    value = json.loads(text)
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return value


def add_config_flags(parser: argparse.ArgumentParser, cls: type, skip: Iterable[str] = ()) -> None:
    """A flag for every field of dataclass ``cls`` (but ``skip``), its help the field's docstring.

    Flags default to None (not given), so ``config_from_args`` keeps the dataclass's own
    default for them; a ``bool`` field is ``--name`` / ``--no-name``."""
    docs = field_docs(cls)
    skip = set(skip)
    for field in dataclasses.fields(cls):
        if field.name in skip or not field.init:
            continue
        kind = _kind(cls, field)
        default = field.default if field.default is not dataclasses.MISSING else None
        help_text = docs.get(field.name, "")
        if kind == "bool":
            parser.add_argument(flag_name(field.name), dest=field.name, action=argparse.BooleanOptionalAction, default=None,
                                help=help_text.replace("%", "%%"))
            continue
        converter = {"str": str, "int": int, "float": float, "dict": _parse_json_object}[kind]
        suffix = "" if default is None else f" (default {default})"
        parser.add_argument(flag_name(field.name), dest=field.name, type=converter, default=None, help=(help_text + suffix).replace("%", "%%"))


def config_from_args(cls: type, args: argparse.Namespace, **fixed: Any):
    """An instance of dataclass ``cls`` from parsed arguments: every flag given sets its field."""
    values = {f.name: getattr(args, f.name) for f in dataclasses.fields(cls) if getattr(args, f.name, None) is not None}
    values.update(fixed)
    return cls(**values)


def command_line(prefix: str, cfg: Any, reference: Any, always: Iterable[str] = ()) -> str:
    """``prefix`` and a flag for each field of ``cfg`` in ``always`` or differing from ``reference``.

    A field whose value is None is left out (None is the absent flag)."""
    parts = [prefix]
    always = list(always)
    for name in always + [f.name for f in dataclasses.fields(cfg) if f.name not in always]:
        value = getattr(cfg, name)
        if value is None or (name not in always and value == getattr(reference, name)):
            continue
        if isinstance(value, bool):
            parts.append(flag_name(name) if value else "--no-" + flag_name(name)[2:])
            continue
        text = json.dumps(value) if isinstance(value, dict) else str(value)
        parts.append(f"{flag_name(name)} {shlex.quote(text)}")
    return " ".join(parts)


def preset_reference(cls: type, preset: str, **fields: Any) -> Any:
    """The resolved ``cls(preset=preset, **fields)`` a recorded command is written against: the preset's own precision,
    whatever this CPU would take for it (``TrainConfig.resolved``), so that a command means the same on another machine."""
    pinned = {k: v for k, v in cls.SCHEDULE_PRESETS.get(preset, {}).items() if k == "precision"}
    return cls(preset=preset, **pinned, **fields).resolved()


def train_command_line(kind: str, cfg: Any, always: Iterable[str] = ("data", "preset", "out", "val_data")) -> str:
    """The ``cat-gym train KIND`` command line of a resolved config: the ``always`` flags and a flag for every other
    setting that differs from the defaults of ``cfg``'s class at its preset (``preset_reference``)."""
    reference = preset_reference(type(cfg), cfg.preset)
    return command_line(f"cat-gym train {kind}", dataclasses.replace(cfg, fresh=False), reference, always=always)


TRAINERS = {"teacher": ("cat_gym.training.teacher", "TeacherTrainConfig", "train_teacher", "cat_gym.training.teacher:TeacherTask"),
            "student": ("cat_gym.training.student", "StudentTrainConfig", "train_student", "cat_gym.training.student:StudentTask"),
            "rl": ("baselines.rl_expert.train", "RLTrainConfig", "train_rl", None),
            "tcp": ("baselines.tcp.train", "TcpTrainConfig", "train_tcp", "baselines.tcp.train:TcpTask"),
            "bc": ("baselines.bc.train", "BcTrainConfig", "train_bc", "baselines.bc.train:BcTask"),
            "lbc": ("baselines.lbc.train", "LbcTrainConfig", "train_lbc", "cat_gym.training.student:StudentTask")}
"""Each ``cat-gym train`` kind (DESIGN section 9): its module, config dataclass and train function, and the
``module:class`` of its task on ``Trainer`` (None: the RL expert, trained by SB3's PPO)."""


def trainer_parts(kind: str) -> tuple[type, Any, type | None]:
    """(config dataclass, train function, task class or None) of a ``cat-gym train`` kind; ValueError for another."""
    import importlib

    if kind not in TRAINERS:
        raise ValueError(f"unknown training kind {kind!r}; kinds: {', '.join(TRAINERS)}")
    module, config, train, task = TRAINERS[kind]
    module = importlib.import_module(module)
    task_cls = None
    if task is not None:
        task_module, task_name = task.split(":")
        task_cls = getattr(importlib.import_module(task_module), task_name)
    return getattr(module, config), getattr(module, train), task_cls


PRECISIONS = ("fp32", "bf16")


@functools.cache
def native_bf16() -> bool:
    """Whether this CPU has bfloat16 arithmetic (AVX512-BF16 or AMX); without it torch emulates bf16 autocast, about
    5 times slower than fp32 (README, Benchmarks). Asked once per process: every ``TrainConfig.resolved`` reads it."""
    import torch

    caps = getattr(torch.cpu, "get_capabilities", None)
    if caps is not None:
        found = caps()
        return bool(found.get("avx512_bf16") or found.get("amx_bf16"))
    return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())


def check_int(key: str, value: Any, minimum: int = 1) -> None:
    """ValueError naming ``key`` unless ``value`` is an integer (not a bool) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{key} must be " + ("a positive integer" if minimum == 1 else f"an integer >= {minimum}") + f", got {value!r}")


def check_number(key: str, value: Any, above: float | None = None, at_least: float | None = None, at_most: float | None = None) -> None:
    """ValueError naming ``key`` unless ``value`` is a real number (not a bool) ``> above``, ``>= at_least``, ``<= at_most``."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and (above is None or value > above) \
        and (at_least is None or value >= at_least) and (at_most is None or value <= at_most)
    if not ok:
        bounds = [f"> {above}"] * (above is not None) + [f">= {at_least}"] * (at_least is not None) + [f"<= {at_most}"] * (at_most is not None)
        raise ValueError(f"{key} must be a number {' and '.join(bounds)}, got {value!r}")


class PresetConfig:
    """What every training config shares, whatever its trainer (the one trainer's ``TrainConfig``,
    SB3's ``RLTrainConfig``): fields left None take ``SCHEDULE_PRESETS[preset]`` (``resolved``, which
    also runs the config's ``check``), and a resumed run must share every field but ``RUN_ONLY``
    (``identity``). Subclasses are dataclasses with a ``preset`` field."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}
    RUN_ONLY: ClassVar[tuple[str, ...]] = ()

    def resolved(self):
        """A copy with every None taken from the preset, checked (ValueError names the field)."""
        if self.preset not in self.SCHEDULE_PRESETS:
            raise ValueError(f"preset={self.preset!r} is invalid: expected one of {tuple(self.SCHEDULE_PRESETS)}")
        values = asdict(self)
        for key, value in self.SCHEDULE_PRESETS[self.preset].items():
            if values.get(key) is None:
                values[key] = value
        cfg = dataclasses.replace(self, **values)
        cfg.check()
        return cfg

    def check(self) -> None:
        """Raise ValueError naming the first invalid setting (called on a resolved config)."""

    def identity(self) -> dict[str, Any]:
        """What a resumed run must share with the run in ``out``: every field but ``RUN_ONLY``."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in self.RUN_ONLY}

    def matches(self, previous: dict[str, Any] | None) -> bool:
        """Whether a run whose recorded identity is ``previous`` may be resumed with this config: the
        same identity, except that a field added since (absent from ``previous``) must hold its default."""
        if previous is None:
            return False
        current = json.loads(json.dumps(self.identity()))
        defaults = {f.name: f.default for f in dataclasses.fields(self) if f.default is not dataclasses.MISSING}
        added = [k for k in current if k not in previous]
        if any(k not in defaults or current[k] != json.loads(json.dumps(defaults[k])) for k in added):
            return False
        return {k: v for k, v in current.items() if k not in added} == previous


@dataclass
class TrainConfig(PresetConfig):
    """Settings every trainer shares; None takes the value of the agent's ``SCHEDULE_PRESETS[preset]``."""

    data: str = "data/train"
    """Folder (or file) of scene logs to train on; several separated by commas (data/train,data/dagger1)."""
    out: str = "runs/train"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    preset: str = "cpu"
    """Size preset of the model and schedule: paper or cpu."""
    val_data: str | None = None
    """Separate validation logs; None: hold out val_fraction of the routes of data."""
    val_fraction: float = 0.1
    """Share of the routes of data held out for validation (without val_data)."""
    epochs: int | None = None
    """Epochs (None: the preset's)."""
    batch_size: int | None = None
    """Samples per optimiser step (None: the preset's)."""
    lr: float | None = None
    """Adam's learning rate at the start (None: the preset's)."""
    lr_step_epochs: int | None = None
    """The learning rate is multiplied by lr_gamma every this many epochs (None: the preset's)."""
    lr_gamma: float = 0.5
    """Factor the learning rate is multiplied by every lr_step_epochs epochs."""
    samples_per_epoch: int | None = None
    """Random samples per epoch (None: the preset's; 0: every training sample once)."""
    val_samples: int | None = None
    """Validation samples, evenly spaced over the validation logs (None: the preset's; 0: all)."""
    workers: int | None = None
    """DataLoader worker processes rendering observations (None: the preset's; 0: in this process)."""
    threads: int | None = None
    """Torch threads of the training process (None: the preset's; 0: torch's default)."""
    precision: str | None = None
    """Arithmetic of the forward pass: fp32, or bf16 (CPU autocast: matrix products and convolutions in bfloat16; the
    losses in fp32). None: the preset's, except that a preset's bf16 becomes fp32 on a CPU without native bf16."""
    seed: int = 0
    """Seed of the model's initialisation, the split, the sampling and the augmentations."""
    init: str | None = None
    """Start from the weights of this checkpoint (best.pt or last.pt of a run of the same kind and model settings; the
    optimiser and schedule start fresh): fine-tuning, such as a DAgger iteration on aggregated logs. None: a new model."""
    log_every: int = 20
    """Optimiser steps between TensorBoard points."""
    fresh: bool = False
    """Start over even if out holds a run (its checkpoints are overwritten)."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}
    """Per size preset, the values of the fields left None (each agent's config sets its own)."""
    RUN_ONLY: ClassVar[tuple[str, ...]] = ("data", "out", "val_data", "epochs", "workers", "threads", "log_every", "fresh")
    """Fields a resumed run may change: where things are, how long, how fast (data identity is checked by its hash)."""

    def resolved(self):
        """``PresetConfig.resolved``, with a preset's bf16 (precision left None) taken as fp32 where ``native_bf16`` is
        false: emulated bf16 would train about 5 times slower there."""
        cfg = super().resolved()
        if self.precision is None and cfg.precision == "bf16" and not native_bf16():
            cfg = dataclasses.replace(cfg, precision="fp32")
        return cfg

    def check(self) -> None:
        """Raise ValueError naming the first invalid setting (called on a resolved config)."""
        for key in ("epochs", "batch_size", "lr_step_epochs", "log_every"):
            check_int(key, getattr(self, key))
        for key in ("workers", "threads"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{key} must be an integer >= 0, got {value!r}")
        for key in ("samples_per_epoch", "val_samples"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{key} must be an integer >= 0 (0: all), got {value!r}")
        if isinstance(self.lr, bool) or not isinstance(self.lr, (int, float)) or not self.lr > 0:
            raise ValueError(f"lr must be a number > 0, got {self.lr!r}")
        if isinstance(self.lr_gamma, bool) or not isinstance(self.lr_gamma, (int, float)) or not 0.0 < self.lr_gamma <= 1.0:
            raise ValueError(f"lr_gamma must be in (0, 1], got {self.lr_gamma!r}")
        if not isinstance(self.val_fraction, (int, float)) or not 0.0 <= self.val_fraction < 1.0:
            raise ValueError(f"val_fraction must be in [0, 1), got {self.val_fraction!r}")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision={self.precision!r} is invalid: expected one of {PRECISIONS}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
