"""The TCP-like model as the benchmark agent ``tcp``: the front camera and the measurements in, TCP's
fusion of its control branch (the mean of each Beta, the action now) and its trajectory branch (the
waypoints through the shared ``WaypointController``) out.

Of the shared driving rules (DESIGN section 5) it applies the controller to its trajectory, with its
speed cap and creep rule; to the fused action the controller's 35 km/h cap (no throttle above it)
and, while the controller creeps, the trajectory's acceleration (the creep rule is not diluted by
the fusion). TCP's fusion is part of its model's output, not a rule on top: it reads only the two
branches. Nothing privileged. One route at a time (no lockstep batches).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from baselines.tcp.fusion import Fusion
from baselines.tcp.model import Tcp, TcpConfig, action_mean
from policies.controller import WaypointController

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


class TcpAgent:
    """The TCP-like model alone (agent ``tcp``); ``checkpoint`` a ``tcp`` run's ``best.pt`` (None: ``SHIPPED_CHECKPOINT``);
    ``controller``: ``WaypointController`` settings for the trajectory branch."""

    name = "tcp"
    observation = "student"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, controller: Mapping[str, Any] | None = None):
        from cat_gym.training.common import set_threads
        from policies.teacher_agent import checkpoint_path

        path = checkpoint_path(checkpoint, SHIPPED_CHECKPOINT, self.name, TRAIN_HINT)
        set_threads(threads)
        self.checkpoint = str(path)
        self.model, _ = load_tcp(path)
        self.config = self.model.cfg
        self.env_settings: dict[str, Any] = self.config.env_settings()
        self.controller = WaypointController(**dict(controller or {}))
        self.fusion = Fusion()
        self.info: dict[str, Any] = {}

    def reset(self, env) -> None:
        self.controller.reset()
        self.fusion.reset()
        self.info = {}

    @torch.no_grad()
    def act(self, env, obs: Mapping[str, Any] | None = None) -> np.ndarray:
        if obs is None or "rgb_front" not in obs:
            raise ValueError("the tcp agent needs the student observation (rgb_front, speed, goal, command) of CatUrban-Student-v0")
        width, height = self.config.camera_size
        if tuple(np.shape(obs["rgb_front"])) != (3, height, width):
            raise ValueError(f"rgb_front of shape {tuple(np.shape(obs['rgb_front']))} given; this model reads (3, {height}, {width}) "
                             f"(env settings {self.env_settings})")
        speed = float(np.asarray(obs["speed"]).reshape(-1)[0])
        goal = torch.as_tensor(obs["goal"], dtype=torch.float32)[None]
        out = self.model(torch.as_tensor(obs["rgb_front"])[None], torch.tensor([speed]), goal,
                         torch.tensor([int(obs["command"])]))
        control_action = action_mean(out["beta"][0, 0]).numpy()
        waypoints = out["waypoints"][0].numpy()
        creeping = self.controller.creeping(speed)
        trajectory_action = self.controller.control(controller_waypoints(waypoints), speed)
        action = self.fusion(control_action, trajectory_action)
        if creeping:  # the shared creep rule frees a car that stood too long, whatever the control branch says
            action[1] = trajectory_action[1]
        if speed > self.controller.max_speed_mps:
            action[1] = min(action[1], 0.0)
        self.info = {"waypoints": waypoints, "control_action": control_action, "trajectory_action": trajectory_action}
        return np.clip(action, -1.0, 1.0).astype(np.float32)
