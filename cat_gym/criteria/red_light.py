"""Running a red light: driving the front bumper over a stop line while it is red.

Rule: in a tick, the ego runs stop line ``i`` when the segment from the previous to
the current front-bumper point crosses the line's segment going forwards (from the
side behind the line to the side past it, along ``light_yaw``), the line is red, and
the ego heading is within 90 degrees of ``light_yaw``, i.e. the ego drives through
the line rather than across it or backwards. Because the far side is half-open
(a point exactly on the line counts as past it), one crossing is counted once, in
one tick; driving back behind the line and over it again counts again.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cat_gym.criteria.infraction import Infraction, make_infraction
from cat_gym.world.state import LIGHT_RED


class RunningRedLightTest:
    """Counts red stop lines crossed by the ego front bumper.

    Args:
        light_p0: (S, 2) one end of each stop line, world frame, metres.
        light_p1: (S, 2) other end of each stop line.
        light_yaw: (S,) direction of travel of the lane each stop line closes, radians.
    """

    def __init__(self, light_p0: np.ndarray, light_p1: np.ndarray, light_yaw: np.ndarray) -> None:
        self.light_p0 = np.asarray(light_p0, dtype=np.float64).reshape(-1, 2)
        self.light_p1 = np.asarray(light_p1, dtype=np.float64).reshape(-1, 2)
        self.light_yaw = np.asarray(light_yaw, dtype=np.float64).reshape(-1)
        if not (self.light_p0.shape[0] == self.light_p1.shape[0] == self.light_yaw.shape[0]):
            raise ValueError("light_p0, light_p1 and light_yaw must have the same length")
        self._direction = np.stack([np.cos(self.light_yaw), np.sin(self.light_yaw)], axis=-1)
        # Normal of each line, oriented along the direction of travel, so that the
        # signed distance is < 0 before the line and >= 0 once past it.
        edge = self.light_p1 - self.light_p0
        normal = np.stack([-edge[:, 1], edge[:, 0]], axis=-1)
        flip = np.einsum("sd,sd->s", normal, self._direction) < 0.0
        normal[flip] *= -1.0
        self._normal = normal
        self._midpoint = 0.5 * (self.light_p0 + self.light_p1)
        self._half_length = 0.5 * np.linalg.norm(self.light_p1 - self.light_p0, axis=1)
        self.reset()

    def reset(self) -> None:
        """Nothing is remembered between ticks; kept for a uniform criterion interface."""

    def update(
        self,
        t_s: float,
        ego_front_prev: np.ndarray,
        ego_front_now: np.ndarray,
        ego_yaw: float,
        light_state: np.ndarray,
    ) -> list[Infraction]:
        """Test the front bumper's motion during the last tick.

        Args:
            t_s: simulation time, seconds.
            ego_front_prev: (2,) front-bumper centre at the previous tick, world, metres.
            ego_front_now: (2,) front-bumper centre now, world, metres.
            ego_yaw: ego heading now, radians.
            light_state: (S,) uint8 state of each stop line now (0 green, 1 yellow, 2 red).

        Returns:
            One ``red_light`` record per stop line run, at the crossing point, with
            ``actor_id`` the stop line index.
        """
        if not (isinstance(light_state, np.ndarray) and light_state.dtype == np.uint8 and light_state.ndim == 1):
            light_state = np.ascontiguousarray(np.asarray(light_state).reshape(-1), dtype=np.uint8)
        if light_state.shape[0] != self.light_yaw.shape[0]:
            raise ValueError(f"light_state has {light_state.shape[0]} entries, expected {self.light_yaw.shape[0]}")
        if light_state.shape[0] == 0:
            return []
        prev = np.asarray(ego_front_prev, dtype=np.float64).reshape(2)
        now = np.asarray(ego_front_now, dtype=np.float64).reshape(2)
        hits, fractions = _red_crossings(prev, now, math.cos(ego_yaw), math.sin(ego_yaw), self.light_p0, self.light_p1, self._normal,
                                         self._direction, self._midpoint, self._half_length, light_state)
        if len(hits) == 0:
            return []
        records: list[Infraction] = []
        for i, fraction in zip(hits, fractions):
            point = prev + fraction * (now - prev)
            records.append(make_infraction("red_light", t_s, point[0], point[1], int(i)))
        return records


@numba.njit(cache=True)
def _red_crossings(prev, now, hx, hy, p0, p1, normal, direction, midpoint, half_length, light_state):
    """Red stop lines that the segment prev -> now crosses from behind while driving
    along them; returns their indices and the crossing fraction along the segment."""
    step = math.hypot(now[0] - prev[0], now[1] - prev[1])
    hits = np.empty(p0.shape[0], dtype=np.int64)
    fractions = np.empty(p0.shape[0])
    k = 0
    for i in range(p0.shape[0]):
        if light_state[i] != LIGHT_RED:
            continue
        reach = step + 1.0 + half_length[i]
        if (midpoint[i, 0] - now[0]) ** 2 + (midpoint[i, 1] - now[1]) ** 2 >= reach * reach:
            continue
        side_prev = (prev[0] - p0[i, 0]) * normal[i, 0] + (prev[1] - p0[i, 1]) * normal[i, 1]
        side_now = (now[0] - p0[i, 0]) * normal[i, 0] + (now[1] - p0[i, 1]) * normal[i, 1]
        if not (side_prev < 0.0 and side_now >= 0.0):
            continue
        if direction[i, 0] * hx + direction[i, 1] * hy <= 0.0:
            continue
        # the motion must cross the line segment itself, not its extension
        ex, ey = p1[i, 0] - p0[i, 0], p1[i, 1] - p0[i, 1]
        c_prev = ex * (prev[1] - p0[i, 1]) - ey * (prev[0] - p0[i, 0])
        c_now = ex * (now[1] - p0[i, 1]) - ey * (now[0] - p0[i, 0])
        mx, my = now[0] - prev[0], now[1] - prev[1]
        c_a = mx * (p0[i, 1] - prev[1]) - my * (p0[i, 0] - prev[0])
        c_b = mx * (p1[i, 1] - prev[1]) - my * (p1[i, 0] - prev[0])
        if c_prev * c_now > 0.0 or c_a * c_b > 0.0 or (c_prev == 0.0 and c_now == 0.0):
            continue
        hits[k] = i
        fractions[k] = side_prev / (side_prev - side_now)
        k += 1
    return hits[:k], fractions[:k]
