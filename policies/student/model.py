"""The CaT student: three cameras -> BEV features shaped like the teacher's -> the teacher's planner.

The model of DESIGN section 5 (CaT's ``cat/cat_planner.py`` in REFERENCE.md), in two
sizes (``STUDENT_PRESETS``):

1. **Image encoder**, shared by the three cameras (stacked along the batch): the
   first three stages of a ``policies.resnet.ResNet`` (strides 4, 8, 16) over each
   image with its top ``crop_top`` rows (sky) cut. ``paper``: ResNet-34-shaped on
   480x270; ``cpu``: one block per stage, widths 16-32-64, on 160x90.
2. **Alignment** (``alignment``), one ``AlignmentLayer`` per level: learned BEV queries
   plus learned positional embeddings on the grid of the teacher's feature map of that
   level; deformable self-attention among the queries; deformable cross-attention into
   the image features of the level's stride at reference points that are each
   camera's projection of the cell's ground point (``policies.student.geometry``,
   fixed by the rig, so buffers), with a validity mask per camera; a feed-forward
   block; LayerNorms after each. Written in plain torch with ``grid_sample``
   (``DeformableAttention``). Without alignment (the ablation) each level's image features
   of the three cameras side by side are average-pooled straight onto the grid.
3. **BEV stages**: residual blocks (``BasicBlock``) whose three outputs have exactly the
   shapes of the teacher's three distilled maps (``Teacher.feature_shapes``): level 1 a
   block on the aligned level-1 map, levels 2 and 3 a strided block on the previous
   level plus the aligned map of their own level, then a block.
4. **The teacher's planner** (``policies.teacher.PlannerParts``): the last BEV map pooled,
   speed and goal fused, six command branches of GRUs, the command head and the brake
   classifier.
5. **Segmentation heads**, one per level: a 1x1 convolution to ``SEG_CLASSES`` upsampled
   (bilinear) to ``seg_grid`` (the ground truth is ``policies.losses.bev_segmentation``).
6. **Distillation modules** T_i (``adapters``, used by the loss only): per level,
   bilinear upsampling by ``adapter_upsample`` then ``adapter_layers[i]``
   conv3x3-BN-ReLU layers, whose output is compared with the teacher's map upsampled
   alike (CaT: 4, 6, 8 layers).

``forward(rgb_left, rgb_front, rgb_right, speed, goal)`` returns the teacher's dict
(``waypoints``, ``first_pass``, ``refinements``, ``command_logits``, ``brake_logit``,
``embedding``, ``features``: the three BEV maps) plus ``seg_logits`` (one
(B, classes, seg_grid, seg_grid) per level).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cat_gym.presets import PRESETS
from cat_gym.sensors.camera import check_rig, make_rig
from policies.config_checks import check_crop_top, check_known_fields, check_positive_ints
from policies.resnet import RESNET_BLOCKS, STEMS, BasicBlock, ResNet
from policies.student.geometry import reference_points
from policies.teacher import PlannerParts, Teacher, TeacherConfig

SEG_CLASSES = ("none", "road", "lane_marking", "route", "green_light", "red_light", "vehicle", "pedestrian")
"""The segmentation classes, in rising priority: a cell shows the highest-priority class it holds."""

STUDENT_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"crop_top": 46, "encoder_width": 64, "encoder_depth": "resnet34", "encoder_stem": "conv7", "heads": 8, "points": 8,
              "ffn_mult": 2, "seg_grid": 48, "adapter_layers": (4, 6, 8), "adapter_upsample": 2},
    "cpu": {"crop_top": 10, "encoder_width": 16, "encoder_depth": "resnet10", "encoder_stem": "patch4", "heads": 4, "points": 4,
            "ffn_mult": 2, "seg_grid": 24, "adapter_layers": (1, 1, 1), "adapter_upsample": 1},
}
"""Widths per size preset; the BEV grids and widths, and the planner's, come from the teacher's config."""


@dataclass(frozen=True)
class StudentConfig:
    """Everything that fixes the student's architecture and the observation it reads (a checkpoint's ``model_config``)."""

    preset: str = "cpu"
    """The size preset these values came from."""
    camera_size: tuple[int, int] = (160, 90)
    """(width, height) of each camera image."""
    camera_rig: dict | None = None
    """Overrides of the default camera rig (the env setting ``camera_rig``); the reference points follow it."""
    crop_top: int = 10
    """Rows cut from the top of each image before the encoder (sky and far buildings)."""
    encoder_width: int = 16
    """Channels of the encoder's first stage (then twice and four times that)."""
    encoder_depth: str = "resnet10"
    """Blocks per encoder stage (``policies.resnet.RESNET_BLOCKS``; the first three stages are used)."""
    encoder_stem: str = "patch4"
    bev_size: int = 96
    """The teacher's BEV: its size and resolution fix the region the BEV grids cover."""
    pixels_per_meter: float = 2.5
    feature_shapes: tuple[tuple[int, int, int], ...] = ((32, 12, 12), (64, 6, 6), (128, 3, 3))
    """(C, H, W) of the three BEV maps: the teacher's ``feature_shapes``."""
    alignment: bool = True
    """The IPM alignment (False: the ablation that pools image features straight onto the BEV grids)."""
    heads: int = 4
    points: int = 4
    """Sampling points per head, per camera (cross-attention) and per query (self-attention)."""
    ffn_mult: int = 2
    seg_grid: int = 24
    adapter_layers: tuple[int, ...] = (1, 1, 1)
    adapter_upsample: int = 1
    hidden_dim: int = 64
    speed_dim: int = 32
    goal_dim: int = 32
    command_dim: int = 16
    cast_hidden: int = 64
    refine_iterations: int = 2
    brake_head: bool = True

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f"preset={self.preset!r} is invalid: expected one of {tuple(PRESETS)}")
        object.__setattr__(self, "camera_size", tuple(int(v) for v in self.camera_size))
        object.__setattr__(self, "feature_shapes", tuple(tuple(int(v) for v in s) for s in self.feature_shapes))
        object.__setattr__(self, "adapter_layers", tuple(int(v) for v in self.adapter_layers))
        check_rig(self.camera_rig)
        check_positive_ints(self, ("encoder_width", "heads", "points", "ffn_mult", "seg_grid", "adapter_upsample", "hidden_dim",
                                   "speed_dim", "goal_dim", "command_dim", "cast_hidden", "refine_iterations", "bev_size"))
        width, height = self.camera_size
        check_crop_top(self.crop_top, height)
        if (height - self.crop_top) % 16 or width % 16:
            raise ValueError(f"the cropped image ({width} x {height - self.crop_top}) must be a multiple of 16 px both ways "
                             "(the encoder's stride-16 map tiles it exactly)")
        if self.encoder_depth not in RESNET_BLOCKS:
            raise ValueError(f"encoder_depth={self.encoder_depth!r} is invalid: expected one of {tuple(RESNET_BLOCKS)}")
        if self.encoder_stem not in STEMS:
            raise ValueError(f"encoder_stem={self.encoder_stem!r} is invalid: expected one of {STEMS}")
        if len(self.feature_shapes) != 3 or len(self.adapter_layers) != 3 or any(v < 0 for v in self.adapter_layers):
            raise ValueError("feature_shapes and adapter_layers need one entry per level (3), adapter layers >= 0")
        for c, h, w in self.feature_shapes:
            if h != w or self.bev_size % h or c % self.heads:
                raise ValueError(f"feature shape {(c, h, w)} is invalid: square, dividing bev_size={self.bev_size}, channels a multiple of heads")
        for name in ("alignment", "brake_head"):
            if type(getattr(self, name)) is not bool:
                raise ValueError(f"{name}={getattr(self, name)!r} is invalid: expected True or False")

    @classmethod
    def for_teacher(cls, teacher: TeacherConfig, preset: str | None = None, **overrides: Any) -> StudentConfig:
        """The student of a size preset (default the teacher's) distilled from a teacher of config ``teacher``:
        its BEV region, feature shapes and planner widths are the teacher's. ValueError names unknown fields."""
        preset = preset or teacher.preset
        if preset not in STUDENT_PRESETS:
            raise ValueError(f"preset={preset!r} is invalid: expected one of {tuple(STUDENT_PRESETS)}")
        check_known_fields(cls, overrides, "student")
        planner = {name: getattr(teacher, name) for name in ("hidden_dim", "speed_dim", "goal_dim", "command_dim", "cast_hidden",
                                                            "refine_iterations", "brake_head")}
        values = {"preset": preset, "camera_size": tuple(PRESETS[preset]["camera_size"]), "bev_size": teacher.bev_size,
                  "pixels_per_meter": float(teacher.pixels_per_meter), "feature_shapes": tuple(Teacher(teacher).feature_shapes()),
                  **STUDENT_PRESETS[preset], **planner}
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> StudentConfig:
        check_known_fields(cls, values, "student", " in the checkpoint")
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["camera_size"] = list(self.camera_size)
        out["feature_shapes"] = [list(s) for s in self.feature_shapes]
        out["adapter_layers"] = list(self.adapter_layers)
        return out

    def env_settings(self) -> dict[str, Any]:
        """Env settings whose camera observations this model reads (``CatUrban-Student-v0``)."""
        out: dict[str, Any] = {"camera_size": tuple(self.camera_size)}
        if self.camera_rig is not None:
            out["camera_rig"] = dict(self.camera_rig)
        return out

    def dataset_settings(self) -> dict[str, Any]:
        """``SceneLogDataset`` keyword arguments that render this model's camera images."""
        return {"observation": "student", "preset": self.preset, "camera_size": tuple(self.camera_size), "camera_rig": self.camera_rig}

    def cameras(self):
        """The rig (``cat_gym.sensors.camera.make_rig``) at this model's image size."""
        return make_rig(self.camera_size, self.camera_rig)


