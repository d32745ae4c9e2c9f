"""The LBC-like student as the benchmark agent ``lbc``: the ``cat`` agent (three cameras, the shared
controller and rules, its brake classifier) on an ``lbc`` checkpoint."""

from __future__ import annotations

import os
from pathlib import Path

from policies.student.agent import StudentAgent, load_student

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "policies" / "checkpoints" / "lbc_cpu.pt"
"""The LBC-like student shipped with the project (``cat-gym train lbc --preset cpu``, its ``best.pt``)."""


def load_lbc(path: str | os.PathLike):
    """(model in eval mode, checkpoint dict) from a ``lbc`` checkpoint, read with ``weights_only=True``."""
    return load_student(path, "lbc")


class LbcAgent(StudentAgent):
    """The LBC-like student's model alone (agent ``lbc``); ``checkpoint`` an ``lbc`` run's ``best.pt`` (None:
    ``SHIPPED_CHECKPOINT``)."""

    name = "lbc"
    shipped_checkpoint = SHIPPED_CHECKPOINT
    train_hint = "cat-gym train lbc --data data/train --val-data data/val --preset cpu --out runs/lbc"

    @staticmethod
    def load_model(path: str | os.PathLike):
        return load_lbc(path)
