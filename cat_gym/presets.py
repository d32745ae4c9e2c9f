"""The two size presets of DESIGN section 5: ``paper`` (CaT's sizes) and ``cpu``.

Environments read the observation sizes from here (``gym.make(id, preset="cpu")``);
models add their widths to the same names.
"""

from __future__ import annotations

PRESETS: dict[str, dict] = {
    "paper": {"camera_size": (480, 270), "bev_size": 192, "pixels_per_meter": 5.0},
    "cpu": {"camera_size": (160, 90), "bev_size": 96, "pixels_per_meter": 2.5},
}
"""Observation sizes per preset. The ``cpu`` BEV covers the same 38.4 m square."""

BEV_EGO_OFFSET_FRACTION = 40.0 / 192.0
"""The ego sits this fraction of the BEV height above its bottom edge (40 px at 192)."""


def bev_ego_offset_px(bev_size: int) -> int:
    return int(round(BEV_EGO_OFFSET_FRACTION * bev_size))