def deformable_sample(value: torch.Tensor, locations: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted bilinear samples of value maps: the core of deformable attention.

    ``value``: (B, V, H, C, h, w) per-head value maps of V views (cameras, or 1 for the
    BEV itself); ``locations``: (B, Q, H, V, P, 2) sampling points in ``grid_sample``'s
    normalised ``(x, y)`` (``align_corners=False``, zeros outside); ``weights``: (B, Q, H, V, P).
    Returns (B, Q, H * C): for each query and head, the sum over views and points of the
    weight times the bilinear sample.
    """
    b, v, heads, c, h, w = value.shape
    q, p = locations.shape[1], locations.shape[4]
    grid = locations.permute(0, 3, 2, 1, 4, 5).reshape(b * v * heads, q, p, 2)
    samples = F.grid_sample(value.reshape(b * v * heads, c, h, w), grid.to(value.dtype), mode="bilinear", padding_mode="zeros",
                            align_corners=False)  # (b v H, C, Q, P)
    samples = samples.reshape(b, v, heads, c, q, p)
    wts = weights.permute(0, 3, 2, 1, 4).unsqueeze(3).to(samples.dtype)  # (B, V, H, 1, Q, P)
    return (samples * wts).sum(dim=(1, 5)).permute(0, 3, 1, 2).reshape(b, q, heads * c)


def masked_softmax(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Softmax over the last dimension of ``logits`` among the entries ``mask`` (broadcast) allows; all zeros where it
    allows none. Written out (max, exp, sum): torch's softmax over a last dimension this short (4-12) was 3 times slower
    here."""
    logits = logits.masked_fill(~mask, float("-inf"))
    peak = logits.detach().amax(-1, keepdim=True).clamp_min(torch.finfo(logits.dtype).min)
    e = (logits - peak).exp()
    return e / e.sum(-1, keepdim=True).clamp_min(torch.finfo(logits.dtype).tiny)


class DeformableAttention(nn.Module):
    """Deformable attention (Zhu et al.'s, as BEVFormer uses it) from queries into ``views`` value maps.

    Each query predicts, per head, ``points`` offsets (in cells of the value map) around
    its reference point in each view and a weight per (view, point), softmax-normalised
    over the views and points where it is valid; the samples' weighted sum goes through
    an output projection. The reference points (Q, V, 2, normalised) and their validity
    (Q, V) are fixed (the rig's geometry), so each view samples only the queries that see
    it: the same result as sampling every view with the invalid ones weighted 0
    (``deformable_sample``), at the cost of the valid pairs alone (at the ``cpu`` level 1,
    125 of 432). ``forward(query (B, Q, D), value_maps (B, V, Dv, h, w))`` -> (B, Q, D); a
    query that sees no view gets the output projection's bias alone.
    """

    def __init__(self, dim: int, value_dim: int, reference: torch.Tensor, valid: torch.Tensor, heads: int, points: int):
        super().__init__()
        views = int(reference.shape[1])
        self.dim, self.views, self.heads, self.points = dim, views, heads, points
        self.register_buffer("reference", torch.as_tensor(reference, dtype=torch.float32).clone(), persistent=False)
        self.register_buffer("valid", torch.as_tensor(valid, dtype=torch.bool).clone(), persistent=False)
        for v in range(views):
            self.register_buffer(f"seen_by_{v}", torch.nonzero(self.valid[:, v]).flatten(), persistent=False)
        self.value_proj = nn.Conv2d(value_dim, dim, 1)
        self.offsets = nn.Linear(dim, heads * views * points * 2)
        self.weights = nn.Linear(dim, heads * views * points)
        self.out_proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.offsets.weight)
        # start each head's points on a ring of radius 1 cell in its own direction (Deformable DETR's initialisation)
        angles = torch.arange(heads, dtype=torch.float32) * (2.0 * math.pi / heads)
        ring = torch.stack([angles.cos(), angles.sin()], -1)  # (H, 2)
        scale = torch.arange(1, points + 1, dtype=torch.float32).view(1, 1, points, 1) * 0.5
        bias = (ring.view(heads, 1, 1, 2) * scale).expand(heads, views, points, 2)
        with torch.no_grad():
            self.offsets.bias.copy_(bias.reshape(-1))
        nn.init.zeros_(self.weights.weight)
        nn.init.zeros_(self.weights.bias)

    def sampling(self, query: torch.Tensor, w: int, h: int) -> tuple[torch.Tensor, torch.Tensor]:
        """(locations (B, Q, H, V, P, 2), weights (B, Q, H, V, P)) of each query on value maps of w x h cells."""
        b, q, _ = query.shape
        v, p = self.views, self.points
        cell = torch.tensor([2.0 / w, 2.0 / h], dtype=query.dtype, device=query.device)
        locations = self.reference.view(1, q, 1, v, 1, 2).to(query.dtype) + self.offsets(query).view(b, q, self.heads, v, p, 2) * cell
        logits = self.weights(query).view(b, q, self.heads, v * p).float()
        mask = self.valid.view(1, q, 1, v, 1).expand(1, q, 1, v, p).reshape(1, q, 1, v * p)
        return locations, masked_softmax(logits, mask).view(b, q, self.heads, v, p)

    def forward(self, query: torch.Tensor, value_maps: torch.Tensor) -> torch.Tensor:
        b, q, _ = query.shape
        heads, c = self.heads, self.dim // self.heads
        h, w = value_maps.shape[-2], value_maps.shape[-1]
        value = self.value_proj(value_maps.flatten(0, 1)).reshape(b, self.views, heads, c, h, w)
        locations, weights = self.sampling(query, w, h)
        out = value.new_zeros(b, heads, c, q)
        for v in range(self.views):
            index = getattr(self, f"seen_by_{v}")
            n = int(index.numel())
            if n == 0:
                continue
            grid = locations[:, index, :, v].transpose(1, 2).reshape(b * heads, n, self.points, 2)
            samples = F.grid_sample(value[:, v].reshape(b * heads, c, h, w), grid.to(value.dtype), mode="bilinear",
                                    padding_mode="zeros", align_corners=False)  # (B H, C, n, P)
            wts = weights[:, index, :, v].transpose(1, 2).reshape(b * heads, 1, n, self.points).to(samples.dtype)
            out = out.index_add(3, index, (samples * wts).sum(-1).view(b, heads, c, n).to(out.dtype))
        return self.out_proj(out.permute(0, 3, 1, 2).reshape(b, q, heads * c))


