"""Loss terms of the waypoint agents, one function per term (an ablation is a weight, not a fork).

Waypoints are (..., 10, 2) ego-frame metres; commands are the six ids of DESIGN
section 2. The teacher's behaviour-cloning loss (``teacher_bc_loss``) follows LAV,
CaT's teacher's parent (REFERENCE.md): L1 on the recorded command's first pass and
on each refinement pass of that branch, plus 0.1 x binary cross-entropy of the
command head against the recorded command; with a brake classifier (the teacher's
``brake_head``), plus ``BRAKE_LOSS_WEIGHT`` x its binary cross-entropy against whether
the expert's target speed was zero (``brake_labels``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
import torch.nn.functional as F

from policies.teacher import NUM_COMMANDS, select_command

COMMAND_LOSS_WEIGHT = 0.1
"""Weight of the command-prediction BCE in LAV's planner loss."""


BRAKE_LOSS_WEIGHT = 0.5
"""Weight of the brake classifier's BCE, set by hand and not tuned (at the start the BCE is about 0.7,
each waypoint L1 term about 2 m)."""
BRAKE_TARGET_MPS = 0.1
"""The expert brakes (label 1) when its target speed is below this. Its target is 0 exactly
when it stops for a light, a junction, a vehicle or a pedestrian, and 0.5 m/s or more otherwise."""


def brake_labels(target_speed: torch.Tensor) -> torch.Tensor:
    """(B,) float 0/1: whether the expert meant to stop (``target_speed`` label of the scene logs, m/s); NaN -> 0."""
    return (target_speed.reshape(-1) < BRAKE_TARGET_MPS).to(torch.float32)


