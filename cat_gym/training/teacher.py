"""``cat-gym train teacher``: behaviour cloning of the expert's waypoints by the privileged teacher.

The teacher's config and task on the one trainer (``cat_gym.training.trainer``):

* Data: scene logs rendered on the fly (``SceneLogDataset``, ``observation="teacher"``
  at the model's BEV size and channel set, the training logs held in memory), only
  ticks whose 2.5 s future is logged. Train and validation logs are split by route
  (``split_by_route``), or the validation logs come from their own folder
  (``val_data``). The training ticks: the standing-and-staying ones thinned
  (``keep_stationary``), turns repeated (``turn_repeat``), a share seen from a
  displaced pose (``pose_*``) or with the speed hidden (``speed_dropout``):
  ``PoseAugmented``.
* Loss: ``policies.losses.teacher_bc_loss`` (L1 on the recorded command's branch,
  first pass and every refinement, + 0.1 x command BCE, + 0.5 x the brake
  classifier's BCE against the expert's ``target_speed`` label).
* Validation: the loss terms, ADE / FDE of the recorded branch (``best.pt`` has the
  lowest ADE), command accuracy, the brake classifier's accuracy, precision and recall.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from cat_gym.training.config import TrainConfig, train_command_line

if TYPE_CHECKING:  # torch and the data pipeline load when a run starts, not when the command line builds its flags
    import torch

    from cat_gym.data.dataset import SceneLogDataset

KIND = "teacher"


@dataclass
class SceneLogTrainConfig(TrainConfig):
    """Settings of a trainer that learns from expert scene logs (the teacher, the student): which ticks it draws and how
    it augments them (the shared ones: ``TrainConfig``)."""

    sample_chunk: int | None = None
    """Samples are drawn in random blocks of this many consecutive ticks, 32 blocks interleaved (None: the preset's)."""
    keep_stationary: float = 0.3
    """Share of the training ticks where the expert stands and stays (waits at lights and in queues, labels all zero) kept
    for training: kept whole they teach that a standing car stays standing (the inertia problem, Codevilla et al. 2019).
    Validation keeps every tick."""
    turn_repeat: int = 3
    """Each training tick whose logged future bends more than turn_lateral_m sideways is seen this many times as often
    (1: as often as any other)."""
    turn_lateral_m: float = 2.0
    """A tick is a turn when its position 2.5 s on lies more than this sideways of its heading."""
    dagger_repeat: int = 1
    """Each training tick of a log that another agent drove and the expert labelled (``cat-gym collect --label expert``,
    DAgger) is seen this many times as often (1: as often as any other)."""
    pose_fraction: float = 0.5
    """Share of the moving training samples seen from a displaced ego pose with labels that lead back to the logged path
    (0: off)."""
    pose_lateral_m: float = 2.5
    """Largest sideways displacement of those poses, metres (uniform in +-this)."""
    pose_yaw_deg: float = 15.0
    """Largest heading displacement of those poses, degrees (uniform in +-this)."""
    pose_lead_back: int = 4
    """The labels of a displaced pose are back on the logged path at this waypoint (4: 1 s on, the controller's aim point)."""
    speed_dropout: float = 0.5
    """Share of the training samples whose speed input reads 0, so that a speed of 0 says little and the BEV decides
    whether to go."""

    def check(self) -> None:
        super().check()
        from cat_gym.data.scene_log import WAYPOINT_COUNT

        if isinstance(self.pose_lead_back, bool) or not isinstance(self.pose_lead_back, int) or not 1 <= self.pose_lead_back <= WAYPOINT_COUNT:
            raise ValueError(f"pose_lead_back must be a waypoint number in 1..{WAYPOINT_COUNT}, got {self.pose_lead_back!r}")
        for key in ("sample_chunk", "turn_repeat", "dagger_repeat"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{key} must be a positive integer, got {value!r}")
        for key in ("keep_stationary", "pose_fraction", "speed_dropout"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{key} must be a number in [0, 1], got {value!r}")
        for key in ("pose_lateral_m", "pose_yaw_deg", "turn_lateral_m"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"{key} must be a number >= 0, got {value!r}")


@dataclass
class TeacherTrainConfig(SceneLogTrainConfig):
    """Settings of ``cat-gym train teacher`` (the shared ones: ``SceneLogTrainConfig``, ``TrainConfig``)."""

    out: str = "runs/teacher"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    bev_channels: str = "full"
    """BEV channel set, the privileged rows of CaT's Table 1: basic, history, forecast, full."""
    model: dict | None = None
    """Fields of policies.teacher.TeacherConfig to change from the preset's, as JSON (e.g. {"base_width": 8})."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        # CaT / LAV: 80 epochs over the whole data set, batch 512, Adam 3e-4 halved every 30 epochs
        "paper": {"epochs": 80, "batch_size": 512, "lr": 3e-4, "lr_step_epochs": 30, "samples_per_epoch": 0, "val_samples": 0,
                  "workers": 4, "threads": 0, "sample_chunk": 1, "precision": "fp32"},
        # 7 epochs of 100,000 random samples at batch 256 (700,000 samples, about the logged ticks of data/train once):
        # about 290 samples/s on 2 cores (1 training thread in bf16, 1 rendering worker), 45 minutes
        "cpu": {"epochs": 7, "batch_size": 256, "lr": 1e-3, "lr_step_epochs": 3, "samples_per_epoch": 100_000, "val_samples": 5_000,
                "workers": 1, "threads": 1, "sample_chunk": 4, "precision": "bf16"},
    }
    """Schedule per size preset (the model's widths are ``policies.teacher.TEACHER_PRESETS``)."""

    def check(self) -> None:
        super().check()
        from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS

        if self.bev_channels not in BEV_CHANNEL_PRESETS:
            raise ValueError(f"bev_channels={self.bev_channels!r} is invalid: expected one of {tuple(BEV_CHANNEL_PRESETS)}")
        if self.model is not None and not isinstance(self.model, dict):
            raise ValueError(f"model must be a dict of teacher settings, got {self.model!r}")
        model_config(self)  # unknown or invalid model settings


def train_command(cfg: TeacherTrainConfig) -> str:
    """The ``cat-gym train teacher`` command line of ``cfg``: its data, preset, channels and
    output, and a flag for every setting that differs from the preset's default."""
    return train_command_line(KIND, cfg.resolved(), always=("data", "preset", "bev_channels", "out", "val_data"))


def model_config(cfg: TeacherTrainConfig):
    from policies.teacher import TeacherConfig

    return TeacherConfig.from_preset(cfg.preset, cfg.bev_channels, **(cfg.model or {}))


def split_logs(cfg: TrainConfig) -> tuple[list[Path], list[Path]]:
    """(training, validation) scene-log files of a config's ``data`` and ``val_data`` / ``val_fraction``."""
    from cat_gym.data.dataset import log_paths, split_by_route

    if cfg.val_data is not None:
        return log_paths(cfg.data), log_paths(cfg.val_data)
    train, val = split_by_route(cfg.data, cfg.val_fraction, seed=cfg.seed)
    if not val:
        raise ValueError(f"{cfg.data} holds {len(train)} scene log(s): at least 2 are needed to hold one route out for validation "
                         "(or give --val-data)")
    return train, val


def thinned_indices(stationary: np.ndarray, keep_stationary: float, seed: int) -> np.ndarray:
    """Sample indices with only a random ``keep_stationary`` share of the standing-and-staying
    ticks (``stationary``, ``SceneLogDataset.stationary_mask``), in order."""
    if keep_stationary >= 1.0:
        return np.arange(len(stationary))
    keep = ~stationary | (np.random.default_rng([seed, 1]).random(len(stationary)) < keep_stationary)
    return np.flatnonzero(keep)


def with_repeated(chosen: np.ndarray, indices: np.ndarray, repeat: int) -> np.ndarray:
    """``indices`` followed by ``repeat - 1`` more copies of those of them that ``chosen`` marks (a per-tick bool
    array: the turns of ``SceneLogDataset.turning_mask``, the relabelled ticks of ``relabelled_mask``), each copy in
    order so that random blocks of consecutive positions stay blocks of consecutive ticks."""
    if repeat <= 1:
        return indices
    picked = indices[chosen[indices]]
    return np.concatenate([indices] + [picked] * (repeat - 1))


def training_positions(cfg: SceneLogTrainConfig, train_set: SceneLogDataset):
    """(the training samples: ``PoseAugmented`` over the kept and repeated ticks of ``train_set``, how many ticks were kept)."""
    from cat_gym.data.dataset import PoseAugmented

    stationary, turning, relabelled = train_set.training_masks(cfg.turn_lateral_m)
    kept = thinned_indices(stationary, cfg.keep_stationary, cfg.seed)
    train_indices = with_repeated(relabelled, with_repeated(turning, kept, cfg.turn_repeat), cfg.dagger_repeat)
    augmented = PoseAugmented(train_set, train_indices, fraction=cfg.pose_fraction, lateral_m=cfg.pose_lateral_m, yaw_deg=cfg.pose_yaw_deg,
                              seed=cfg.seed, lead_back=cfg.pose_lead_back, speed_dropout=cfg.speed_dropout)
    return augmented, len(kept)


class TeacherTask:
    """The teacher's model, data and loss for ``Trainer`` (see the module docstring)."""

    kind = KIND
    best_metric = "ade_m"

    def __init__(self, cfg: TeacherTrainConfig):
        self.cfg = cfg.resolved()
        self.model_cfg = self.build_model_config(self.cfg)
        self.loss_names = ("total", "first_pass", "refine", "command") + (("brake",) if self.model_cfg.brake_head else ())
        self._sets: list[SceneLogDataset] = []

    @staticmethod
    def build_model_config(cfg):
        """The model config of a resolved training config (a task on other models overrides this)."""
        return model_config(cfg)

    def model_config(self) -> dict[str, Any]:
        return self.model_cfg.as_dict()

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` keyword arguments of the samples: the model's observation (a task that reads more overrides this)."""
        return self.model_cfg.dataset_settings()

    def build_model(self) -> torch.nn.Module:
        from policies.teacher import Teacher

        return Teacher(self.model_cfg)

    def datasets(self):
        from torch.utils.data import Subset

        from cat_gym.data.dataset import SceneLogDataset
        from cat_gym.training.common import data_hash, evenly_spaced

        cfg, model_cfg = self.cfg, self.model_cfg
        train_paths, val_paths = split_logs(cfg)
        dataset_kw = {**self.dataset_settings(), "require_valid_waypoints": True}
        train_set = SceneLogDataset(train_paths, **dataset_kw, in_memory=True)
        val_full = SceneLogDataset(val_paths, **dataset_kw)
        self._sets = [train_set, val_full]
        if len(train_set) == 0 or len(val_full) == 0:
            raise ValueError(f"no usable sample: the training logs hold {len(train_set)} and the validation logs {len(val_full)} ticks "
                             "with a logged 2.5 s future")
        if model_cfg.brake_head:
            for name, dataset in (("training", train_set), ("validation", val_full)):
                if "target_speed" not in dataset.label_names:
                    raise ValueError(f"the {name} logs carry no target_speed label (extra labels: {list(dataset.label_names) or 'none'}), "
                                     "which the brake classifier learns from: collect them with the expert (`cat-gym collect`), or train "
                                     """without the classifier: --model '{"brake_head": false}'""")
        val_set = Subset(val_full, evenly_spaced(len(val_full), cfg.val_samples or None, cfg.sample_chunk))
        train_data, kept = training_positions(cfg, train_set)
        data = {"hash": data_hash(train_paths + val_paths, list(train_set.ticks_per_log) + list(val_full.ticks_per_log)),
                "train_logs": [p.name for p in train_paths], "val_logs": [p.name for p in val_paths],
                "train_samples": len(train_set), "train_samples_kept": kept,
                "train_positions": len(train_data), "val_samples": len(val_set), "data": str(cfg.data), "val_data": cfg.val_data}
        return train_data, val_set, data

    def forward(self, model, batch) -> dict[str, Any]:
        """The model's outputs on a batch, tensors in fp32 (under bf16 autocast the losses stay fp32)."""
        import torch

        out = model(batch["bev"], batch["speed"], batch["goal"])
        return {k: (v.float() if isinstance(v, torch.Tensor) else v) for k, v in out.items()}

    def loss(self, model, batch, epoch: int) -> dict[str, torch.Tensor]:
        from policies.losses import teacher_bc_loss

        return teacher_bc_loss(self.forward(model, batch), batch["waypoints"], batch["command"], target_speed=batch.get("target_speed"))

    def validation_sums(self, model, batch) -> tuple[dict[str, float], int]:
        from cat_gym.benchmark.open_loop import displacement_errors
        from policies.losses import teacher_bc_loss
        from policies.teacher import select_command

        out = self.forward(model, batch)
        losses = teacher_bc_loss(out, batch["waypoints"], batch["command"], target_speed=batch.get("target_speed"))
        ade, fde = displacement_errors(select_command(out["waypoints"], batch["command"]), batch["waypoints"])
        n = int(batch["command"].shape[0])
        values = {f"loss_{k}": float(v) * n for k, v in losses.items()}
        values.update(ade_m=float(ade.sum()), fde_m=float(fde.sum()),
                      command_accuracy=float((out["command_logits"].argmax(1) == batch["command"]).sum()))
        if "brake_logit" in out:
            values.update(brake_sums(out["brake_logit"], batch["target_speed"]))
        return values, n

    def finish_validation(self, metrics: dict[str, float]) -> dict[str, float]:
        return finish_brake_metrics(metrics)

    def command(self) -> str:
        return train_command(self.cfg)

    def close(self) -> None:
        for dataset in self._sets:
            dataset.close()


def brake_sums(brake_logit, target_speed) -> dict[str, float]:
    """Validation sums of a brake classifier against the expert's target speed (``finish_brake_metrics`` makes the ratios)."""
    from policies.losses import brake_labels

    said, meant = brake_logit > 0.0, brake_labels(target_speed) > 0.5
    return {"brake_accuracy": float((said == meant).sum()), "brake_true_positive": float((said & meant).sum()),
            "brake_said": float(said.sum()), "brake_share": float(meant.sum())}


def finish_brake_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """``metrics`` (means of the sums) with the brake classifier's precision and recall in place of their counts."""
    if "brake_said" in metrics:
        tp, said, meant = metrics.pop("brake_true_positive"), metrics.pop("brake_said"), metrics["brake_share"]
        metrics.update(brake_precision=tp / max(said, 1e-12) if said else 0.0, brake_recall=tp / max(meant, 1e-12) if meant else 0.0)
    return metrics


def train_teacher(cfg: TeacherTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the teacher; returns the run summary (also ``<out>/summary.json``)."""
    from cat_gym.training.trainer import Trainer

    return Trainer(TeacherTask(cfg), progress=progress).fit()
