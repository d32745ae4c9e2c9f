"""ResNet-18/34 written here (torchvision is not installed beside the CPU torch wheel).

The layout is He et al.'s (a 7x7 stride-2 stem, a 3x3 stride-2 max pool, four stages
of ``BasicBlock`` at strides 1, 2, 2, 2), with two knobs the presets need:

* ``base_width``: channels of the first stage (64 in the paper; the stages have
  ``base_width * (1, 2, 4, 8)`` channels), so a ``cpu`` model is the same network
  thinner;
* ``stem_pool``: the max pool after the stem; without it every stage keeps twice
  the resolution, so a 96 px ``cpu`` BEV gives the stage grids of a 192 px ``paper``
  BEV with the pool.

``forward`` returns the four stage outputs, because CaT distils the student on
intermediate maps of the teacher, not only on its pooled feature.
"""

from __future__ import annotations

import torch
from torch import nn

RESNET_BLOCKS: dict[str, tuple[int, int, int, int]] = {"resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}
"""Blocks per stage of the two depths used in CaT (ResNet-18 teacher, ResNet-34 student)."""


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


class ResNet(nn.Module):
    """A ResNet trunk without its classifier.

    Args:
        in_channels: input channels (21 for the full BEV, 3 for a camera).
        base_width: channels of stage 1; stage ``k`` has ``base_width * 2 ** (k - 1)``.
        depth: ``resnet18`` or ``resnet34``.
        stem_pool: keep the 3x3 stride-2 max pool after the stem.

    ``forward(x)`` on ``(B, in_channels, H, W)`` returns the four stage outputs
    ``[(B, w, H/s, W/s), (B, 2w, H/2s, W/2s), (B, 4w, H/4s, W/4s), (B, 8w, H/8s, W/8s)]``
    with ``w = base_width`` and ``s = 4`` with the stem pool, 2 without (sizes round up).
    """

    def __init__(self, in_channels: int, base_width: int = 64, depth: str = "resnet18", stem_pool: bool = True):
        super().__init__()
        if depth not in RESNET_BLOCKS:
            raise ValueError(f"depth={depth!r} is invalid: expected one of {tuple(RESNET_BLOCKS)}")
        if isinstance(in_channels, bool) or not isinstance(in_channels, int) or in_channels < 1:
            raise ValueError(f"in_channels must be a positive integer, got {in_channels!r}")
        if isinstance(base_width, bool) or not isinstance(base_width, int) or base_width < 1:
            raise ValueError(f"base_width must be a positive integer, got {base_width!r}")
        self.widths = tuple(base_width * 2**k for k in range(4))
        stem: list[nn.Module] = [nn.Conv2d(in_channels, base_width, 7, stride=2, padding=3, bias=False), nn.BatchNorm2d(base_width),
                                 nn.ReLU(inplace=True)]
        if stem_pool:
            stem.append(nn.MaxPool2d(3, stride=2, padding=1))
        self.stem = nn.Sequential(*stem)
        stages = []
        channels = base_width
        for k, (blocks, width) in enumerate(zip(RESNET_BLOCKS[depth], self.widths)):
            stride = 1 if k == 0 else 2
            layers = [BasicBlock(channels, width, stride)] + [BasicBlock(width, width) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*layers))
            channels = width
        self.stages = nn.ModuleList(stages)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        # zero-init the last norm of each residual branch: every block starts as the identity (Goyal et al.)
        for m in self.modules():
            if isinstance(m, BasicBlock):
                nn.init.zeros_(m.bn2.weight)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        out = []
        for stage in self.stages:
            x = stage(x)
            out.append(x)
        return out