class AlignmentLayer(nn.Module):
    """One level of the IPM alignment: BEV queries (+ positional embeddings) on a ``grid x grid`` map,
    deformable self-attention, deformable cross-attention into the cameras' features, a feed-forward
    block, each residual and followed by a LayerNorm. ``forward(image_maps (B, N, Ci, h, w))`` -> (B, D, grid, grid)."""

    def __init__(self, dim: int, image_dim: int, grid: int, reference: np.ndarray, valid: np.ndarray, heads: int, points: int, ffn_mult: int):
        super().__init__()
        self.dim, self.grid = dim, grid
        cells = grid * grid
        self.queries = nn.Parameter(torch.randn(cells, dim) * 0.02)
        self.positions = nn.Parameter(torch.randn(cells, dim) * 0.02)
        centres = (torch.arange(grid, dtype=torch.float32) + 0.5) * (2.0 / grid) - 1.0
        gy, gx = torch.meshgrid(centres, centres, indexing="ij")
        self_reference = torch.stack([gx, gy], -1).reshape(cells, 1, 2)
        self.self_attention = DeformableAttention(dim, dim, self_reference, torch.ones(cells, 1, dtype=torch.bool), heads, points)
        self.cross_attention = DeformableAttention(dim, image_dim, torch.as_tensor(reference), torch.as_tensor(valid), heads, points)
        self.ffn = nn.Sequential(nn.Linear(dim, ffn_mult * dim), nn.ReLU(inplace=True), nn.Linear(ffn_mult * dim, dim))
        self.norms = nn.ModuleList([nn.LayerNorm(dim) for _ in range(3)])

    def forward(self, image_maps: torch.Tensor) -> torch.Tensor:
        b = image_maps.shape[0]
        q = self.queries.unsqueeze(0).expand(b, -1, -1)
        pos = self.positions.unsqueeze(0)
        bev = (q + pos).transpose(1, 2).reshape(b, 1, self.dim, self.grid, self.grid)
        q = self.norms[0](q + self.self_attention(q + pos, bev))
        q = self.norms[1](q + self.cross_attention(q + pos, image_maps))
        q = self.norms[2](q + self.ffn(q))
        return q.transpose(1, 2).reshape(b, self.dim, self.grid, self.grid)


