"""The behaviour-cloning baseline as the benchmark agent ``bc``: the ``cat`` agent (three cameras, the
shared controller and rules, its brake classifier) on a ``bc`` checkpoint."""

from __future__ import annotations

import os
from pathlib import Path

from policies.student.agent import StudentAgent, load_student

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "policies" / "checkpoints" / "bc_cpu.pt"
"""The behaviour-cloning baseline shipped with the project (``cat-gym train bc --preset cpu``, its ``best.pt``)."""


def load_bc(path: str | os.PathLike):
    """(model in eval mode, checkpoint dict) from a ``bc`` checkpoint, read with ``weights_only=True``."""
    return load_student(path, "bc")


class BcAgent(StudentAgent):
    """The behaviour-cloning model alone (agent ``bc``); ``checkpoint`` a ``bc`` run's ``best.pt`` (None: ``SHIPPED_CHECKPOINT``)."""

    name = "bc"
    shipped_checkpoint = SHIPPED_CHECKPOINT
    train_hint = "cat-gym train bc --data data/train --val-data data/val --preset cpu --out runs/bc"

    @staticmethod
    def load_model(path: str | os.PathLike):
        return load_bc(path)
