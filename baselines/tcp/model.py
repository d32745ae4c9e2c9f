"""TCP's network in two sizes (REFERENCE.md, "TCP"), in plain torch.

* **Image**: the front camera (a wide one: ``camera_rig`` ``fov_deg`` 100, TCP's), its top
  ``crop_top`` rows cut, through the project's ``ResNet`` (``paper``: ResNet-34 stages, the
  last at stride 32 as TCP's layer4; ``cpu``: one block per stage, widths 16-32-64, stride 16).
* **Measurements**: speed / 12, the target point (the observation's ``goal``, ego frame) and
  the one-hot command through an MLP to 128.
* **Joint feature** ``j``: the pooled image feature and the measurement feature.
* **Trajectory branch**: a ``GRUCell`` from ``j`` rolls out ``steps`` waypoints 0.5 s apart;
  the input at each step is the previous waypoint and the target point, the output an offset.
* **Control branch**: at each of the ``steps`` control steps, attention over the image map
  whose query is the trajectory branch's hidden state of that step, a ``GRUCell`` over the
  attended feature and the measurements, and a Beta head per action (softplus + 1, so each
  Beta is unimodal): ``beta`` (B, steps, 2 actions [steer, acceleration], 2 [alpha, beta]);
  step 0 is the action now, the others the actions 0.5 s apart after it.
* **Speed head**: the current speed from the image feature alone (TCP's auxiliary task).

* **RL heads** (``rl_latent_dim`` > 0): linear maps of ``j`` onto the RL expert's latent (its
  features extractor's output) and onto its value, which TCP's feature and value losses pull
  them towards.

``forward(rgb_front, speed, goal, command)`` -> ``waypoints`` (B, steps, 2), ``beta``,
``speed`` (B,), ``features`` (B, hidden), and with the RL heads ``rl_latent`` (B,
rl_latent_dim) and ``rl_value`` (B,); ``action_mean(beta)`` is the actions in [-1, 1].
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
import torch.nn.functional as F
from torch import nn

from cat_gym.presets import PRESETS
from cat_gym.sensors.camera import check_rig, make_rig
from policies.config_checks import check_crop_top, check_known_fields, check_positive_ints
from policies.resnet import RESNET_BLOCKS, STEMS, ResNet
from policies.teacher import NUM_COMMANDS

TCP_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"crop_top": 14, "encoder_width": 64, "encoder_depth": "resnet34", "encoder_stem": "conv7", "encoder_stages": 4,
              "hidden_dim": 256, "measurement_dim": 128},
    "cpu": {"crop_top": 10, "encoder_width": 16, "encoder_depth": "resnet10", "encoder_stem": "patch4", "encoder_stages": 3,
            "hidden_dim": 128, "measurement_dim": 64},
}
"""Widths per size preset; the image size is the preset's camera size."""
WIDE_RIG = {"fov_deg": 100.0}
"""TCP's front camera: 100 degrees wide (the default rig's other settings)."""
SPEED_SCALE = 12.0
"""Speed is fed as speed / 12 m/s (TCP's)."""