class PooledProjection(nn.Module):
    """The no-alignment ablation's level: a 1x1 projection of the cameras' features side by side,
    average-pooled onto the ``grid x grid`` map. ``forward(image_maps (B, N, Ci, h, w))`` -> (B, D, grid, grid)."""

    def __init__(self, dim: int, image_dim: int, grid: int):
        super().__init__()
        self.proj = nn.Conv2d(image_dim, dim, 1)
        self.grid = grid

    def forward(self, image_maps: torch.Tensor) -> torch.Tensor:
        b, n, c, h, w = image_maps.shape
        side_by_side = image_maps.permute(0, 2, 3, 1, 4).reshape(b, c, h, n * w)
        return F.adaptive_avg_pool2d(self.proj(side_by_side), self.grid)


def distillation_module(channels: int, layers: int, upsample: int) -> nn.Module:
    """T_i of CaT's feature loss: bilinear upsampling by ``upsample`` then ``layers`` conv3x3-BN-ReLU (identity when 0)."""
    parts: list[nn.Module] = [nn.Upsample(scale_factor=upsample, mode="bilinear", align_corners=False)] if upsample > 1 else []
    for _ in range(layers):
        parts += [nn.Conv2d(channels, channels, 3, padding=1, bias=False), nn.BatchNorm2d(channels), nn.ReLU(inplace=True)]
    return nn.Sequential(*parts)


