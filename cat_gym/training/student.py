"""``cat-gym train student``: the CaT student distilled from a trained teacher (DESIGN section 5).

The student's config and task on the one trainer (``cat_gym.training.trainer``):

* Data: the teacher's scene-log sampling and augmentations (``SceneLogTrainConfig``:
  stationary ticks thinned, turns repeated, displaced poses, speed dropout), rendered
  as the ``both`` observation: the three cameras at the student's size for the student,
  the BEV of the teacher's channel set for the teacher, who is run on every batch
  (frozen, eval mode) to give the targets, so a displaced pose is labelled by the
  teacher as well as by the expert.
* Loss (``policies.losses``, one function per term, each per sample): ``out`` (L1 over
  the six branches' first pass and refinements against the teacher's), ``feature``
  (per distilled level: L2, L2 after the distillation module T_i, 0.1 x Chamfer over
  10 soft-argmax keypoints; ``feature_loss`` picks the terms, ``feature_levels`` the
  levels), ``seg`` (cross-entropy against the classes of the logged BEV), ``command``
  (BCE against the recorded command) and ``brake`` (the brake classifier's BCE against
  the expert's target speed, or the teacher's brake probability where the config's
  ``BRAKE_TARGET`` says so), weighted and summed; a segmentation or command term of weight
  0 is not computed.
* Coaching (``coaching``): ``paced`` is CaT's Eq. 8: lambda falls from
  ``coaching_lambda0`` linearly to 0 by 30 % of training (batch by batch), and in each
  batch the samples whose ``out`` + ``feature`` loss is above the batch median get
  the targets lambda x student (detached) + (1 - lambda) x teacher, outputs and
  features; ``periodic`` restarts lambda every 10 % of training; ``hard_mining``
  weights those samples twice instead; ``none`` is plain distillation.
* Ablations (``ablation``): each paper row is a named set of these settings
  (``ABLATIONS``); explicit flags override it.
* Validation: the loss terms, ADE / FDE of the recorded command's branch against the
  expert's waypoints (``best.pt`` has the lowest ADE) and against the teacher's
  (``teacher_ade_m``), command and brake accuracy.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar

from cat_gym.files import shown_path
from cat_gym.training.config import command_line, preset_reference
from cat_gym.training.teacher import SceneLogTrainConfig, brake_sums, finish_brake_metrics, split_logs, training_positions

if TYPE_CHECKING:
    import torch

KIND = "student"
FEATURE_LOSSES = ("none", "l2", "l2_cd", "full")
"""``none``: no feature distillation; ``l2``: L2 on the maps; ``l2_cd``: + Chamfer; ``full``: + L2 after T_i (CaT's)."""
COACHING = ("none", "paced", "periodic", "hard_mining")

ABLATIONS: dict[str, dict[str, Any]] = {
    "cat": {},
    "no_coaching": {"coaching": "none"},
    "no_fd": {"feature_loss": "none"},
    "no_alignment_no_coaching": {"coaching": "none", "alignment": False},
    "no_alignment_no_coaching_no_fd": {"coaching": "none", "alignment": False, "feature_loss": "none"},
    "no_coaching_no_sh": {"coaching": "none", "teacher_bev": "history"},
    "no_coaching_no_fd_no_sh": {"coaching": "none", "feature_loss": "none", "teacher_bev": "history"},
    "fd_one_layer": {"coaching": "none", "feature_levels": 1},
    "fd_l2": {"coaching": "none", "feature_loss": "l2"},
    "fd_l2_cd": {"coaching": "none", "feature_loss": "l2_cd"},
    "lambda08": {"coaching_lambda0": 0.8},
    "periodic": {"coaching": "periodic"},
    "hard_mining": {"coaching": "hard_mining"},
    "no_aux": {"coaching": "none", "seg_weight": 0.0, "command_weight": 0.0},
    "cmd_only": {"coaching": "none", "seg_weight": 0.0},
    "seg_only": {"coaching": "none", "command_weight": 0.0},
}
"""The student rows of CaT's tables 1, 2, 3, 5 and 6 as settings (``cat``: the full method; the row
``cat_NAME`` of ``cat-gym paper`` is ablation ``NAME``). ``teacher_bev`` names the BEV channel set of
the teacher the row needs (``history``: the teacher without safety hints, ``sh``): the shipped one,
or a ``--teacher`` trained on it. ``no_coaching`` is also CaT's lambda_0 = 0 row; the ``fd_*`` and
auxiliary-loss rows are without coaching, as the paper's."""


@dataclass
class StudentTrainConfig(SceneLogTrainConfig):
    """Settings of ``cat-gym train student`` (the shared ones: ``SceneLogTrainConfig``, ``TrainConfig``)."""

    out: str = "runs/student"
    """Run folder: best.pt, last.pt, tensorboard/, history.json, summary.json; rerun the same command to resume."""
    teacher: str | None = None
    """The teacher checkpoint to distil (best.pt of cat-gym train teacher); None: the shipped full teacher."""
    ablation: str = "cat"
    """A paper row's settings (cat, no_coaching, no_fd, no_alignment_no_coaching, no_alignment_no_coaching_no_fd,
    no_coaching_no_sh, no_coaching_no_fd_no_sh, fd_one_layer, fd_l2, fd_l2_cd, lambda08, periodic, hard_mining, no_aux,
    cmd_only, seg_only; sh: safety hints, the full BEV teacher); the flags below that are left unset take the row's value."""
    alignment: bool | None = None
    """The IPM alignment (None: the ablation's; CaT: on)."""
    feature_loss: str | None = None
    """Feature distillation terms: none, l2, l2_cd, full (None: the ablation's; CaT: full)."""
    feature_levels: int | None = None
    """Distilled levels, counted from the last BEV map: 1 (the last only), 2 or 3 (None: the ablation's; CaT: 3)."""
    coaching: str | None = None
    """none, paced (CaT's Eq. 8), periodic, hard_mining (None: the ablation's; CaT: paced)."""
    coaching_lambda0: float | None = None
    """lambda_0 of coaching (None: the ablation's; CaT: 0.5)."""
    out_weight: float = 1.0
    """Weight of the output L1 against the teacher."""
    feature_weight: float = 1.0
    """Weight of the feature loss."""
    seg_weight: float | None = None
    """Weight of the BEV segmentation cross-entropy (None: the ablation's; CaT: 1)."""
    command_weight: float | None = None
    """Weight of the command BCE (None: the ablation's; CaT: 1)."""
    brake_weight: float = 0.5
    """Weight of the brake classifier's BCE (the teacher's weight)."""
    model: dict | None = None
    """Fields of policies.student.model.StudentConfig to change from the preset's, as JSON (e.g. {"points": 2})."""

    KIND: ClassVar[str] = KIND
    """The checkpoints' ``kind`` and the ``cat-gym train`` subcommand."""
    ROWS: ClassVar[dict[str, dict[str, Any]]] = ABLATIONS
    """The rows ``ablation`` may name."""
    BRAKE_TARGET: ClassVar[str] = "expert"
    """What the brake classifier learns: ``expert`` (the logged target speed: stop below 0.5 m/s) or ``teacher``
    (the teacher's brake probability, a soft BCE: output distillation)."""
    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        # CaT: 50 epochs, Adam, batch 48, lr 1e-3 halved every 20 epochs
        "paper": {"epochs": 50, "batch_size": 48, "lr": 1e-3, "lr_step_epochs": 20, "samples_per_epoch": 0, "val_samples": 0,
                  "workers": 4, "threads": 0, "sample_chunk": 1, "precision": "fp32"},
        # 8 epochs of 30,000 random samples at batch 64, lr halved every 4 epochs, two training threads in bf16 beside one
        # rendering worker: 119 samples/s end to end on an idle machine (results/bench_train_student.json), so about 35
        # minutes; a shared machine was 2-5 times slower (results/student/README.md)
        "cpu": {"epochs": 8, "batch_size": 64, "lr": 1e-3, "lr_step_epochs": 4, "samples_per_epoch": 30_000, "val_samples": 2_000,
                "workers": 1, "threads": 2, "sample_chunk": 4, "precision": "bf16"},
    }
    """Schedule per size preset (the model's widths are ``policies.student.model.STUDENT_PRESETS``)."""
    ROW_DEFAULTS: ClassVar[dict[str, Any]] = {"alignment": True, "feature_loss": "full", "feature_levels": 3, "coaching": "paced",
                                              "coaching_lambda0": 0.5, "seg_weight": 1.0, "command_weight": 1.0}
    """The settings of the ``cat`` row, which the ablations change."""

    def resolved(self) -> StudentTrainConfig:
        if self.ablation not in self.ROWS:
            raise ValueError(f"ablation={self.ablation!r} is invalid: expected one of {', '.join(self.ROWS)}")
        row = {**self.ROW_DEFAULTS, **{k: v for k, v in self.ROWS[self.ablation].items() if k in self.ROW_DEFAULTS}}
        cfg = replace(self, **{k: v for k, v in row.items() if getattr(self, k) is None})
        return super(StudentTrainConfig, cfg).resolved()

    def check(self) -> None:
        super().check()
        if self.feature_loss not in FEATURE_LOSSES:
            raise ValueError(f"feature_loss={self.feature_loss!r} is invalid: expected one of {FEATURE_LOSSES}")
        if self.coaching not in COACHING:
            raise ValueError(f"coaching={self.coaching!r} is invalid: expected one of {COACHING}")
        if isinstance(self.feature_levels, bool) or self.feature_levels not in (1, 2, 3):
            raise ValueError(f"feature_levels must be 1, 2 or 3, got {self.feature_levels!r}")
        for key in ("coaching_lambda0",):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                raise ValueError(f"{key} must be a number in [0, 1], got {value!r}")
        for key in ("out_weight", "feature_weight", "seg_weight", "command_weight", "brake_weight"):
            value = getattr(self, key)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
                raise ValueError(f"{key} must be a number >= 0, got {value!r}")
        if self.model is not None and not isinstance(self.model, dict):
            raise ValueError(f"model must be a dict of student settings, got {self.model!r}")
        if type(self.alignment) is not bool:
            raise ValueError(f"alignment must be true or false, got {self.alignment!r}")