@dataclass(frozen=True)
class TcpConfig:
    """Everything that fixes the TCP-like model and the observation it reads (a checkpoint's ``model_config``)."""

    preset: str = "cpu"
    camera_size: tuple[int, int] = (160, 90)
    camera_rig: dict | None = None
    """The env's camera rig overrides (default ``WIDE_RIG``); only the front camera is read."""
    crop_top: int = 10
    encoder_width: int = 16
    encoder_depth: str = "resnet10"
    encoder_stem: str = "patch4"
    encoder_stages: int = 3
    hidden_dim: int = 128
    measurement_dim: int = 64
    steps: int = 4
    """Waypoints of the trajectory branch (0.5 s apart) and control steps of the control branch."""
    rl_latent_dim: int = 0
    """Width of the RL expert's latent that a linear head predicts from ``j``, beside a head for its value (TCP's feature
    and value losses; 0: no RL heads)."""
    brake_head: ClassVar[bool] = False
    """No brake classifier (the scene-log trainers ask)."""

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset={self.preset!r} is invalid: expected one of {tuple(PRESETS)}")
        object.__setattr__(self, "camera_size", tuple(int(v) for v in self.camera_size))
        object.__setattr__(self, "camera_rig", dict(WIDE_RIG) if self.camera_rig is None else dict(self.camera_rig))
        check_rig(self.camera_rig)
        check_positive_ints(self, ("encoder_width", "hidden_dim", "measurement_dim", "steps"))
        if not isinstance(self.rl_latent_dim, int) or isinstance(self.rl_latent_dim, bool) or self.rl_latent_dim < 0:
            raise ValueError(f"rl_latent_dim={self.rl_latent_dim!r} is invalid: expected an int >= 0")
        if self.steps > 4:
            raise ValueError(f"steps={self.steps} is invalid: the logs give the action now and 3 future ones (at most 4)")
        height = self.camera_size[1]
        check_crop_top(self.crop_top, height)
        if self.encoder_depth not in RESNET_BLOCKS or self.encoder_stem not in STEMS or self.encoder_stages not in (1, 2, 3, 4):
            raise ValueError(f"encoder {self.encoder_depth!r}/{self.encoder_stem!r}/{self.encoder_stages!r} is invalid: depth one of "
                             f"{tuple(RESNET_BLOCKS)}, stem one of {STEMS}, stages 1-4")

    @classmethod
    def from_preset(cls, preset: str = "cpu", **overrides: Any) -> TcpConfig:
        if preset not in TCP_PRESETS:
            raise ValueError(f"preset={preset!r} is invalid: expected one of {tuple(TCP_PRESETS)}")
        check_known_fields(cls, overrides, "tcp")
        return cls(**{"preset": preset, "camera_size": tuple(PRESETS[preset]["camera_size"]), **TCP_PRESETS[preset], **overrides})

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TcpConfig:
        check_known_fields(cls, values, "tcp", " in the checkpoint")
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["camera_size"] = list(self.camera_size)
        return out

    def env_settings(self) -> dict[str, Any]:
        """Env settings whose camera observations this model reads (``CatUrban-Student-v0``)."""
        return {"camera_size": tuple(self.camera_size), "camera_rig": dict(self.camera_rig)}

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` keyword arguments that render this model's camera images."""
        return {"observation": "student", "preset": self.preset, **self.env_settings()}

    def cameras(self):
        return make_rig(self.camera_size, self.camera_rig)


def action_mean(beta: torch.Tensor) -> torch.Tensor:
    """(..., 2 actions) in [-1, 1]: the mean of each Beta (``beta[..., 0]`` alpha, ``[..., 1]`` beta) mapped from [0, 1]."""
    return 2.0 * beta[..., 0] / (beta[..., 0] + beta[..., 1]) - 1.0


class Tcp(nn.Module):
    """The TCP-like model (see the module docstring)."""

    def __init__(self, cfg: TcpConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or TcpConfig()
        self.encoder = ResNet(3, cfg.encoder_width, cfg.encoder_depth, stem_pool=True, stem=cfg.encoder_stem, stages=cfg.encoder_stages)
        channels = self.encoder.widths[-1]
        hidden, meas = cfg.hidden_dim, cfg.measurement_dim
        self.measurement = nn.Sequential(nn.Linear(1 + 2 + NUM_COMMANDS, meas), nn.ReLU(inplace=True),
                                         nn.Linear(meas, meas), nn.ReLU(inplace=True))
        self.joint = nn.Sequential(nn.Linear(channels + meas, hidden), nn.ReLU(inplace=True))
        self.traj_gru = nn.GRUCell(4, hidden)
        self.traj_out = nn.Linear(hidden, 2)
        self.attention_query = nn.Linear(hidden, channels)
        self.ctrl_in = nn.Sequential(nn.Linear(channels + meas, hidden), nn.ReLU(inplace=True))
        self.ctrl_gru = nn.GRUCell(hidden, hidden)
        self.beta_head = nn.Linear(hidden, 4)
        self.speed_head = nn.Sequential(nn.Linear(channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 1))
        self.latent_head = nn.Linear(hidden, cfg.rl_latent_dim) if cfg.rl_latent_dim else None
        self.value_head = nn.Linear(hidden, 1) if cfg.rl_latent_dim else None

    def forward(self, rgb_front: torch.Tensor, speed: torch.Tensor, goal: torch.Tensor, command: torch.Tensor) -> dict[str, torch.Tensor]:
        cfg = self.cfg
        b = rgb_front.shape[0]
        width, height = cfg.camera_size
        if tuple(rgb_front.shape[1:]) != (3, height, width):
            raise ValueError(f"rgb_front must be (B, 3, {height}, {width}) for camera_size={cfg.camera_size}, got {tuple(rgb_front.shape)}")
        speed = speed.reshape(b, -1).float()
        if speed.shape[1] != 1 or tuple(goal.shape) != (b, 2) or tuple(command.shape) != (b,):
            raise ValueError(f"speed (B,) or (B, 1), goal (B, 2) and command (B,) expected, got {tuple(speed.shape)}, "
                             f"{tuple(goal.shape)}, {tuple(command.shape)}")
        fmap = self.encoder(rgb_front[:, :, cfg.crop_top :].contiguous())[-1]  # (B, C, h, w)
        cells = fmap.flatten(2).transpose(1, 2).float()  # (B, hw, C)
        pooled = cells.mean(1)
        goal = goal.float()
        meas = self.measurement(torch.cat([speed / SPEED_SCALE, goal, F.one_hot(command.long(), NUM_COMMANDS).float()], 1))
        j = self.joint(torch.cat([pooled, meas], 1))
        h, point, points, hiddens = j, goal.new_zeros(b, 2), [], []
        for _ in range(cfg.steps):
            h = self.traj_gru(torch.cat([point, goal], 1), h)
            point = point + self.traj_out(h)
            points.append(point)
            hiddens.append(h)
        c, betas = j, []
        scale = 1.0 / math.sqrt(cells.shape[-1])
        for h_traj in hiddens:
            weights = torch.softmax(torch.einsum("bc,bnc->bn", self.attention_query(h_traj), cells) * scale, dim=1)
            attended = torch.einsum("bn,bnc->bc", weights, cells)
            c = self.ctrl_gru(self.ctrl_in(torch.cat([attended, meas], 1)), c)
            betas.append(F.softplus(self.beta_head(c)).view(b, 2, 2) + 1.0)
        out = {"waypoints": torch.stack(points, 1), "beta": torch.stack(betas, 1), "speed": self.speed_head(pooled).squeeze(1),
               "features": j}
        if self.latent_head is not None:
            out["rl_latent"] = self.latent_head(j)
            out["rl_value"] = self.value_head(j).squeeze(1)
        return out
