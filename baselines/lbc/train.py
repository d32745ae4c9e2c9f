"""``cat-gym train lbc``: the LBC-like student on the one trainer (``cat_gym.training.student``'s task).

LBC trains its camera student on the privileged agent's outputs for every command. Here that is the
CaT student's model and task with the row ``lbc``: the ``basic`` teacher (no safety hints, no
history), the L1 over the six branches' waypoints, the brake classifier on the teacher's brake
probability (an output too), and no feature distillation, coaching, segmentation or command loss.
Where LBC itself differs (a heatmap decoder in the image, then DAgger): see docs/design.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from cat_gym.training.student import StudentTrainConfig

KIND = "lbc"
LBC_ROWS: dict[str, dict[str, Any]] = {
    "lbc": {"teacher_bev": "basic", "coaching": "none", "feature_loss": "none", "seg_weight": 0.0, "command_weight": 0.0},
}
"""The one row of this baseline (its settings of ``StudentTrainConfig``)."""


@dataclass
class LbcTrainConfig(StudentTrainConfig):
    """Settings of ``cat-gym train lbc`` (those of ``cat-gym train student``, with the ``lbc`` row)."""

    out: str = "runs/lbc"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    teacher: str | None = None
    """The teacher checkpoint to distil, a basic-BEV teacher's best.pt (None: the shipped basic teacher)."""
    ablation: str = "lbc"
    """The row's settings (lbc: output-only distillation); the flags below that are left unset take its value."""

    KIND: ClassVar[str] = KIND
    ROWS: ClassVar[dict[str, dict[str, Any]]] = LBC_ROWS
    BRAKE_TARGET: ClassVar[str] = "teacher"


def train_lbc(cfg: LbcTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the LBC-like student; returns the run summary (also ``<out>/summary.json``)."""
    from cat_gym.training.student import train_student

    return train_student(cfg, progress=progress)
