"""TCP's loss terms on the expert's logs (REFERENCE.md, "TCP"), each a scalar.

TCP distils Roach's action distributions (KL between Betas); the expert here is rule-based
and logs one action per tick, so the control term is the L1 of each Beta's mean against the
logged action (the issue's "action ... L1 against the expert's controls"): the action now and,
at half weight, the logged actions 0.5, 1.0 and 1.5 s later (``future_actions``).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from baselines.tcp.model import action_mean

WAYPOINT_STRIDE = 2
"""The trajectory branch's waypoints are every second logged waypoint (0.5 s apart, the logs' are 0.25 s)."""
SPEED_WEIGHT = 0.05
FUTURE_WEIGHT = 0.5
FEATURE_WEIGHT = 0.05
"""TCP's weight of the feature loss to the RL expert's latent."""
VALUE_WEIGHT = 0.001
"""TCP's weight of the value loss to the RL expert's value."""


def tcp_waypoints(waypoints: torch.Tensor, steps: int) -> torch.Tensor:
    """(B, steps, 2): the logged (B, 10, 2) waypoints 0.5, 1.0, ... s ahead."""
    return waypoints[:, WAYPOINT_STRIDE - 1 :: WAYPOINT_STRIDE][:, :steps]


def tcp_loss(out: Mapping[str, torch.Tensor], batch: Mapping[str, torch.Tensor], rl_latent: torch.Tensor | None = None,
             feature_weight: float = FEATURE_WEIGHT, rl_value: torch.Tensor | None = None,
             value_weight: float = VALUE_WEIGHT) -> dict[str, torch.Tensor]:
    """``waypoint`` (L1, metres), ``control`` (per action 0.5 x L1 of the Beta mean now, plus ``FUTURE_WEIGHT`` x the mean
    over the future steps), ``speed`` (L1, m/s, x ``SPEED_WEIGHT`` in ``total``), with ``rl_latent`` (B, D) the RL
    expert's latent ``feature`` (MSE of the model's ``rl_latent`` head against it, x ``feature_weight``), with
    ``rl_value`` (B,) the RL expert's value ``value`` (MSE of the model's ``rl_value`` head, x ``value_weight``), and
    ``total``."""
    steps = out["waypoints"].shape[1]
    waypoint = (out["waypoints"].float() - tcp_waypoints(batch["waypoints"], steps)).abs().mean()
    actions = action_mean(out["beta"].float())  # (B, steps, 2)
    control = 0.5 * (actions[:, 0] - batch["action"]).abs().sum(1).mean()
    if steps > 1:
        future = batch["future_actions"][:, : steps - 1]
        control = control + FUTURE_WEIGHT * 0.5 * (actions[:, 1:] - future).abs().sum(2).mean()
    speed = (out["speed"].float() - batch["speed"].reshape(-1)).abs().mean()
    losses = {"total": waypoint + control + SPEED_WEIGHT * speed, "waypoint": waypoint, "control": control, "speed": speed}
    if rl_latent is not None:
        if "rl_latent" not in out:
            raise ValueError("an RL latent to distil needs the model's rl_latent head (TcpConfig.rl_latent_dim)")
        losses["feature"] = torch.nn.functional.mse_loss(out["rl_latent"].float(), rl_latent.float())
        losses["total"] = losses["total"] + feature_weight * losses["feature"]
    if rl_value is not None:
        if "rl_value" not in out:
            raise ValueError("an RL value to distil needs the model's rl_value head (TcpConfig.rl_latent_dim)")
        losses["value"] = torch.nn.functional.mse_loss(out["rl_value"].float(), rl_value.float().reshape(-1))
        losses["total"] = losses["total"] + value_weight * losses["value"]
    return losses
