"""The TCP-like model as the benchmark agent ``tcp``: the front camera and the measurements in, TCP's
fusion of its control branch (the mean of each Beta, the action now) and its trajectory branch (the
waypoints through the shared ``WaypointController``) out.

Of the shared driving rules (DESIGN section 5) it applies the controller to its trajectory, with its
speed cap and creep rule; to the fused action the controller's 35 km/h cap (no throttle above it)
and, while the controller creeps, the trajectory's acceleration (the creep rule is not diluted by
the fusion). TCP's fusion is part of its model's output, not a rule on top: it reads only the two
branches. Nothing privileged. Several routes drive in lockstep with one forward pass (``act_batch``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.tcp.fusion import Fusion
from baselines.tcp.model import Tcp, TcpConfig, action_mean
from policies.config_checks import check_positive_ints
from policies.controller import WaypointController
from policies.teacher_agent import LockstepTwins, checkpoint_path, lockstep_batch

SHIPPED_CHECKPOINT = Path(__file__).resolve().parent.parent.parent / "policies" / "checkpoints" / "tcp_cpu.pt"
"""The TCP-like model shipped with the project (``cat-gym train tcp --preset cpu``, its ``best.pt``)."""
TRAIN_HINT = "cat-gym train tcp --data data/train --val-data data/val --preset cpu --out runs/tcp"


def load_tcp(path: str | os.PathLike):
    """(model in eval mode, checkpoint dict) from a ``tcp`` checkpoint, read with ``weights_only=True``."""
    from cat_gym.training.common import load_model

    return load_model(path, "tcp", lambda config: Tcp(TcpConfig.from_dict(config)))


def controller_waypoints(waypoints: np.ndarray) -> np.ndarray:
    """(2 n, 2): ``n`` waypoints 0.5 s apart as the shared controller's 0.25 s spacing (midpoints inserted, the first
    between the ego at the origin and the first waypoint)."""
    points = np.concatenate([np.zeros((1, 2)), np.asarray(waypoints, np.float64).reshape(-1, 2)])
    out = np.empty((2 * (len(points) - 1), 2))
    out[0::2] = 0.5 * (points[:-1] + points[1:])
    out[1::2] = points[1:]
    return out


class TcpAgent(LockstepTwins):
    """The TCP-like model alone (agent ``tcp``).

    Args:
        checkpoint: a ``tcp`` run's ``best.pt`` (None: ``SHIPPED_CHECKPOINT``).
        threads: torch threads of this process (evaluation runs one worker per core).
        controller: ``WaypointController`` settings for the trajectory branch.
        forward_batch: every forward pass runs on this many samples, the observations of the routes driven together
            (``act_batch``, ``cat-gym evaluate``'s lockstep workers) padded with zeros, so a route drives the same alone or
            beside others (as ``policies.teacher_agent.TeacherAgent``'s).

    After each ``act``, ``info`` holds the trajectory branch's ``waypoints`` (steps, 2), the control branch's
    ``control_action`` and the controller's ``trajectory_action``.
    """

    name = "tcp"
    observation = "student"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, controller: Mapping[str, Any] | None = None,
                 forward_batch: int = 16):
        from cat_gym.training.common import set_threads

        path = checkpoint_path(checkpoint, SHIPPED_CHECKPOINT, self.name, TRAIN_HINT)
        self.forward_batch = forward_batch
        check_positive_ints(self, ("forward_batch",))
        set_threads(threads)
        self.checkpoint = str(path)
        self.model, _ = load_tcp(path)
        self.config = self.model.cfg
        self.env_settings: dict[str, Any] = self.config.env_settings()
        self._controller_kwargs = dict(controller or {})
        self.controller = WaypointController(**self._controller_kwargs)
        self.fusion = Fusion()
        self.info: dict[str, Any] = {}

    def reset(self, env) -> None:
        self.controller.reset()
        self.fusion.reset()
        self.info = {}

    def _spawned(self) -> None:
        """A ``spawn``ed twin's own fusion history."""
        self.fusion = Fusion()

    def act(self, env, obs: Mapping[str, Any] | None = None) -> np.ndarray:
        return type(self).act_batch([self], [obs])[0]

    @classmethod
    @torch.no_grad()
    def act_batch(cls, agents: Sequence[TcpAgent], observations: Sequence[Mapping[str, Any] | None]) -> list[np.ndarray]:
        """One forward pass of the (shared) model for every agent's observation, then each agent's fusion and controller:
        the same actions as ``act`` on each alone (``forward_batch``)."""
        first = agents[0]
        width, height = first.config.camera_size
        for obs in observations:
            if obs is None or "rgb_front" not in obs:
                raise ValueError("the tcp agent needs the student observation (rgb_front, speed, goal, command) of CatUrban-Student-v0")
            if tuple(np.shape(obs["rgb_front"])) != (3, height, width):
                raise ValueError(f"rgb_front of shape {tuple(np.shape(obs['rgb_front']))} given; this model reads (3, {height}, {width}) "
                                 f"(env settings {first.env_settings})")
        n = len(observations)
        batch = lockstep_batch(observations, ("rgb_front",), first.forward_batch)
        out = first.model(*(torch.from_numpy(batch[key]) for key in ("rgb_front", "speed", "goal", "command")))
        control_actions = action_mean(out["beta"][:n, 0]).numpy()
        all_waypoints = out["waypoints"][:n].numpy()
        return [agent._control(float(batch["speed"][k, 0]), all_waypoints[k], control_actions[k]) for k, agent in enumerate(agents)]

    def _control(self, speed: float, waypoints: np.ndarray, control_action: np.ndarray) -> np.ndarray:
        """TCP's fusion of the control branch's action and the controller's action on the trajectory, with the shared
        creep rule and speed cap."""
        creeping = self.controller.creeping(speed)
        trajectory_action = self.controller.control(controller_waypoints(waypoints), speed)
        action = self.fusion(control_action, trajectory_action)
        if creeping:  # the shared creep rule frees a car that stood too long, whatever the control branch says
            action[1] = trajectory_action[1]
        if speed > self.controller.max_speed_mps:
            action[1] = min(action[1], 0.0)
        self.info = {"waypoints": waypoints, "control_action": control_action, "trajectory_action": trajectory_action}
        return np.clip(action, -1.0, 1.0).astype(np.float32)
