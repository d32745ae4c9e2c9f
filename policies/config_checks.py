"""Checks the model configs share (the teacher's, the student's, the TCP-like model's): one message per mistake."""

from __future__ import annotations

from dataclasses import fields
from typing import Any


def check_positive_ints(cfg: Any, names: tuple[str, ...]) -> None:
    """ValueError naming the first field of ``names`` on ``cfg`` that is not a positive integer (a bool is not one)."""
    for name in names:
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}={value!r} is invalid: expected a positive integer")


def check_crop_top(crop_top: Any, height: int) -> None:
    """ValueError unless ``crop_top`` (rows cut from the top of each image) is an integer in [0, height)."""
    if isinstance(crop_top, bool) or not isinstance(crop_top, int) or not 0 <= crop_top < height:
        raise ValueError(f"crop_top={crop_top!r} is invalid: expected an integer in [0, {height})")


def check_known_fields(cls: type, values: dict[str, Any], what: str, where: str = "") -> None:
    """ValueError naming the keys of ``values`` that are not fields of dataclass ``cls`` (``what``: the model, as
    ``teacher``; ``where``: where they came from, as `` in the checkpoint``)."""
    valid = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - valid)
    if unknown:
        raise ValueError(f"unknown {what} setting(s) {', '.join(unknown)}{where}; valid: {', '.join(sorted(valid))}")
