"""``cat-gym train tcp``: the TCP-like model on the one trainer.

Data: the teacher's scene-log sampling (``SceneLogTrainConfig``) rendered as the front camera
of ``TcpConfig``'s wide rig, with ``pose_fraction`` 0 by default (a displaced pose would need
the expert's actions from that pose, which the logs do not hold: its waypoints lead back,
its actions would not) and ``speed_dropout`` 0 (the speed is the speed head's label); only
expert drives (a log driven by another agent holds that agent's actions). Loss:
``baselines.tcp.losses.tcp_loss``. Validation: the loss terms, ADE / FDE of the 4 waypoints
against the logged ones, and the L1 of the action now.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from cat_gym.training.config import train_command_line
from cat_gym.training.student import StudentTrainConfig
from cat_gym.training.teacher import SceneLogTrainConfig, TeacherTask

KIND = "tcp"


@dataclass
class TcpTrainConfig(SceneLogTrainConfig):
    """Settings of ``cat-gym train tcp`` (the shared ones: ``SceneLogTrainConfig``, ``TrainConfig``)."""

    out: str = "runs/tcp"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    pose_fraction: float = 0.0
    """Share of the moving training samples seen from a displaced ego pose (0: none; the logs hold no expert actions for
    displaced poses, which the control branch learns)."""
    speed_dropout: float = 0.0
    """Share of the training samples whose speed input is hidden (0: none; the speed head learns the speed, and TCP
    feeds it)."""
    model: dict | None = None
    """Fields of baselines.tcp.model.TcpConfig to change from the preset's, as JSON (e.g. {"hidden_dim": 64})."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        # TCP: 60 epochs, Adam 1e-4 halved at epoch 30, batch 32
        "paper": {"epochs": 60, "batch_size": 32, "lr": 1e-4, "lr_step_epochs": 30, "samples_per_epoch": 0, "val_samples": 0,
                  "workers": 4, "threads": 0, "sample_chunk": 1, "precision": "fp32"},
        "cpu": {**StudentTrainConfig.SCHEDULE_PRESETS["cpu"]},
    }
    """Schedule per size preset (``cpu``: the student's)."""

    def check(self) -> None:
        super().check()
        if self.model is not None and not isinstance(self.model, dict):
            raise ValueError(f"model must be a dict of tcp settings, got {self.model!r}")
        model_config(self)


def model_config(cfg: TcpTrainConfig):
    from baselines.tcp.model import TcpConfig

    return TcpConfig.from_preset(cfg.preset, **(cfg.model or {}))


class TcpTask(TeacherTask):
    """``TeacherTask``'s data with the TCP-like model and loss; it refuses logs whose actions are not all the expert's."""

    kind = KIND

    def __init__(self, cfg: TcpTrainConfig):
        super().__init__(cfg)
        self.loss_names = ("total", "waypoint", "control", "speed")

    @staticmethod
    def build_model_config(cfg):
        return model_config(cfg)

    def datasets(self):
        train, val, data = super().datasets()
        for dataset in self._sets:
            for k in range(len(dataset.ticks_per_log)):
                log = dataset.log(k)
                if log.has_plan:
                    raise ValueError(f"{log.path} was driven by another agent with the expert as labeller: its actions are not the "
                                     "expert's, which the control branch learns; train tcp on expert drives (cat-gym collect)")
            dataset.close()  # forked workers should not inherit open files
        return train, val, data

    def build_model(self):
        from baselines.tcp.model import Tcp

        return Tcp(self.model_cfg)

    def forward(self, model, batch) -> dict[str, Any]:
        return model(batch["rgb_front"], batch["speed"], batch["goal"], batch["command"])

    def loss(self, model, batch, epoch: float):
        from baselines.tcp.losses import tcp_loss

        return tcp_loss(self.forward(model, batch), batch)

    def validation_sums(self, model, batch) -> tuple[dict[str, float], int]:
        from baselines.tcp.losses import tcp_loss, tcp_waypoints
        from baselines.tcp.model import action_mean
        from cat_gym.benchmark.open_loop import displacement_errors

        out = self.forward(model, batch)
        losses = tcp_loss(out, batch)
        n = int(batch["command"].shape[0])
        ade, fde = displacement_errors(out["waypoints"].float(), tcp_waypoints(batch["waypoints"], self.model_cfg.steps))
        action_l1 = (action_mean(out["beta"].float())[:, 0] - batch["action"]).abs().mean(1)
        values = {f"loss_{k}": float(v) * n for k, v in losses.items()}
        values.update(ade_m=float(ade.sum()), fde_m=float(fde.sum()), action_l1=float(action_l1.sum()))
        return values, n

    def finish_validation(self, metrics: dict[str, float]) -> dict[str, float]:
        return metrics

    def command(self) -> str:
        return train_command_line(KIND, self.cfg)


def train_tcp(cfg: TcpTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the TCP-like model; returns the run summary (also ``<out>/summary.json``)."""
    from cat_gym.training.trainer import Trainer

    return Trainer(TcpTask(cfg), progress=progress).fit()
