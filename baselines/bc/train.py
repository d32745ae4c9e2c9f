"""``cat-gym train bc``: behaviour cloning from the three cameras on the one trainer.

The loss is the teacher's (``policies.losses.teacher_bc_loss``: L1 of the recorded command's branch,
first pass and refinements, against the expert's waypoints; the command BCE; the brake classifier's
BCE against the expert's target speed) and the data the teacher's sampling and augmentations; the
model is the CaT student's (``policies.student.model.Student``) with the widths of the ``cpu``/``paper``
teacher's planner. By default without the IPM alignment (``--no-alignment`` is the default: each level's
image features pooled onto the BEV grids), as CILRS has no BEV; ``--alignment`` gives the
aligned model, trained on the labels alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from cat_gym.training.config import train_command_line
from cat_gym.training.student import StudentTrainConfig
from cat_gym.training.teacher import SceneLogTrainConfig, TeacherTask

KIND = "bc"


@dataclass
class BcTrainConfig(SceneLogTrainConfig):
    """Settings of ``cat-gym train bc`` (the shared ones: ``SceneLogTrainConfig``, ``TrainConfig``)."""

    out: str = "runs/bc"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    alignment: bool = False
    """The student's IPM alignment (False: image features pooled onto the BEV grids, CILRS-like)."""
    model: dict | None = None
    """Fields of policies.student.model.StudentConfig to change from the preset's, as JSON (e.g. {"points": 2})."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = StudentTrainConfig.SCHEDULE_PRESETS
    """The student's schedules (the same model and images)."""

    def check(self) -> None:
        super().check()
        if type(self.alignment) is not bool:
            raise ValueError(f"alignment must be true or false, got {self.alignment!r}")
        if self.model is not None and not isinstance(self.model, dict):
            raise ValueError(f"model must be a dict of student settings, got {self.model!r}")
        model_config(self)  # unknown or invalid model settings


def model_config(cfg: BcTrainConfig):
    """The camera model of ``cfg``: the student of the ``full`` teacher's architecture at ``cfg.preset`` (no teacher weights)."""
    from policies.student.model import StudentConfig
    from policies.teacher import TeacherConfig

    teacher = TeacherConfig.from_preset(cfg.preset, "full")
    return StudentConfig.for_teacher(teacher, cfg.preset, alignment=cfg.alignment, **(cfg.model or {}))


class BcTask(TeacherTask):
    """``TeacherTask`` (data, loss, validation) with the camera model."""

    kind = KIND

    @staticmethod
    def build_model_config(cfg):
        return model_config(cfg)

    def build_model(self):
        from policies.student.model import Student

        return Student(self.model_cfg)

    def forward(self, model, batch) -> dict[str, Any]:
        """The camera model's outputs on a batch, tensors in fp32."""
        import torch

        out = model(batch["rgb_left"], batch["rgb_front"], batch["rgb_right"], batch["speed"], batch["goal"])
        return {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in out.items()}

    def command(self) -> str:
        return train_command_line(KIND, self.cfg)


def train_bc(cfg: BcTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the behaviour-cloning baseline; returns the run summary (also ``<out>/summary.json``)."""
    from cat_gym.training.trainer import Trainer

    return Trainer(BcTask(cfg), progress=progress).fit()