def train_command(cfg: StudentTrainConfig) -> str:
    """The ``cat-gym train KIND`` command line of ``cfg``: a flag for every setting that differs from its row's
    (``preset_reference``: the preset's own precision)."""
    cfg = cfg.resolved()
    reference = preset_reference(type(cfg), cfg.preset, ablation=cfg.ablation)
    return command_line(f"cat-gym train {cfg.KIND}", replace(cfg, fresh=False), reference,
                        always=("data", "preset", "teacher", "ablation", "out", "val_data"))


def teacher_path(cfg: StudentTrainConfig) -> str:
    """The teacher checkpoint ``cfg`` distils: ``teacher``, or the shipped teacher of the row's BEV (``full`` unless the
    row names ``teacher_bev``; ``policies.teacher_agent.SHIPPED_TEACHERS``)."""
    from policies.teacher_agent import shipped_teacher

    if cfg.teacher is not None:
        return cfg.teacher
    return str(shipped_teacher(cfg.ROWS[cfg.ablation].get("teacher_bev", "full")))


def student_config(cfg: StudentTrainConfig, teacher_cfg):
    from policies.student.model import StudentConfig

    return StudentConfig.for_teacher(teacher_cfg, cfg.preset, **{"alignment": cfg.alignment, **(cfg.model or {})})


