"""TCP's test-time fusion of its two branches (REFERENCE.md, "TCP")."""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np

HISTORY = 20
"""Steers remembered."""
TURNING_COUNT = 10
"""More than this many of them above ``TURNING_STEER`` in magnitude: the car is turning."""
TURNING_STEER = 0.1
CONTROL_SHARE_TURNING, CONTROL_SHARE_STRAIGHT = 0.7, 0.3
"""The control branch's share of the fused action when turning and otherwise (the trajectory branch has the rest)."""


def is_turning(steers: Iterable[float]) -> bool:
    """Whether more than ``TURNING_COUNT`` of the last ``HISTORY`` steers exceed ``TURNING_STEER`` in magnitude."""
    recent = list(steers)[-HISTORY:]
    return sum(abs(s) > TURNING_STEER for s in recent) > TURNING_COUNT


def fuse(control_action: np.ndarray, trajectory_action: np.ndarray, turning: bool) -> np.ndarray:
    """The fused ``[steer, acceleration]``: 0.7 control + 0.3 trajectory when turning, else 0.3 control + 0.7 trajectory."""
    share = CONTROL_SHARE_TURNING if turning else CONTROL_SHARE_STRAIGHT
    return (share * np.asarray(control_action, np.float64) + (1.0 - share) * np.asarray(trajectory_action, np.float64)).astype(np.float32)


class Fusion:
    """The rule with its steer history: ``__call__(control_action, trajectory_action)`` fuses and remembers the fused steer."""

    def __init__(self):
        self.steers: deque[float] = deque(maxlen=HISTORY)

    def reset(self) -> None:
        self.steers.clear()

    def __call__(self, control_action: np.ndarray, trajectory_action: np.ndarray) -> np.ndarray:
        action = fuse(control_action, trajectory_action, is_turning(self.steers))
        self.steers.append(float(action[0]))
        return action
