"""``cat-gym train tcp``: the TCP-like model on the one trainer.

Data: the teacher's scene-log sampling (``SceneLogTrainConfig``) rendered as the front camera
of ``TcpConfig``'s wide rig (with ``rl_expert``, also as that RL expert's BEV), with ``pose_fraction`` 0 by default (a displaced pose would need
the expert's actions from that pose, which the logs do not hold: its waypoints lead back,
its actions would not) and ``speed_dropout`` 0 (the speed is the speed head's label); only
expert drives (a log driven by another agent holds that agent's actions). Loss:
``baselines.tcp.losses.tcp_loss``; with ``rl_expert`` (a ``cat-gym train rl`` zip) also TCP's
feature and value losses: the model's ``rl_latent`` and ``rl_value`` heads against the frozen RL
expert's latent (its features extractor) and value (its critic) on its BEV and its state (the
speed and the logged action of the tick before).
Validation: the loss terms, ADE / FDE of the 4 waypoints against the logged ones, and the L1 of
the action now.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from cat_gym.training.config import check_number, train_command_line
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
    rl_expert: str | None = None
    """A `cat-gym train rl` zip whose latent the joint feature learns to predict (TCP's feature loss), from the RL expert's
    BEV rendered from the logs; None: no feature loss."""
    feature_weight: float = 0.05
    """Weight of the feature loss (TCP: 0.05)."""
    value_weight: float = 0.001
    """Weight of the value loss to the RL expert's value (TCP: 0.001)."""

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
        check_number("feature_weight", self.feature_weight, above=0.0)
        check_number("value_weight", self.value_weight, above=0.0)
        if self.rl_expert is not None and not Path(self.rl_expert).is_file():
            raise ValueError(f"rl_expert: no RL expert zip at {self.rl_expert} (make one with `cat-gym train rl`)")
        if "rl_latent_dim" in (self.model or {}):
            raise ValueError("rl_latent_dim is the RL expert's latent width: give --rl-expert instead")
        model_config(self)


def model_config(cfg: TcpTrainConfig, rl_latent_dim: int = 0):
    from baselines.tcp.model import TcpConfig

    return TcpConfig.from_preset(cfg.preset, **(cfg.model or {}), rl_latent_dim=rl_latent_dim)


class TcpTask(TeacherTask):
    """``TeacherTask``'s data with the TCP-like model and loss; it refuses logs whose actions are not all the expert's."""

    kind = KIND

    def __init__(self, cfg: TcpTrainConfig):
        cfg = cfg.resolved()  # (its checks first: a missing zip is a ValueError)
        self.rl_policy, self.rl_features, self.rl_env_settings, self.rl_sha256 = None, None, None, None
        if cfg.rl_expert is not None:
            from baselines.rl_expert.agent import load_rl_expert
            from cat_gym.benchmark.evaluate import file_sha256

            rl_model, meta = load_rl_expert(cfg.rl_expert)
            self.rl_policy = rl_model.policy.eval().requires_grad_(False)
            self.rl_features = self.rl_policy.features_extractor
            self.rl_env_settings, self.rl_sha256 = dict(meta["env_settings"]), file_sha256(cfg.rl_expert)
        super().__init__(cfg)
        self.loss_names = ("total", "waypoint", "control", "speed") + (("feature", "value") if self.rl_policy is not None else ())

    def build_model_config(self, cfg):
        return model_config(cfg, self.rl_features.features_dim if self.rl_features is not None else 0)

    def dataset_settings(self) -> dict[str, Any]:
        """The front camera, and with an RL expert its BEV (``observation="both"``)."""
        settings = self.model_cfg.dataset_settings()
        if self.rl_env_settings is not None:
            settings.update(observation="both", **self.rl_env_settings)
        return settings

    def rl_targets(self, batch) -> tuple[Any, Any]:
        """The frozen RL expert's latent (B, D) and value (B,) of each sample ((None, None) without one)."""
        if self.rl_policy is None:
            return None, None
        import torch

        from baselines.rl_expert.config import SPEED_SCALE_MPS

        state = torch.cat([batch["speed"].reshape(-1, 1).float() / SPEED_SCALE_MPS, batch["previous_action"].float()], 1)
        obs = {"bev": batch["bev"], "state": state}
        policy = self.rl_policy
        with torch.no_grad(), torch.autocast("cpu", enabled=False):  # the targets in fp32 under a bf16 run
            latent = self.rl_features(obs)
            # the critic on the same latent (SB3's predict_values would run the features extractor again)
            critic_input = latent if policy.share_features_extractor else policy.vf_features_extractor(obs)
            value = policy.value_net(policy.mlp_extractor.forward_critic(critic_input))
            return latent.float(), value.reshape(-1).float()

    def _loss(self, out, batch):
        from baselines.tcp.losses import tcp_loss

        latent, value = self.rl_targets(batch)
        return tcp_loss(out, batch, latent, self.cfg.feature_weight, value, self.cfg.value_weight)

    def datasets(self):
        train, val, data = super().datasets()
        for dataset in self._sets:
            for k in range(len(dataset.ticks_per_log)):
                log = dataset.log(k)
                if log.has_plan:
                    raise ValueError(f"{log.path} was driven by another agent with the expert as labeller: its actions are not the "
                                     "expert's, which the control branch learns; train tcp on expert drives (cat-gym collect)")
            dataset.close()  # forked workers should not inherit open files
        if self.rl_features is not None:
            from cat_gym.files import shown_path

            data.update(rl_expert=shown_path(self.cfg.rl_expert), rl_expert_sha256=self.rl_sha256)
        return train, val, data

    def build_model(self):
        from baselines.tcp.model import Tcp

        return Tcp(self.model_cfg)

    def forward(self, model, batch) -> dict[str, Any]:
        return model(batch["rgb_front"], batch["speed"], batch["goal"], batch["command"])

    def loss(self, model, batch, epoch: float):
        return self._loss(self.forward(model, batch), batch)

    def validation_sums(self, model, batch) -> tuple[dict[str, float], int]:
        from baselines.tcp.losses import tcp_waypoints
        from baselines.tcp.model import action_mean
        from cat_gym.benchmark.open_loop import displacement_errors

        out = self.forward(model, batch)
        losses = self._loss(out, batch)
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
