"""Compiled per-tick queries of the ego against all actors (criteria, reward).

Each query loops once over an actor array, so its cost is that of one numpy
operation, however many actors the town holds.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def _reaches(x: float, y: float, r: float, px: float, py: float) -> bool:
    """Whether (px, py) lies strictly within distance ``r`` of (x, y)."""
    dx = px - x
    dy = py - y
    return dx * dx + dy * dy < r * r


@numba.njit(cache=True)
def within(x: float, y: float, radius_m: float, xy: np.ndarray, extra_radius_m: np.ndarray) -> np.ndarray:
    """Indices of points ``xy`` (N, 2) within ``radius_m + extra_radius_m[i]`` of (x, y)."""
    n = xy.shape[0]
    out = np.empty(n, dtype=np.int64)
    k = 0
    for i in range(n):
        if _reaches(x, y, radius_m + extra_radius_m[i], xy[i, 0], xy[i, 1]):
            out[k] = i
            k += 1
    return out[:k]


@numba.njit(cache=True)
def any_within(x: float, y: float, radius_m: float, xy_a, extra_a, xy_b, extra_b, xy_c, extra_c) -> bool:
    """Whether any point of three point sets is within reach (see ``within``): one cheap
    call for the common tick where the ego touches nothing."""
    for xy, extra in ((xy_a, extra_a), (xy_b, extra_b), (xy_c, extra_c)):
        for i in range(xy.shape[0]):
            if _reaches(x, y, radius_m + extra[i], xy[i, 0], xy[i, 1]):
                return True
    return False


@numba.njit(cache=True)
def corridor_distance(x: float, y: float, yaw: float, xy: np.ndarray, half_width_m: float, range_m: float) -> float:
    """Distance ahead (m) to the nearest point of ``xy`` in the corridor in front of a
    vehicle at (x, y, yaw), ``half_width_m`` to each side; inf when none."""
    c, s = np.cos(yaw), np.sin(yaw)
    best = np.inf
    for i in range(xy.shape[0]):
        dx = xy[i, 0] - x
        dy = xy[i, 1] - y
        fx = c * dx + s * dy
        if fx <= 0.0 or fx >= range_m or fx >= best:
            continue
        if abs(-s * dx + c * dy) < half_width_m:
            best = fx
    return best


@numba.njit(cache=True)
def box_overlaps(box: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Separating-axis test of one rectangle (4, 2) against rectangles (N, 4, 2) -> (N,) bool.

    Same rule as ``geometry.boxes_overlap`` (touching counts), compiled for the
    per-tick collision test."""
    n = corners.shape[0]
    out = np.ones(n, dtype=np.bool_)
    for j in range(n):
        for which in range(2):
            poly = box if which == 0 else corners[j]
            for e in range(2):
                ax = -(poly[e + 1, 1] - poly[e, 1])
                ay = poly[e + 1, 0] - poly[e, 0]
                amin, amax, bmin, bmax = np.inf, -np.inf, np.inf, -np.inf
                for k in range(4):
                    pa = box[k, 0] * ax + box[k, 1] * ay
                    pb = corners[j, k, 0] * ax + corners[j, k, 1] * ay
                    amin, amax = min(amin, pa), max(amax, pa)
                    bmin, bmax = min(bmin, pb), max(bmax, pb)
                if amax < bmin or bmax < amin:
                    out[j] = False
    return out


@numba.njit(cache=True, nogil=True, _nrt=False)  # allocates nothing; see sensors/bev.py
def rects_overlap(ax, ay, ac, a_s, ahl, ahw, bx, by, bc, bs, bhl, bhw):
    """Separating-axis test of two rectangles (centre, heading cos/sin, half extents).

    The same answer as ``geometry.boxes_overlap`` on their corners; touching counts.
    """
    dx, dy = bx - ax, by - ay
    reach = ahl + ahw + bhl + bhw
    if dx * dx + dy * dy > reach * reach:
        return False
    rc = abs(bc * ac + bs * a_s)  # |cos| of the relative heading
    rs = abs(bs * ac - bc * a_s)  # |sin|
    return (
        abs(dx * ac + dy * a_s) <= ahl + bhl * rc + bhw * rs
        and abs(-dx * a_s + dy * ac) <= ahw + bhl * rs + bhw * rc
        and abs(dx * bc + dy * bs) <= bhl + ahl * rc + ahw * rs
        and abs(-dx * bs + dy * bc) <= bhw + ahl * rs + ahw * rc
    )


@numba.njit(cache=True)
def boxes_hit(ax, ay, ayaw, ahl, ahw, x, y, yaw, hl, hw):
    """Indices of the boxes (centres ``x, y``, headings ``yaw``, half extents ``hl, hw``,
    all (N,)) that overlap box ``a`` (touching counts, as in ``rects_overlap``)."""
    ac, a_s = math.cos(ayaw), math.sin(ayaw)
    out = np.empty(x.shape[0], np.int64)
    k = 0
    reach_a = ahl + ahw
    for i in range(x.shape[0]):
        dx, dy = x[i] - ax, y[i] - ay
        r = reach_a + hl[i] + hw[i]
        if dx * dx + dy * dy > r * r:
            continue
        if rects_overlap(ax, ay, ac, a_s, ahl, ahw, x[i], y[i], math.cos(yaw[i]), math.sin(yaw[i]), hl[i], hw[i]):
            out[k] = i
            k += 1
    return out[:k]
