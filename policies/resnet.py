"""ResNet-18/34 written here (torchvision is not installed beside the CPU torch wheel).

The layout is He et al.'s (a 7x7 stride-2 stem, a 3x3 stride-2 max pool, four stages
of ``BasicBlock`` at strides 1, 2, 2, 2), with two knobs the presets need:

* ``base_width``: channels of the first stage (64 in the paper; the stages have
  ``base_width * (1, 2, 4, 8)`` channels), so a ``cpu`` model is the same network
  thinner;
* ``stem_pool``: the max pool after the stem; without it every stage keeps twice
  the resolution, so a 96 px ``cpu`` BEV gives the stage grids of a 192 px ``paper``
  BEV with the pool;
* ``stem``: ``conv7`` (He et al.'s 7x7 stride-2 convolution) or ``patch4`` (a 4x4
  stride-4 convolution, space-to-depth then a linear map: the grid of ``conv7`` with
  the pool at a fraction of its arithmetic; no pool follows it);
* ``depth``: ``resnet18`` / ``resnet34`` (He et al.'s blocks per stage), or
  ``resnet10`` (one block per stage).

``forward`` returns the four stage outputs, because CaT distils the student on
intermediate maps of the teacher, not only on its pooled feature.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

RESNET_BLOCKS: dict[str, tuple[int, int, int, int]] = {"resnet10": (1, 1, 1, 1), "resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}
"""Blocks per stage: the two depths used in CaT (ResNet-18 teacher, ResNet-34 student) and a
one-block-per-stage trunk for the ``cpu`` presets."""
STEMS = ("conv7", "patch4")
"""``conv7``: 7x7 stride-2 convolution (then the optional max pool); ``patch4``: 4x4 stride-4 convolution."""


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and an identity (or 1x1 projection) shortcut."""

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + self.shortcut(x))


class PatchStem(nn.Module):
    """A 4x4 stride-4 convolution written as space-to-depth and one matrix product.

    (B, C, H, W) -> (B, out, H // 4, W // 4), channels-last in memory; a uint8 input
    (0-255) is scaled to [0, 1]. oneDNN's 4x4 convolution over 21 channels spent most
    of its time, forward and backward, reordering the input between layouts, and
    torch's uint8 -> float cast and a byte-wise permute cost several times what the
    matrix product does. So a uint8 input is cut into patches four bytes at a time
    (each row of a patch read as one int32), cast by numpy, and the 1/255 is applied
    to the 21 times smaller output.
    """

    def __init__(self, in_channels: int, out_channels: int, patch: int = 4):
        super().__init__()
        self.patch = patch
        self.proj = nn.Linear(in_channels * patch * patch, out_channels, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, channels, height, width = x.shape
        p = self.patch
        h, w = height // p, width // p
        x = x[:, :, : h * p, : w * p]
        if x.dtype != torch.uint8:
            patches = x.reshape(batch, channels, h, p, w, p).permute(0, 2, 4, 1, 3, 5).reshape(batch, h, w, channels * p * p)
            return self.proj(patches.float()).permute(0, 3, 1, 2)
        if p == 4 and x.is_contiguous() and not x.requires_grad:
            rows = x.view(torch.int32).reshape(batch, channels, h, p, w).permute(0, 2, 4, 1, 3).contiguous()
            patches = torch.from_numpy(rows.view(torch.uint8).reshape(batch, h, w, channels * p * p).numpy().astype(np.float32))
        else:
            patches = x.reshape(batch, channels, h, p, w, p).permute(0, 2, 4, 1, 3, 5).reshape(batch, h, w, channels * p * p).float()
        return self.proj(patches).mul_(1.0 / 255.0).permute(0, 3, 1, 2)


class ResNet(nn.Module):
    """A ResNet trunk without its classifier.

    Args:
        in_channels: input channels (21 for the full BEV, 3 for a camera).
        base_width: channels of stage 1; stage ``k`` has ``base_width * 2 ** (k - 1)``.
        depth: ``resnet10``, ``resnet18`` or ``resnet34``.
        stem_pool: keep the 3x3 stride-2 max pool after a ``conv7`` stem.
        stem: ``conv7`` or ``patch4`` (``STEMS``).
        stages: how many of the four stages to build (the student's image encoder keeps
            the first three: strides 4, 8 and 16).

    ``forward(x)`` on ``(B, in_channels, H, W)`` returns the four stage outputs
    ``[(B, w, H/s, W/s), (B, 2w, H/2s, W/2s), (B, 4w, H/4s, W/4s), (B, 8w, H/8s, W/8s)]``
    with ``w = base_width`` and ``s = 4`` with the stem pool or the ``patch4`` stem, 2 for
    ``conv7`` without the pool (sizes round up); the first ``stages`` of them.
    """

    def __init__(self, in_channels: int, base_width: int = 64, depth: str = "resnet18", stem_pool: bool = True, stem: str = "conv7",
                 stages: int = 4):
        super().__init__()
        if depth not in RESNET_BLOCKS:
            raise ValueError(f"depth={depth!r} is invalid: expected one of {tuple(RESNET_BLOCKS)}")
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels must be a positive integer, got {in_channels!r}")
        if isinstance(base_width, bool) or not isinstance(base_width, int) or base_width < 1:
            raise ValueError(f"base_width must be a positive integer, got {base_width!r}")
        if stem not in STEMS:
            raise ValueError(f"stem={stem!r} is invalid: expected one of {STEMS}")
        if isinstance(stages, bool) or stages not in (1, 2, 3, 4):
            raise ValueError(f"stages must be 1, 2, 3 or 4, got {stages!r}")
        self.widths = tuple(base_width * 2**k for k in range(stages))
        if stem == "patch4":
            layers: list[nn.Module] = [PatchStem(in_channels, base_width)]
        else:
            layers = [nn.Conv2d(in_channels, base_width, 7, stride=2, padding=3, bias=False)]
        layers += [nn.BatchNorm2d(base_width), nn.ReLU(inplace=True)]
        if stem_pool and stem == "conv7":
            layers.append(nn.MaxPool2d(3, stride=2, padding=1))
        self.stem = nn.Sequential(*layers)
        built = []
        channels = base_width
        for k, (blocks, width) in enumerate(zip(RESNET_BLOCKS[depth], self.widths)):
            stride = 1 if k == 0 else 2
            layers = [BasicBlock(channels, width, stride)] + [BasicBlock(width, width) for _ in range(blocks - 1)]
            built.append(nn.Sequential(*layers))
            channels = width
        self.stages = nn.ModuleList(built)
        for m in self.modules():
            if isinstance(m, nn.Conv2d) or (isinstance(m, nn.Linear) and isinstance(self.stem[0], PatchStem)):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # zero-init the last norm of each residual branch: every block starts as the identity (Goyal et al.)
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """``x`` float, or uint8 scaled to [0, 1] here (0-255, as the envs give images and BEVs)."""
        if not isinstance(self.stem[0], PatchStem):
            x = x.to(torch.float32).mul_(1.0 / 255.0) if x.dtype == torch.uint8 else x
            x = x.contiguous(memory_format=torch.channels_last)
        x = self.stem(x)
        out = []
        for stage in self.stages:
            x = stage(x)
            out.append(x)
        return out