class StudentTask:
    """The student's model, data and loss for ``Trainer`` (see the module docstring)."""

    best_metric = "ade_m"

    def __init__(self, cfg: StudentTrainConfig):
        from cat_gym.benchmark.evaluate import file_sha256
        from policies.teacher_agent import load_teacher

        self.cfg = cfg = cfg.resolved()
        self.kind = cfg.KIND
        path = teacher_path(cfg)
        self.teacher, ckpt = load_teacher(path)
        for p in self.teacher.parameters():
            p.requires_grad_(False)
        self.teacher_cfg = self.teacher.cfg
        needed = cfg.ROWS[cfg.ablation].get("teacher_bev")
        if needed is not None and self.teacher_cfg.bev_channels != needed:
            raise ValueError(f"the {cfg.ablation} row distils a teacher on the {needed!r} BEV; {path} was trained on "
                             f"{self.teacher_cfg.bev_channels!r}: pass --teacher with a {needed} teacher's best.pt")
        self.teacher_sha256 = file_sha256(path)
        self.model_cfg = student_config(cfg, self.teacher_cfg)
        if cfg.BRAKE_TARGET == "teacher" and self.model_cfg.brake_head and not self.teacher_cfg.brake_head:
            raise ValueError(f"the {cfg.KIND} student's brake classifier learns the teacher's brake probability, and {path} has no "
                             """brake classifier: pass a teacher with one, or --model '{"brake_head": false}'""")
        terms = ["out"] + (["feature"] if cfg.feature_loss != "none" else []) + (["seg"] if cfg.seg_weight > 0 else []) \
            + (["command"] if cfg.command_weight > 0 else []) + (["brake"] if self.model_cfg.brake_head else [])
        self.loss_names = ("total", *terms)
        self._sets: list = []

    def model_config(self) -> dict[str, Any]:
        return self.model_cfg.as_dict()

    def build_model(self) -> torch.nn.Module:
        from policies.student.model import Student

        return Student(self.model_cfg)

    def datasets(self):
        from torch.utils.data import Subset

        from cat_gym.data.dataset import SceneLogDataset
        from cat_gym.training.common import data_hash, evenly_spaced

        cfg, teacher_cfg, model_cfg = self.cfg, self.teacher_cfg, self.model_cfg
        train_paths, val_paths = split_logs(cfg)
        dataset_kw = {"observation": "both", "preset": cfg.preset, **teacher_cfg.env_settings(), "camera_size": model_cfg.camera_size,
                      "camera_rig": model_cfg.camera_rig, "require_valid_waypoints": True}
        train_set = SceneLogDataset(train_paths, **dataset_kw, in_memory=True)
        val_full = SceneLogDataset(val_paths, **dataset_kw)
        self._sets = [train_set, val_full]
        if len(train_set) == 0 or len(val_full) == 0:
            raise ValueError(f"no usable sample: the training logs hold {len(train_set)} and the validation logs {len(val_full)} ticks "
                             "with a logged 2.5 s future")
        if model_cfg.brake_head and "target_speed" not in train_set.label_names:
            raise ValueError("the training logs carry no target_speed label, which the brake classifier learns from: collect them "
                             "with the expert (`cat-gym collect`)")
        val_set = Subset(val_full, evenly_spaced(len(val_full), cfg.val_samples or None, cfg.sample_chunk))
        train_data, kept = training_positions(cfg, train_set)
        data = {"hash": data_hash(train_paths + val_paths, list(train_set.ticks_per_log) + list(val_full.ticks_per_log)),
                "train_logs": [p.name for p in train_paths], "val_logs": [p.name for p in val_paths],
                "train_samples": len(train_set), "train_samples_kept": kept, "train_positions": len(train_data),
                "val_samples": len(val_set), "data": str(cfg.data), "val_data": cfg.val_data,
                "teacher": shown_path(teacher_path(cfg)), "teacher_sha256": self.teacher_sha256}
        return train_data, val_set, data

    def outputs(self, model, batch) -> tuple[dict[str, Any], dict[str, Any]]:
        """(student outputs, teacher outputs) on a batch, tensors in fp32; the teacher without gradients."""
        import torch

        def fp32(out):
            return {k: (v.float() if isinstance(v, torch.Tensor) else [x.float() for x in v] if isinstance(v, list) else v) for k, v in out.items()}

        with torch.no_grad():
            teacher = self.teacher(batch["bev"], batch["speed"], batch["goal"])
        student = model(batch["rgb_left"], batch["rgb_front"], batch["rgb_right"], batch["speed"], batch["goal"])
        return fp32(student), fp32(teacher)

    def forward(self, model, batch) -> dict[str, Any]:
        """The student's outputs on a batch (the bench counts this pass's arithmetic)."""
        return model(batch["rgb_left"], batch["rgb_front"], batch["rgb_right"], batch["speed"], batch["goal"])

    def _distillation(self, model, student, targets) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Per-sample (out, feature) losses of ``student`` against ``targets`` (first_pass, refinements, features)."""
        from policies.losses import CHAMFER_WEIGHT, feature_terms, output_l1

        cfg = self.cfg
        out = output_l1(student, targets)
        if cfg.feature_loss == "none":
            return out, None
        feature = 0.0
        for level in range(3 - cfg.feature_levels, 3):
            adapter = model.adapters[level] if cfg.feature_loss == "full" else None
            terms = feature_terms(student["features"][level], targets["features"][level], adapter, self.model_cfg.adapter_upsample,
                                  chamfer_weight=CHAMFER_WEIGHT if cfg.feature_loss in ("l2_cd", "full") else 0.0)
            feature = feature + sum(terms.values())
        return out, feature

    def loss_terms(self, model, batch, epoch: float, coaching: bool = True) -> tuple[dict[str, torch.Tensor], dict, dict]:
        """(every term per sample (B,) with the coaching of ``epoch`` applied (``coaching``) and ``weight`` (B,) of each
        sample, the student's outputs, the teacher's)."""
        import torch

        from policies.losses import (above_median, bev_segmentation, brake_bce, coached, coaching_lambda, per_sample_command_bce,
                                     segmentation_ce, soft_bce)

        cfg = self.cfg
        student, teacher = self.outputs(model, batch)
        out, feature = self._distillation(model, student, teacher)
        weight = torch.ones_like(out)
        if coaching and cfg.coaching != "none":
            ranked = (out + (feature if feature is not None else 0.0)).detach()
            hard = above_median(ranked)
            if cfg.coaching == "hard_mining":
                weight = 1.0 + hard.float()
            else:
                lam = coaching_lambda(cfg.coaching, cfg.coaching_lambda0, epoch / cfg.epochs)
                if lam > 0.0:
                    targets = {"first_pass": coached(student["first_pass"], teacher["first_pass"], hard, lam),
                               "refinements": coached(student["refinements"], teacher["refinements"], hard, lam, batch_dim=1),
                               "features": [coached(s, t, hard, lam) for s, t in zip(student["features"], teacher["features"])]}
                    out, feature = self._distillation(model, student, targets)
        terms = {"out": out}
        if feature is not None:
            terms["feature"] = feature
        if "seg" in self.loss_names:
            seg_target = bev_segmentation(batch["bev"], self.bev_indices(), self.model_cfg.seg_grid)
            terms["seg"] = segmentation_ce(student["seg_logits"], seg_target)
        if "command" in self.loss_names:
            terms["command"] = per_sample_command_bce(student["command_logits"], batch["command"])
        if "brake_logit" in student:
            if cfg.BRAKE_TARGET == "teacher":
                terms["brake"] = soft_bce(student["brake_logit"], torch.sigmoid(teacher["brake_logit"]))
            else:
                terms["brake"] = brake_bce(student["brake_logit"], batch["target_speed"])
        terms["weight"] = weight
        return terms, student, teacher

    def bev_indices(self) -> tuple[int, ...]:
        from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS

        return BEV_CHANNEL_PRESETS[self.teacher_cfg.bev_channels]

    def weighted(self, terms) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        weights = {"out": cfg.out_weight, "feature": cfg.feature_weight, "seg": cfg.seg_weight, "command": cfg.command_weight,
                   "brake": cfg.brake_weight}
        w = terms["weight"] / terms["weight"].mean()
        losses = {name: (w * terms[name]).mean() for name in weights if name in terms}
        losses["total"] = sum(weights[name] * value for name, value in losses.items())
        return losses

    def loss(self, model, batch, epoch: float) -> dict[str, torch.Tensor]:
        return self.weighted(self.loss_terms(model, batch, epoch)[0])

    def validation_sums(self, model, batch) -> tuple[dict[str, float], int]:
        from cat_gym.benchmark.open_loop import displacement_errors
        from policies.teacher import select_command

        terms, student, teacher = self.loss_terms(model, batch, 0.0, coaching=False)  # validation: the plain distillation loss
        losses = self.weighted(terms)
        n = int(batch["command"].shape[0])
        mine = select_command(student["waypoints"], batch["command"])
        ade, fde = displacement_errors(mine, batch["waypoints"])
        teacher_ade, _ = displacement_errors(mine, select_command(teacher["waypoints"], batch["command"]))
        values = {f"loss_{k}": float(v) * n for k, v in losses.items()}
        values.update(ade_m=float(ade.sum()), fde_m=float(fde.sum()), teacher_ade_m=float(teacher_ade.sum()),
                      command_accuracy=float((student["command_logits"].argmax(1) == batch["command"]).sum()))
        if "brake_logit" in student:
            values.update(brake_sums(student["brake_logit"], batch["target_speed"]))
        return values, n

    def finish_validation(self, metrics: dict[str, float]) -> dict[str, float]:
        return finish_brake_metrics(metrics)

    def command(self) -> str:
        return train_command(self.cfg)

    def close(self) -> None:
        for dataset in self._sets:
            dataset.close()


def train_student(cfg: StudentTrainConfig, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) the student; returns the run summary (also ``<out>/summary.json``)."""
    from cat_gym.training.trainer import Trainer

    return Trainer(StudentTask(cfg), progress=progress).fit()

