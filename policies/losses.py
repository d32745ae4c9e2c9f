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