def waypoint_l1(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over points and both coordinates, metres: (..., T, 2) vs (B, T, 2) -> scalar.

    Leading dimensions of ``pred`` beyond the target's (e.g. refinement passes) are averaged too."""
    if pred.shape[-3:] != target.shape[-3:]:
        raise ValueError(f"waypoints {tuple(pred.shape)} and targets {tuple(target.shape)} do not match")
    return (pred - target).abs().mean()


def command_bce(logits: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of the (B, 6) command logits against the one-hot recorded command (B,)."""
    if logits.ndim != 2 or logits.shape[1] != NUM_COMMANDS:
        raise ValueError(f"command logits must be (B, {NUM_COMMANDS}), got {tuple(logits.shape)}")
    target = F.one_hot(command.long(), NUM_COMMANDS).to(logits.dtype)
    return F.binary_cross_entropy_with_logits(logits, target)


def teacher_bc_loss(output: Mapping[str, torch.Tensor], waypoints: torch.Tensor, command: torch.Tensor,
                    first_pass_weight: float = 1.0, refine_weight: float = 1.0,
                    command_weight: float = COMMAND_LOSS_WEIGHT, target_speed: torch.Tensor | None = None,
                    brake_weight: float = BRAKE_LOSS_WEIGHT) -> dict[str, torch.Tensor]:
    """Behaviour cloning of the expert's waypoints by the teacher (``policies.teacher.Teacher``).

    Args:
        output: the teacher's ``forward`` dict (``first_pass``, ``refinements``, ``command_logits``).
        waypoints: (B, 10, 2) the expert's recorded future, metres.
        command: (B,) the recorded command: the branch that is trained on each sample.
        target_speed: (B,) the expert's target speed (m/s); needed when ``output`` has a
            ``brake_logit``, whose BCE against ``brake_labels`` is then added.

    Returns:
        ``first_pass`` and ``refine`` (L1, metres; ``refine`` averaged over the passes),
        ``command`` (BCE), ``brake`` (BCE, only with a brake classifier) and ``total``
        (their weighted sum).
    """
    first = waypoint_l1(select_command(output["first_pass"], command), waypoints)
    refine = waypoint_l1(select_command(output["refinements"], command), waypoints)
    cmd = command_bce(output["command_logits"], command)
    total = first_pass_weight * first + refine_weight * refine + command_weight * cmd
    losses = {"first_pass": first, "refine": refine, "command": cmd}
    if "brake_logit" in output:
        if target_speed is None:
            raise ValueError("the model has a brake classifier: teacher_bc_loss needs the expert's target_speed labels")
        losses["brake"] = F.binary_cross_entropy_with_logits(output["brake_logit"], brake_labels(target_speed))
        total = total + brake_weight * losses["brake"]
    return {"total": total, **losses}


# ---------------------------------------------------------------------------------
# the CaT student's terms (DESIGN section 5, REFERENCE.md "CaT training"); each returns one
# value per sample (B,), so that coaching can rank the samples of a batch by their loss

CHAMFER_WEIGHT = 0.1
"""lambda_CD of CaT's feature loss."""
KEYPOINTS = 10
"""Spatial soft-argmax keypoints per feature map for the Chamfer term."""


def output_l1(student: Mapping[str, torch.Tensor], teacher: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """(B,) L1 of the student's waypoints against the teacher's, over all six command branches: the first
    pass and every refinement pass (each averaged over branches, points and coordinates, then summed)."""
    first = (student["first_pass"] - teacher["first_pass"]).abs().mean(dim=(1, 2, 3))
    refine = (student["refinements"] - teacher["refinements"]).abs().mean(dim=(0, 2, 3, 4))
    return first + refine


def feature_l2(student_map: torch.Tensor, teacher_map: torch.Tensor) -> torch.Tensor:
    """(B,) mean squared difference of two (B, C, H, W) feature maps."""
    if student_map.shape != teacher_map.shape:
        raise ValueError(f"feature maps {tuple(student_map.shape)} and {tuple(teacher_map.shape)} do not match")
    return (student_map - teacher_map).pow(2).mean(dim=(1, 2, 3))


def spatial_keypoints(feature_map: torch.Tensor, k: int = KEYPOINTS) -> torch.Tensor:
    """(B, k, 2) keypoints of a (B, C, H, W) map, ``(x, y)`` in [-1, 1].

    The channels are cut into ``k`` groups (channel ``c`` in group ``c mod k``) and each
    group's mean map thresholded at its spatial mean (values below it become 0); the
    keypoint is that map's spatial soft-argmax (LBC's: softmax over the cells, expected
    coordinate). CaT names the keypoints and the threshold, not the grouping: this is ours.
    """
    b, c, h, w = feature_map.shape
    groups = torch.arange(c, device=feature_map.device) % k
    assign = F.one_hot(groups, k).to(feature_map.dtype)
    assign = assign / assign.sum(0, keepdim=True).clamp(min=1.0)
    maps = torch.einsum("bchw,ck->bkhw", feature_map, assign)
    maps = F.relu(maps - maps.mean(dim=(2, 3), keepdim=True)).flatten(2)
    prob = torch.softmax(maps, dim=-1).view(b, k, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=feature_map.device, dtype=prob.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=feature_map.device, dtype=prob.dtype)
    return torch.stack([(prob.sum(2) * xs).sum(-1), (prob.sum(3) * ys).sum(-1)], dim=-1)


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B,) symmetric Chamfer distance of two point sets (B, N, 2) and (B, M, 2): the mean squared
    distance from each point to the nearest of the other set, both ways, summed."""
    d = torch.cdist(a.float(), b.float()).pow(2)
    return d.min(dim=2).values.mean(1) + d.min(dim=1).values.mean(1)


def feature_terms(student_map: torch.Tensor, teacher_map: torch.Tensor, adapter: torch.nn.Module | None, upsample: int = 1,
                  chamfer_weight: float = CHAMFER_WEIGHT) -> dict[str, torch.Tensor]:
    """One level of CaT's feature loss, per sample: ``l2`` on the maps, ``adapted`` (L2 of the student's
    map through the distillation module T_i, ``adapter``, against the teacher's map upsampled by ``upsample``
    as T_i upsamples; None: not computed) and ``chamfer`` (``chamfer_weight`` x the Chamfer distance of their keypoints)."""
    teacher_map = teacher_map.to(student_map.dtype)
    out = {"l2": feature_l2(student_map, teacher_map)}
    if adapter is not None:
        target = teacher_map if upsample == 1 else F.interpolate(teacher_map, scale_factor=upsample, mode="bilinear", align_corners=False)
        out["adapted"] = feature_l2(adapter(student_map), target)
    if chamfer_weight:
        out["chamfer"] = chamfer_weight * chamfer_distance(spatial_keypoints(student_map), spatial_keypoints(teacher_map))
    return out


def bev_segmentation(bev: torch.Tensor, channels: tuple[int, ...], grid: int) -> torch.Tensor:
    """(B, grid, grid) int64 ground-truth classes (``policies.student.model.SEG_CLASSES``) of a BEV batch.

    ``bev``: (B, C, S, S) uint8 of the channel set whose full-BEV indices are ``channels``
    (``cat_gym.sensors.bev_layout.BEV_CHANNEL_PRESETS``). Each pixel takes the highest-priority class
    its channels show (road, lane marking, route, green light, red or yellow light, vehicle,
    pedestrian; a class whose channel the set lacks never appears), and each cell of the grid
    the highest class among its pixels, so a pedestrian smaller than a cell still marks it."""
    slot = {full: i for i, full in enumerate(channels)}
    b, _, size, _ = bev.shape
    if size % grid:
        raise ValueError(f"the BEV size {size} is not a multiple of the segmentation grid {grid}")
    classes = torch.zeros(b, size, size, dtype=torch.uint8, device=bev.device)
    rules = ((0, 1, lambda x: x > 0), (2, 2, lambda x: x > 0), (1, 3, lambda x: x > 0), (14, 4, lambda x: (x > 0) & (x < 120)),
             (14, 5, lambda x: x >= 120), (6, 6, lambda x: x > 0), (10, 7, lambda x: x > 0))
    for channel, cls, test in rules:
        if channel in slot:
            classes[test(bev[:, slot[channel]])] = cls
    return F.max_pool2d(classes.unsqueeze(1).float(), size // grid).squeeze(1).long()


def segmentation_ce(logits: list[torch.Tensor] | tuple[torch.Tensor, ...], target: torch.Tensor) -> torch.Tensor:
    """(B,) cross-entropy of each segmentation head's (B, K, G, G) logits against (B, G, G) classes, averaged over cells and heads."""
    return torch.stack([F.cross_entropy(x.float(), target, reduction="none").mean(dim=(1, 2)) for x in logits]).mean(0)


def brake_bce(brake_logit: torch.Tensor, target_speed: torch.Tensor) -> torch.Tensor:
    """(B,) binary cross-entropy of the brake classifier against ``brake_labels`` (whether the expert meant to stop)."""
    return F.binary_cross_entropy_with_logits(brake_logit.float(), brake_labels(target_speed), reduction="none")


def soft_bce(brake_logit: torch.Tensor, probability: torch.Tensor) -> torch.Tensor:
    """(B,) binary cross-entropy of a brake logit against a probability (another model's: output distillation)."""
    return F.binary_cross_entropy_with_logits(brake_logit.float(), probability.float().detach(), reduction="none")


def per_sample_command_bce(logits: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    """(B,) ``command_bce`` per sample (mean over the six outputs)."""
    target = F.one_hot(command.long(), NUM_COMMANDS).to(torch.float32)
    return F.binary_cross_entropy_with_logits(logits.float(), target, reduction="none").mean(1)


COACHING_MODES = ("paced", "periodic", "hard_mining")
"""``paced``: CaT's student-paced coaching (Eq. 8); ``periodic``: the same mixing with lambda restarted
every ``COACHING_PERIOD`` of training; ``hard_mining``: no mixing, the harder half of each batch weighted
twice. ``coaching_lambda`` gives lambda."""
COACHING_END = 0.3
"""Paced coaching's lambda falls linearly from lambda_0 to 0 over this share of training (CaT: epoch 15 of 50)."""
COACHING_PERIOD = 0.1
"""Periodic coaching restarts lambda at lambda_0 every this share of training, falling linearly to 0 within each period."""


def coaching_lambda(mode: str, lambda0: float, progress: float) -> float:
    """The coaching weight lambda at ``progress`` (share of training done, in [0, 1]) for ``mode`` (``COACHING_MODES``)."""
    if mode not in COACHING_MODES:
        raise ValueError(f"coaching mode {mode!r} is invalid: expected one of {COACHING_MODES}")
    if mode == "paced":
        return float(lambda0) * max(0.0, 1.0 - progress / COACHING_END)
    if mode == "periodic":
        phase = progress / COACHING_PERIOD
        return float(lambda0) * (1.0 - (phase - math.floor(phase + 1e-9)))
    return float(lambda0)


def above_median(per_sample: torch.Tensor) -> torch.Tensor:
    """(B,) bool: the samples whose loss is above the batch's median (tau of CaT's Eq. 8 at the 50 % point)."""
    return per_sample > per_sample.median()


def coached(student: torch.Tensor, teacher: torch.Tensor, hard: torch.Tensor, lam: float, batch_dim: int = 0) -> torch.Tensor:
    """CaT's Eq. 8: for the ``hard`` samples (B,) (along ``batch_dim``) the target becomes
    lam x student (detached) + (1 - lam) x teacher; the others keep the teacher's."""
    if lam == 0.0:
        return teacher
    teacher = teacher.to(student.dtype)
    mixed = lam * student.detach() + (1.0 - lam) * teacher
    shape = [1] * teacher.ndim
    shape[batch_dim] = -1
    return torch.where(hard.view(shape), mixed, teacher)
