"""Colour picture of a BEV for videos and ``render_mode="rgb_array"``."""

from __future__ import annotations

import numpy as np

from cat_gym.sensors.bev_layout import BEV_CHANNEL_PRESETS

BACKGROUND_RGB = (0, 0, 0)
ROAD_RGB = (40, 40, 40)
ROUTE_RGB = (130, 130, 130)
LANE_MARK_RGB = (255, 0, 255)
VEHICLE_RGB = (30, 90, 255)
PEDESTRIAN_RGB = (120, 210, 255)
LIGHT_RGB = {80: (0, 220, 0), 170: (255, 220, 0), 255: (255, 0, 0)}
FORECAST_RGB = (150, 60, 220)
ATTENTION_RGB = (255, 140, 0)

_HISTORY_ALPHA = (0.25, 0.45, 0.7, 1.0)
"""Opacity of the history frames, oldest first."""
_FORECAST_ALPHA = (0.8, 0.65, 0.5, 0.38, 0.25)
"""Opacity of the forecasts, nearest first."""


def _paint(image: np.ndarray, mask: np.ndarray, rgb: tuple[int, int, int], alpha: float = 1.0) -> None:
    if alpha >= 1.0:
        image[mask] = rgb
    else:
        image[mask] = np.rint((1.0 - alpha) * image[mask] + alpha * np.asarray(rgb, np.float64)).astype(np.uint8)


def colorize_bev(bev_full: np.ndarray, channels: str = "full") -> np.ndarray:
    """(C, H, W) uint8 BEV to an (H, W, 3) uint8 RGB picture.

    ``bev_full`` holds the channels of the ``channels`` preset (the full 21 by
    default). Layers are painted back to front: road, route, lane marks, stop
    lines, forecasts (farthest faintest), vehicles and pedestrians (oldest
    faintest), attention on top.
    """
    indices = BEV_CHANNEL_PRESETS[channels]
    bev = np.asarray(bev_full)
    if bev.ndim != 3 or bev.shape[0] != len(indices):
        raise ValueError(f"expected ({len(indices)}, H, W) for channels={channels!r}, got {bev.shape}")
    layer = {full: bev[i] for i, full in enumerate(indices)}
    image = np.empty(bev.shape[1:] + (3,), np.uint8)
    image[:] = BACKGROUND_RGB
    if 0 in layer:
        _paint(image, layer[0] > 0, ROAD_RGB)
    if 1 in layer:
        _paint(image, layer[1] > 0, ROUTE_RGB)
    if 2 in layer:
        _paint(image, layer[2] >= 200, LANE_MARK_RGB)
        _paint(image, (layer[2] > 0) & (layer[2] < 200), LANE_MARK_RGB, 0.6)
    for f in range(4):
        lights = layer.get(11 + f)
        if lights is not None:
            for value, rgb in LIGHT_RGB.items():
                _paint(image, lights == value, rgb, _HISTORY_ALPHA[f])
    for k in reversed(range(5)):
        if 15 + k in layer:
            _paint(image, layer[15 + k] > 0, FORECAST_RGB, _FORECAST_ALPHA[k])
    for first, rgb in ((3, VEHICLE_RGB), (7, PEDESTRIAN_RGB)):
        for f in range(4):
            if first + f in layer:
                _paint(image, layer[first + f] > 0, rgb, _HISTORY_ALPHA[f])
    if 20 in layer:
        _paint(image, layer[20] > 0, ATTENTION_RGB)
    return image
