"""The CaT student as the benchmark agent ``cat``: three cameras in, waypoints of the observed
command's branch, ``[steer, acceleration]`` from the shared ``WaypointController``.

It adds to its model only what every learned agent may (DESIGN section 5): the shared
controller with its speed cap and creep rule, and the model's own brake classifier;
nothing privileged. It drives ``CatUrban-Student-v0`` at the camera size and rig of its
checkpoint, several routes in lockstep with one forward pass (``act_batch``, as the
teacher agent). Each ablation row is a checkpoint of it (``--checkpoint``).
"""

from __future__ import annotations

import os
from pathlib import Path

from policies.teacher_agent import TeacherAgent

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent.parent / "checkpoints" / "cat_cpu.pt"
"""The CaT student shipped with the project (``cat-gym train student --preset cpu``, its ``best.pt``)."""


def load_student(path: str | os.PathLike, kind: str = "student"):
    """(model in eval mode, checkpoint dict) from a checkpoint of the student's model (``kind``: ``student``, or a
    baseline trained on it: ``lbc``, ``bc``), read with ``weights_only=True``; ValueError for a file ``load_checkpoint``
    refuses (another kind among them) or weights that do not fit their model config."""
    from cat_gym.training.common import load_model
    from policies.student.model import Student, StudentConfig

    return load_model(path, kind, lambda config: Student(StudentConfig.from_dict(config)))


class StudentAgent(TeacherAgent):
    """The CaT student's model alone (agent ``cat``); the arguments are ``TeacherAgent``'s, ``checkpoint`` a
    student's ``best.pt`` (None: ``SHIPPED_CHECKPOINT``)."""

    name = "cat"
    observation = "student"
    input_keys = ("rgb_left", "rgb_front", "rgb_right")
    shipped_checkpoint = SHIPPED_CHECKPOINT
    train_hint = "cat-gym train student --data data/train --val-data data/val --preset cpu --out runs/cat"

    @staticmethod
    def load_model(path: str | os.PathLike):
        return load_student(path)
