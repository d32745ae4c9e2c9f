"""Keep a BEV-driven agent's aim point near its route, read off the route channel of its own BEV.

Why: on longest6 (one repetition, with the guard) 28 of the eighth teacher's 53 vehicle
collisions came with the ego more than 1 m left of its route
(``results/teacher_guard/longest6_trace.jsonl``). Replays of routes 4, 7 and 13 showed
the same thing each time: approaching a sharp left bend, often slowly in a queue, the
chosen branch's waypoints turned left 5-10 m before the route did (aim waypoint 1-2 m
inside the bend, the last waypoint up to 3 m), and the car cut across the oncoming
lane into vehicles that had stopped for it there.

``RouteKeeper`` finds where the route crosses the circle through the controller's aim
point (route pixels whose centres lie within ``band_m`` of the aim point's distance
from the ego centre, the crossing nearest to the aim point) and, when the aim point
lies more than ``max_offset_m`` from that crossing's centre, moves the plan towards the
route by the difference: the aim waypoint and every later one by all of it, earlier
ones by a share that grows linearly to it (so the steps, and the speed the plan asks
for, hardly change). Everything else of the plan, its speed and its stops, stays the
model's. It reads nothing the agent does not observe, and needs a BEV with the route
channel (not ``basic``).
"""

from __future__ import annotations

import math

import numpy as np

from cat_gym.presets import bev_ego_offset_px
from cat_gym.sensors.bev_layout import ROUTE_WIDTH_M
from policies.bev_guard import ego_pixel, route_channel


class RouteKeeper:
    """Moves a plan whose aim point strays more than ``max_offset_m`` from the route back
    to that distance (see the module docstring).

    Args:
        bev_channels, bev_size, pixels_per_meter: the BEV the agent observes.
        max_offset_m: how far the aim point may lie from the route's centre line (m).
        band_m: half width of the ring of route pixels around the aim point's distance (m).
        min_aim_m: aim points closer to the ego than this are left alone (a standing plan).
    """

    def __init__(self, bev_channels: str, bev_size: int, pixels_per_meter: float, max_offset_m: float = 0.5,
                 band_m: float = 0.5, min_aim_m: float = 1.0):
        self._route = route_channel(bev_channels)
        if self._route is None:
            raise ValueError(f"the route keeper reads the BEV's route channel, which the {bev_channels!r} BEV does not have")
        for name, value, low in (("max_offset_m", max_offset_m, 0.0), ("band_m", band_m, 1e-6), ("min_aim_m", min_aim_m, 0.0)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < low:
                raise ValueError(f"{name}={value!r} is invalid: expected a finite number of metres >= {low:g}")
        self.max_offset_m, self.band_m, self.min_aim_m = float(max_offset_m), float(band_m), float(min_aim_m)
        self.size_px, self.pixels_per_meter = int(bev_size), float(pixels_per_meter)
        centre_row, centre_col = ego_pixel(self.size_px, bev_ego_offset_px(self.size_px))
        rows, cols = np.mgrid[0:self.size_px, 0:self.size_px]
        self._x = (centre_row - rows) / self.pixels_per_meter  # ego frame of every pixel centre: x forward
        self._y = (centre_col - cols) / self.pixels_per_meter  # y left
        self._r = np.hypot(self._x, self._y)

    def route_point(self, bev: np.ndarray, near_xy: np.ndarray) -> np.ndarray | None:
        """The centre (x, y) of the route where it crosses the circle through ``near_xy``
        (the crossing nearest to it), or None when the BEV shows no route there."""
        route = np.asarray(bev)[self._route]
        if route.shape != (self.size_px, self.size_px):
            raise ValueError(f"bev must be (C, {self.size_px}, {self.size_px}), got shape {np.shape(bev)}")
        px, py = float(near_xy[0]), float(near_xy[1])
        ring = (route > 0) & (np.abs(self._r - math.hypot(px, py)) <= self.band_m)
        if not ring.any():
            return None
        x, y = self._x[ring], self._y[ring]
        nearest = int(np.argmin((x - px) ** 2 + (y - py) ** 2))
        crossing = (x - x[nearest]) ** 2 + (y - y[nearest]) ** 2 <= ROUTE_WIDTH_M ** 2
        return np.array([x[crossing].mean(), y[crossing].mean()])

    def __call__(self, bev: np.ndarray, waypoints: np.ndarray, aim_index: int) -> tuple[np.ndarray, float | None]:
        """(plan, offset): ``waypoints`` (K, 2) moved so that waypoint ``aim_index`` lies at
        most ``max_offset_m`` from the route, and the aim point's distance from the
        route before the move (m; None where it was not measured: a standing plan, no
        route in sight). The input is not modified."""
        wp = np.array(waypoints, dtype=np.float64).reshape(-1, 2)
        if not 0 <= aim_index < len(wp):
            raise ValueError(f"aim_index={aim_index} is outside the plan's {len(wp)} waypoints")
        aim = wp[aim_index]
        if math.hypot(*aim) < self.min_aim_m:
            return wp, None
        centre = self.route_point(bev, aim)
        if centre is None:
            return wp, None
        offset = aim - centre
        distance = float(math.hypot(*offset))
        if distance > self.max_offset_m:
            shift = offset * (self.max_offset_m / distance - 1.0)
            share = np.minimum(1.0, np.arange(1, len(wp) + 1) / (aim_index + 1))
            wp = wp + share[:, None] * shift[None]
        return wp, distance