class Student(PlannerParts, nn.Module):
    """The CaT student (see the module docstring)."""

    def __init__(self, cfg: StudentConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or StudentConfig()
        self.encoder = ResNet(3, cfg.encoder_width, cfg.encoder_depth, stem_pool=True, stem=cfg.encoder_stem, stages=3)
        self.encoder = self.encoder.to(memory_format=torch.channels_last)
        cameras = cfg.cameras()
        levels = []
        for (dim, grid, _), image_dim in zip(cfg.feature_shapes, self.encoder.widths):
            if cfg.alignment:
                reference, valid = reference_points(cameras, grid, cfg.bev_size, cfg.pixels_per_meter, cfg.crop_top)
                levels.append(AlignmentLayer(dim, image_dim, grid, reference, valid, cfg.heads, cfg.points, cfg.ffn_mult))
            else:
                levels.append(PooledProjection(dim, image_dim, grid))
        self.levels = nn.ModuleList(levels)
        (c1, _, _), (c2, _, _), (c3, _, _) = cfg.feature_shapes
        self.bev_stages = nn.ModuleList([
            BasicBlock(c1, c1),
            nn.ModuleList([BasicBlock(c1, c2, stride=2), BasicBlock(c2, c2)]),
            nn.ModuleList([BasicBlock(c2, c3, stride=2), BasicBlock(c3, c3)]),
        ])
        self.build_planner(cfg, c3)
        self.seg_heads = nn.ModuleList([nn.Conv2d(c, len(SEG_CLASSES), 1) for c, _, _ in cfg.feature_shapes])
        self.adapters = nn.ModuleList([distillation_module(c, n, cfg.adapter_upsample) for (c, _, _), n in zip(cfg.feature_shapes, cfg.adapter_layers)])

    def encode(self, rgb_left: torch.Tensor, rgb_front: torch.Tensor, rgb_right: torch.Tensor) -> list[torch.Tensor]:
        """The encoder's three maps of the three cameras: [(B, 3, C_l, h_l, w_l)] for strides 4, 8, 16."""
        cfg = self.cfg
        width, height = cfg.camera_size
        images = torch.stack([rgb_left, rgb_front, rgb_right], dim=1)
        if images.ndim != 5 or tuple(images.shape[2:]) != (3, height, width):
            raise ValueError(f"each camera image must be (B, 3, {height}, {width}) for camera_size={cfg.camera_size}, got "
                             f"{tuple(rgb_left.shape)}, {tuple(rgb_front.shape)}, {tuple(rgb_right.shape)}")
        b = images.shape[0]
        x = images[:, :, :, cfg.crop_top :].reshape(b * 3, 3, height - cfg.crop_top, width).contiguous()
        return [m.reshape(b, 3, *m.shape[1:]) for m in self.encoder(x)]

    def forward(self, rgb_left: torch.Tensor, rgb_front: torch.Tensor, rgb_right: torch.Tensor, speed: torch.Tensor,
                goal: torch.Tensor) -> dict[str, Any]:
        b = rgb_left.shape[0]
        speed = speed.reshape(b, -1).float()
        if speed.shape[1] != 1:
            raise ValueError(f"speed must be (B,) or (B, 1) m/s, got {tuple(speed.shape)}")
        if tuple(goal.shape) != (b, 2):
            raise ValueError(f"goal must be (B, 2) metres in the ego frame, got {tuple(goal.shape)}")
        image_maps = self.encode(rgb_left, rgb_front, rgb_right)
        aligned = [level(m) for level, m in zip(self.levels, image_maps)]
        f1 = self.bev_stages[0](aligned[0])
        f2 = self.bev_stages[1][1](self.bev_stages[1][0](f1) + aligned[1])
        f3 = self.bev_stages[2][1](self.bev_stages[2][0](f2) + aligned[2])
        features = [f1, f2, f3]
        grid = self.cfg.seg_grid
        seg = [F.interpolate(head(f), size=(grid, grid), mode="bilinear", align_corners=False) for head, f in zip(self.seg_heads, features)]
        return {**self.plan(f3, speed, goal.float()), "features": features, "seg_logits": seg}
