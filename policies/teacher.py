"""The privileged teacher: a ResNet-18 over the BEV and command-conditional GRU waypoint heads.

The model of CaT's teacher (``cat/teacher_planner.py``, after LAV's planner), in two
sizes (``TEACHER_PRESETS``) and for the four BEV channel sets of CaT's Table 1
(``bev_channels``: ``basic``, ``history``, ``forecast``, ``full``; only the number of
input channels changes):

1. A ResNet-18 (``policies.resnet``) over the BEV, uint8 scaled to [0, 1] inside
   the model. Its stages 2, 3 and 4 are the three feature maps the student is
   distilled on. Stage 4 is averaged over space into a vector.
2. The ego speed and the goal (ego frame) each go through a small MLP; the BEV
   vector and both embeddings are fused by a linear layer into ``hidden_dim``.
3. For each of the six commands a branch of two GRUs:

   * the first pass: a GRU (hidden ``cast_hidden``) fed the fused feature and the
     branch's command embedding at each of the 10 steps; a linear layer gives
     each step's displacement and their cumulative sum the waypoints;
   * the refinement: a GRU (hidden ``hidden_dim``, started from the fused feature)
     fed each waypoint and the goal, whose linear output corrects the waypoints;
     it is applied ``refine_iterations`` times, each on the previous result
     (residual, as CaT's planner).

   Each branch is given its own command's embedding, never the observed command,
   so branch ``c`` always answers "where would I drive if told ``c``": the
   observed command only selects a branch (behaviour cloning, the agent), and the
   student can be distilled on all six branches.
4. A command-prediction head on the fused feature (logits of the six commands;
   CaT applies a sigmoid and trains it with binary cross-entropy).
5. A brake classifier (``brake_head``; CaT's student has one, REFERENCE.md): a small
   MLP on the pooled BEV vector alone, not on the fused feature, so that it cannot
   answer "brake" from the ego speed (a standing car stays standing). Trained on
   whether the expert's target speed is zero (``policies.losses.brake_labels``); the
   agent brakes when it says so, whatever the waypoints say. Checkpoints made before
   it existed load without it (``LEGACY_MODEL_SETTINGS``).

Feature maps (``Teacher.feature_shapes``), channels x height x width:

| preset | BEV | stage 2 | stage 3 | stage 4 |
|---|---|---|---|---|
| ``paper`` | 192 px, 5 px/m | 128 x 24 x 24 | 256 x 12 x 12 | 512 x 6 x 6 (CaT's) |
| ``cpu`` | 96 px, 2.5 px/m | 32 x 12 x 12 | 64 x 6 x 6 | 128 x 3 x 3 |

Both cover the same 38.4 m square, so one cell of a stage is the same ground at
both presets (stage 2: 1.6 m, stage 3: 3.2 m, stage 4: 6.4 m at ``paper``, twice
that at ``cpu``).

Waypoints are ego-frame metres (x forward, y left), 10 points 0.25 s apart
(DESIGN section 5), the labels of ``cat_gym.data``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from cat_gym.presets import PRESETS
from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS
from policies.config_checks import check_known_fields, check_positive_ints
from policies.resnet import RESNET_BLOCKS, STEMS, ResNet

NUM_COMMANDS = 6
"""0 LEFT, 1 RIGHT, 2 STRAIGHT, 3 LANEFOLLOW, 4 CHANGELANELEFT, 5 CHANGELANERIGHT."""
NUM_WAYPOINTS = 10
POSITION_SCALE_M = 10.0
"""Goal and waypoint inputs of the GRUs are divided by this (metres -> about unit size)."""
SPEED_SCALE_MPS = 10.0
"""The speed input is divided by this."""

TEACHER_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"base_width": 64, "stem": "conv7", "stem_pool": True, "depth": "resnet18", "hidden_dim": 512, "speed_dim": 128, "goal_dim": 64,
              "command_dim": 32, "cast_hidden": 64, "refine_iterations": 5, "brake_head": True},
    "cpu": {"base_width": 16, "stem": "patch4", "stem_pool": True, "depth": "resnet10", "hidden_dim": 64, "speed_dim": 32, "goal_dim": 32,
            "command_dim": 16, "cast_hidden": 64, "refine_iterations": 2, "brake_head": True},
}
"""Model widths per size preset (the observation sizes are ``cat_gym.presets.PRESETS``).
``paper`` is CaT's ResNet-18 (64 base channels, a 512-d stage 4) with CaT's 64-unit
first-pass GRUs and 5 refinement passes; ``cpu`` is the same network a quarter as
wide on a BEV of half the resolution (about 1 M parameters: 0.7 M in the ResNet),
trained in well under an hour on 2 cores."""


@dataclass(frozen=True)
class TeacherConfig:
    """Everything that fixes the teacher's architecture and the observation it reads.

    Stored in checkpoints as a plain dict (``as_dict``), so that an agent builds the
    matching env (``bev_channels``, ``bev_size``, ``pixels_per_meter``) from a checkpoint alone.
    """

    preset: str = "cpu"
    """The size preset these values came from (``paper`` or ``cpu``)."""
    bev_channels: str = "full"
    """BEV channel set: basic (5), history (15), forecast (20), full (21)."""
    bev_size: int = 96
    """BEV height and width, pixels."""
    pixels_per_meter: float = 2.5
    base_width: int = 16
    """Channels of the ResNet's first stage (stage k has base_width * 2**(k-1))."""
    stem_pool: bool = True
    """Max pool after a ``conv7`` stem (ResNet's own layout)."""
    stem: str = "patch4"
    """The ResNet's stem (``policies.resnet.STEMS``): ``conv7`` (He et al.'s 7x7 stride-2
    convolution and max pool) or ``patch4`` (a 4x4 stride-4 convolution: the same grid)."""
    depth: str = "resnet10"
    """The ResNet's blocks per stage (``policies.resnet.RESNET_BLOCKS``): ``resnet18`` (CaT's) or ``resnet10``."""
    hidden_dim: int = 128
    """Fused feature: the refinement GRUs' hidden size and the command head's input."""
    speed_dim: int = 32
    goal_dim: int = 32
    command_dim: int = 16
    """Size of the command embedding given to each branch."""
    cast_hidden: int = 64
    """Hidden size of the first-pass GRUs."""
    refine_iterations: int = 3
    """Refinement passes (each applies the branch's refinement GRU once more)."""
    brake_head: bool = True
    """A brake classifier on the pooled BEV vector (module docstring, item 5)."""

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset={self.preset!r} is invalid: expected one of {tuple(PRESETS)}")
        if self.bev_channels not in BEV_CHANNEL_PRESETS:
            raise ValueError(f"bev_channels={self.bev_channels!r} is invalid: expected one of {tuple(BEV_CHANNEL_PRESETS)}")
        check_positive_ints(self, ("bev_size", "base_width", "hidden_dim", "speed_dim", "goal_dim", "command_dim", "cast_hidden",
                                   "refine_iterations"))
        if self.bev_size < 32:
            raise ValueError(f"bev_size={self.bev_size!r} is invalid: expected at least 32 px")
        if not isinstance(self.pixels_per_meter, (int, float)) or isinstance(self.pixels_per_meter, bool) or not self.pixels_per_meter > 0:
            raise ValueError(f"pixels_per_meter={self.pixels_per_meter!r} is invalid: expected a number > 0")
        if self.stem not in STEMS:
            raise ValueError(f"stem={self.stem!r} is invalid: expected one of {STEMS}")
        if self.depth not in RESNET_BLOCKS:
            raise ValueError(f"depth={self.depth!r} is invalid: expected one of {tuple(RESNET_BLOCKS)}")
        for name in ("stem_pool", "brake_head"):
            if type(getattr(self, name)) is not bool:
                raise ValueError(f"{name}={getattr(self, name)!r} is invalid: expected True or False")

    @classmethod
    def from_preset(cls, preset: str = "cpu", bev_channels: str = "full", **overrides: Any) -> TeacherConfig:
        """The config of a size preset (observation sizes from ``PRESETS``, widths from
        ``TEACHER_PRESETS``), with ``overrides`` of any field; ValueError names unknown fields."""
        if preset not in TEACHER_PRESETS:
            raise ValueError(f"preset={preset!r} is invalid: expected one of {tuple(TEACHER_PRESETS)}")
        check_known_fields(cls, overrides, "teacher")
        values = {"preset": preset, "bev_channels": bev_channels, "bev_size": PRESETS[preset]["bev_size"],
                  "pixels_per_meter": float(PRESETS[preset]["pixels_per_meter"]), **TEACHER_PRESETS[preset]}
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> TeacherConfig:
        """Inverse of ``as_dict`` (a checkpoint's ``model_config``, with the settings it
        predates from ``LEGACY_MODEL_SETTINGS``); ValueError names unknown keys."""
        check_known_fields(cls, values, "teacher", " in the checkpoint")
        return cls(**{**LEGACY_MODEL_SETTINGS, **values})

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def in_channels(self) -> int:
        return len(BEV_CHANNEL_PRESETS[self.bev_channels])

    def env_settings(self) -> dict[str, Any]:
        """Env settings whose ``bev`` observation this model reads (``CatUrban-Teacher-v0``)."""
        return {"bev_channels": self.bev_channels, "bev_size": self.bev_size, "pixels_per_meter": float(self.pixels_per_meter)}

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` keyword arguments that render this model's ``bev``."""
        return {"observation": "teacher", "preset": self.preset, **self.env_settings()}


LEGACY_MODEL_SETTINGS: dict[str, Any] = {"brake_head": False, "stem": "conv7", "depth": "resnet18"}
"""What models made before a setting existed had: their checkpoints' ``model_config`` lacks it."""


class GroupedGRU(nn.Module):
    """``groups`` independent GRUs (PyTorch's ``nn.GRU`` equations, one layer) run side by side.

    The six command branches each own their GRUs; stepping them together as batched
    matrix products costs one small kernel per step instead of six.

    ``forward(inputs, h0, steps=None)``: ``inputs`` (T, G, B, I), steps first, or (G, B, I)
    fed at each of ``steps`` steps (its input gates computed once), and ``h0`` (G, B, H)
    -> the hidden states (T, G, B, H). Steps come first so that each step's gates and
    state are contiguous blocks: along a later axis, splitting and stacking them (and
    their gradients) were strided copies of the whole tensor.
    """

    def __init__(self, groups: int, input_size: int, hidden_size: int):
        super().__init__()
        self.groups, self.input_size, self.hidden_size = groups, input_size, hidden_size
        self.weight_ih = nn.Parameter(torch.empty(groups, input_size, 3 * hidden_size))
        self.weight_hh = nn.Parameter(torch.empty(groups, hidden_size, 3 * hidden_size))
        self.bias_ih = nn.Parameter(torch.empty(groups, 1, 3 * hidden_size))
        self.bias_hh = nn.Parameter(torch.empty(groups, 1, 3 * hidden_size))
        bound = hidden_size ** -0.5  # nn.GRU's initialisation
        for weight in self.parameters():
            nn.init.uniform_(weight, -bound, bound)

    def forward(self, inputs: torch.Tensor, h0: torch.Tensor, steps: int | None = None) -> torch.Tensor:
        if inputs.ndim == 3:
            if steps is None:
                raise ValueError("a (G, B, I) input is fed at every step: give the number of steps")
            return self.recur([torch.baddbmm(self.bias_ih, inputs, self.weight_ih)] * int(steps), h0)
        # the input gates of every step at once: only the recurrence is sequential
        return self.recur(torch.matmul(inputs, self.weight_ih) + self.bias_ih, h0)

    def recur(self, gates: torch.Tensor | list[torch.Tensor], h0: torch.Tensor) -> torch.Tensor:
        """The recurrence on precomputed input gates (T, G, B, 3H) (``x W_ih + b_ih``) from ``h0`` (G, B, H) -> (T, G, B, H)."""
        if isinstance(gates, torch.Tensor):
            gates = gates.unbind(0)  # unbind, not indexing: each index's backward would fill a zero tensor of the whole input
        h = h0
        out = []
        for gi in gates:
            i_r, i_z, i_n = gi.chunk(3, dim=-1)
            h_r, h_z, h_n = torch.baddbmm(self.bias_hh, h, self.weight_hh).chunk(3, dim=-1)
            r = torch.sigmoid(i_r + h_r)
            z = torch.sigmoid(i_z + h_z)
            n = torch.tanh(i_n + r * h_n)
            h = n + z * (h - n)  # (1 - z) * n + z * h
            out.append(h)
        return torch.stack(out)


class GroupedLinear(nn.Module):
    """``groups`` independent linear layers: (..., G, B, I) -> (..., G, B, O) (group ``g`` maps slice ``g``)."""

    def __init__(self, groups: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(groups, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(groups, 1, out_features))
        bound = in_features ** -0.5  # nn.Linear's initialisation
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.matmul(x, self.weight) + self.bias


class WaypointHead(nn.Module):
    """The six command branches, each of two GRUs (first pass and refinement), run side by side.

    ``forward(feature, goal)``: the fused feature (B, hidden_dim) and the goal (B, 2)
    metres -> first passes (B, 6, 10, 2) and refinements (R, B, 6, 10, 2), metres.
    Branch ``c`` reads command ``c``'s embedding (see the module docstring).
    """

    def __init__(self, cfg: TeacherConfig):
        super().__init__()
        self.command_embedding = nn.Embedding(NUM_COMMANDS, cfg.command_dim)
        self.cast_gru = GroupedGRU(NUM_COMMANDS, cfg.hidden_dim + cfg.command_dim, cfg.cast_hidden)
        self.cast_out = GroupedLinear(NUM_COMMANDS, cfg.cast_hidden, 2)
        self.refine_gru = GroupedGRU(NUM_COMMANDS, 4, cfg.hidden_dim)
        self.refine_out = GroupedLinear(NUM_COMMANDS, cfg.hidden_dim, 2)
        self.refine_iterations = cfg.refine_iterations
        self.cast_hidden = cfg.cast_hidden

    def forward(self, feature: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        batch = feature.shape[0]
        commands = self.command_embedding.weight.unsqueeze(1).expand(-1, batch, -1)  # (6, B, command_dim)
        branch_input = torch.cat([feature.unsqueeze(0).expand(NUM_COMMANDS, -1, -1), commands], dim=2)
        out = self.cast_gru(branch_input, feature.new_zeros(NUM_COMMANDS, batch, self.cast_hidden), steps=NUM_WAYPOINTS)  # (10, 6, B, H)
        first = torch.cumsum(self.cast_out(out), dim=0)  # (10, 6, B, 2)
        h0 = feature.unsqueeze(0).expand(NUM_COMMANDS, -1, -1)
        # the refinement reads (waypoint, goal) / POSITION_SCALE_M: the goal's share of its input
        # gates is the same at every step and pass, and the waypoint's is two multiply-adds
        # (a matrix product over 2 inputs is mostly overhead)
        gru = self.refine_gru
        goal_gates = torch.baddbmm(gru.bias_ih, (goal / POSITION_SCALE_M).unsqueeze(0).expand(NUM_COMMANDS, -1, -1), gru.weight_ih[:, 2:])
        w_x, w_y = (gru.weight_ih[:, k : k + 1] / POSITION_SCALE_M for k in (0, 1))  # (6, 1, 3H)
        waypoints, refined = first, []
        for _ in range(self.refine_iterations):
            gates = torch.addcmul(torch.addcmul(goal_gates, waypoints[..., 0:1], w_x), waypoints[..., 1:2], w_y)  # (10, 6, B, 3H)
            waypoints = waypoints + self.refine_out(gru.recur(gates, h0))
            refined.append(waypoints)
        # (10, 6, B, 2) -> (B, 6, 10, 2)
        return first.permute(2, 1, 0, 3), torch.stack(refined).permute(0, 3, 2, 1, 4)


class PlannerParts:
    """What follows the BEV features in the teacher, and in the student shaped like it (a mixin of an ``nn.Module``).

    ``build_planner(cfg, bev_dim)`` adds the speed and goal MLPs, the fusing layer, the
    six-branch ``WaypointHead``, the command head and (``cfg.brake_head``) the brake
    classifier, reading the widths of ``cfg`` (any config with ``TeacherConfig``'s planner
    fields); ``plan(bev_map, speed, goal)`` runs them on the last BEV feature map (B, C, h, w),
    averaged over space, and returns the ``forward`` dict of ``Teacher`` without ``features``.
    """

    def build_planner(self, cfg, bev_dim: int) -> None:
        self.speed_mlp = nn.Sequential(nn.Linear(1, cfg.speed_dim), nn.ReLU(inplace=True), nn.Linear(cfg.speed_dim, cfg.speed_dim), nn.ReLU(inplace=True))
        self.goal_mlp = nn.Sequential(nn.Linear(2, cfg.goal_dim), nn.ReLU(inplace=True), nn.Linear(cfg.goal_dim, cfg.goal_dim), nn.ReLU(inplace=True))
        self.fuse = nn.Sequential(nn.Linear(bev_dim + cfg.speed_dim + cfg.goal_dim, cfg.hidden_dim), nn.ReLU(inplace=True))
        self.head = WaypointHead(cfg)
        self.command_head = nn.Linear(cfg.hidden_dim, NUM_COMMANDS)
        self.brake_mlp = (nn.Sequential(nn.Linear(bev_dim, cfg.hidden_dim), nn.ReLU(inplace=True), nn.Linear(cfg.hidden_dim, 1))
                          if cfg.brake_head else None)

    def plan(self, bev_map: torch.Tensor, speed: torch.Tensor, goal: torch.Tensor) -> dict[str, Any]:
        pooled = bev_map.mean(dim=(2, 3))
        feature = self.fuse(torch.cat([pooled, self.speed_mlp(speed / SPEED_SCALE_MPS), self.goal_mlp(goal / POSITION_SCALE_M)], dim=1))
        first, refinements = self.head(feature, goal)
        out = {"waypoints": refinements[-1], "first_pass": first, "refinements": refinements,
               "command_logits": self.command_head(feature), "embedding": feature}
        if self.brake_mlp is not None:
            out["brake_logit"] = self.brake_mlp(pooled).squeeze(1)
        return out


class Teacher(PlannerParts, nn.Module):
    """CaT's privileged teacher (see the module docstring).

    ``forward(bev, speed, goal)``:

    * ``bev``: (B, C, H, W) uint8 (0-255, as the env gives it) or float already in
      [0, 1]; C, H, W as the config's ``in_channels`` and ``bev_size``;
    * ``speed``: (B,) or (B, 1) m/s;
    * ``goal``: (B, 2) ego frame, metres.

    Returns a dict:

    * ``waypoints``: (B, 6, 10, 2) the last refinement of each command's branch, metres;
    * ``first_pass``: (B, 6, 10, 2) each branch's first pass;
    * ``refinements``: (R, B, 6, 10, 2) every refinement pass (R = ``refine_iterations``);
    * ``command_logits``: (B, 6) command prediction (sigmoid gives probabilities);
    * ``brake_logit``: (B,) the brake classifier (sigmoid: probability that the expert
      would brake); only with ``brake_head``;
    * ``features``: [stage 2, stage 3, stage 4] BEV feature maps for distillation,
      shapes ``feature_shapes()`` (the table of the module docstring);
    * ``embedding``: (B, hidden_dim) the fused feature.
    """

    def __init__(self, cfg: TeacherConfig | None = None):
        super().__init__()
        self.cfg = cfg or TeacherConfig()
        cfg = self.cfg
        # channels-last convolutions train about 1.7 times faster on CPU (oneDNN's preferred layout)
        self.backbone = ResNet(cfg.in_channels, cfg.base_width, cfg.depth, stem_pool=cfg.stem_pool, stem=cfg.stem).to(memory_format=torch.channels_last)
        self.build_planner(cfg, self.backbone.widths[-1])

    def feature_shapes(self) -> list[tuple[int, int, int]]:
        """(C, H, W) of the three feature maps ``forward`` returns, for this config's BEV size."""
        size = self.cfg.bev_size
        if self.cfg.stem == "patch4":
            size = size // 4
        else:
            size = (size + 1) // 2  # stem conv, stride 2
            if self.cfg.stem_pool:
                size = (size + 1) // 2
        shapes = []
        for k, width in enumerate(self.backbone.widths):
            if k > 0:
                size = (size + 1) // 2
            shapes.append((width, size, size))
        return shapes[1:]

    def _check_inputs(self, bev: torch.Tensor, speed: torch.Tensor, goal: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.cfg
        expected = (cfg.in_channels, cfg.bev_size, cfg.bev_size)
        if bev.ndim != 4 or tuple(bev.shape[1:]) != expected:
            raise ValueError(f"bev must be (B, {expected[0]}, {expected[1]}, {expected[2]}) for bev_channels={cfg.bev_channels!r} at "
                             f"{cfg.bev_size} px, got {tuple(bev.shape)}")
        batch = bev.shape[0]
        speed = speed.reshape(batch, -1)
        if speed.shape[1] != 1:
            raise ValueError(f"speed must be (B,) or (B, 1) m/s, got {tuple(speed.shape)}")
        if tuple(goal.shape) != (batch, 2):
            raise ValueError(f"goal must be (B, 2) metres in the ego frame, got {tuple(goal.shape)}")
        return bev if bev.dtype == torch.uint8 else bev.float(), speed.float(), goal.float()

    def forward(self, bev: torch.Tensor, speed: torch.Tensor, goal: torch.Tensor) -> dict[str, Any]:
        x, speed, goal = self._check_inputs(bev, speed, goal)
        stages = self.backbone(x)
        return {**self.plan(stages[-1], speed, goal), "features": stages[1:]}


def select_command(per_command: torch.Tensor, command: torch.Tensor) -> torch.Tensor:
    """The branch of each sample's command: ``per_command`` (..., B, 6, T, 2) and ``command`` (B,) -> (..., B, T, 2)."""
    command = command.long().reshape(-1)
    if per_command.shape[-3] != NUM_COMMANDS or per_command.shape[-4] != command.shape[0]:
        raise ValueError(f"expected (..., B, {NUM_COMMANDS}, T, 2) branches for {command.shape[0]} commands, got {tuple(per_command.shape)}")
    index = command.view(-1, 1, 1, 1).expand(-1, 1, per_command.shape[-2], per_command.shape[-1])
    index = index.expand(*per_command.shape[:-4], *index.shape) if per_command.ndim > 4 else index
    return torch.gather(per_command, -3, index).squeeze(-3)
