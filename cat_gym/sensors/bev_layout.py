"""The BEV's layout (DESIGN section 4): channel names, ``bev_channels`` presets, times and
drawing sizes, shared by the renderer (``cat_gym.sensors.bev``) and everything that reads a
BEV (envs, models, rules, datasets) without loading the renderer's compiled kernels.

The BEV is a stack of 0/255 masks (lights and lane marks use grey levels) in the
current ego frame: ``H = W = size_px`` pixels at ``pixels_per_meter``, the ego centre
at the horizontal centre, ``ego_offset_px`` above the bottom edge, facing up (ego x
forward is up in the image, ego y left is left). Channel order (fixed):

===== ==================================================================
0     drivable road (every lane: centre line +- width / 2)
1     desired route (polyline of the dense route ahead, ``ROUTE_WIDTH_M`` wide)
2     lane markings (255 solid, 120 broken; junction connectors have none)
3-6   vehicles at t = -1.5, -1.0, -0.5, 0 s (boxes x1; the ego is not drawn)
7-10  pedestrians at the same times (boxes x2, half extent at least 0.8 m)
11-14 stop lines at the same times (green 80, yellow 170, red 255)
15-19 vehicle forecasts at t = +0.5 ... +2.5 s (kinematic bicycle model)
20    entity attention: the current boxes of actors, and the red stop lines, that
      the ego's own bicycle rollout meets
===== ==================================================================

Pixel geometry: pixel ``(row, col)`` has its centre at image coordinates
``(row, col)``; the ego centre sits at ``(size - ego_offset - 0.5, size / 2 - 0.5)``,
so an ego-frame point ``(x, y)`` maps to ``row = size - ego_offset - 0.5 - ppm x``,
``col = size / 2 - 0.5 - ppm y``. A box covers the pixels whose centres lie in it.
"""

from __future__ import annotations

from cat_gym.world.state import MARK_BROKEN, MARK_SOLID, PEDESTRIAN_RADIUS_M

BEV_CHANNEL_NAMES = (
    "road",
    "route",
    "lane_markings",
    "vehicles_t-1.5",
    "vehicles_t-1.0",
    "vehicles_t-0.5",
    "vehicles_t0",
    "pedestrians_t-1.5",
    "pedestrians_t-1.0",
    "pedestrians_t-0.5",
    "pedestrians_t0",
    "lights_t-1.5",
    "lights_t-1.0",
    "lights_t-0.5",
    "lights_t0",
    "forecast_t+0.5",
    "forecast_t+1.0",
    "forecast_t+1.5",
    "forecast_t+2.0",
    "forecast_t+2.5",
    "attention",
)
"""Name of each channel of the full BEV, in order."""

BEV_CHANNEL_PRESETS = {
    "basic": (0, 2, 6, 10, 14),
    "history": tuple(range(15)),
    "forecast": tuple(range(20)),
    "full": tuple(range(21)),
}
"""``bev_channels`` presets: the full-BEV channel indices each one keeps, in order."""

HISTORY_INDICES = (-16, -11, -6, -1)
"""Snapshots of the history frames (t = -1.5, -1.0, -0.5, 0 s at 10 Hz), Roach's choice."""
FORECAST_TIMES_S = (0.5, 1.0, 1.5, 2.0, 2.5)
"""Times of the forecast channels 15-19."""
ATTENTION_SWEEP_S = 1.0
"""Over this first part of its rollout the ego also meets actors' current boxes."""

ROUTE_WIDTH_M = 3.0
ROUTE_MAX_POINTS = 80
"""At most this many route points (1 m apart) are drawn, as Roach does."""
LANE_MARK_WIDTH_M = 0.3
BROKEN_MARK_PERIOD_M = 6.0
"""A broken marking is painted over the first half of every period."""
STOP_LINE_WIDTH_M = 1.0
PEDESTRIAN_BOX_SCALE = 2.0
PEDESTRIAN_MIN_HALF_EXTENT_M = 0.8
PEDESTRIAN_HALF_EXTENT_M = max(PEDESTRIAN_MIN_HALF_EXTENT_M, PEDESTRIAN_BOX_SCALE * PEDESTRIAN_RADIUS_M)
"""Half extent of a pedestrian's BEV box: its radius x2, at least 0.8 m (Roach)."""
LIGHT_VALUES = (80, 170, 255)
"""Pixel value of a stop line by light state (LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED)."""
LANE_MARK_VALUES = {MARK_BROKEN: 120, MARK_SOLID: 255}
