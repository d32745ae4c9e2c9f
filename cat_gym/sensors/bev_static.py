"""The static BEV channels (road, lane markings) of a town, rasterised once per (town,
pixels_per_meter) into town-sized images that every renderer of the process shares and
crops per step (``cat_gym.sensors.bev.BevRenderer``).

Road and lane marks are also packed into one code per pixel, so that one nearest-neighbour
``cv2.warpAffine`` crops both; the renderer's kernel unpacks them in place.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from cat_gym.sensors.bev_layout import BROKEN_MARK_PERIOD_M, LANE_MARK_VALUES, LANE_MARK_WIDTH_M
from cat_gym.world.state import MARK_BROKEN, MARK_SOLID, TownMap

# codes of the packed static raster: bit 0 road, bits 1-7 the lane mark, unpacked as
# road = (code & 1) * 255 and mark = (code & 0xFE) | (code >> 7), which vectorises
_CODE_BROKEN, _CODE_SOLID = 120, 254
assert LANE_MARK_VALUES[MARK_BROKEN] == _CODE_BROKEN and LANE_MARK_VALUES[MARK_SOLID] == _CODE_SOLID | (_CODE_SOLID >> 7)
assert _CODE_BROKEN & 0x81 == 0

_STATIC_MARGIN_M = 5.0
_SHIFT = 2
"""Fractional bits of the coordinates given to OpenCV for the static rasters (quarter pixels)."""


@dataclass(frozen=True)
class StaticLayers:
    """Town-sized rasters of the static BEV channels and their placement.

    A world point ``w = x + iy`` lies at town pixel ``pixels_per_meter * conj(w) +
    origin_px`` (real part column, imaginary part row, pixel centres at integers).
    """

    road: np.ndarray
    lane_markings: np.ndarray
    packed: np.ndarray
    """Both in one image, cropped with one warp: bit 0 road, the other bits the lane mark's
    value without its lowest bit (``_CODE_BROKEN``, ``_CODE_SOLID``); see ``_clear_and_split_static``."""
    origin_px: complex
    pixels_per_meter: float


_STATIC_CACHE: OrderedDict[tuple, StaticLayers] = OrderedDict()
STATIC_CACHE_BYTES = 768 * 2**20
"""The static rasters kept per process, least recently used dropped first (at least one): a process
that builds BEVs at many resolutions (a sweep, the fuzzer) would otherwise keep every raster."""


def static_layers(town: TownMap, pixels_per_meter: float) -> StaticLayers:
    """The static rasters of ``town``, built on first use and cached per process
    (``STATIC_CACHE_BYTES`` at most, least recently used dropped first).

    Keyed by the town's name, the resolution and a fingerprint of its lane geometry,
    so two different maps that share a name (tests) never share rasters.
    """
    key = (town.name, float(pixels_per_meter), town.fingerprint())
    layers = _STATIC_CACHE.get(key)
    if layers is None:
        layers = _build_static_layers(town, float(pixels_per_meter))
        _STATIC_CACHE[key] = layers
        while len(_STATIC_CACHE) > 1 and sum(_layers_bytes(v) for v in _STATIC_CACHE.values()) > STATIC_CACHE_BYTES:
            _STATIC_CACHE.popitem(last=False)
    else:
        _STATIC_CACHE.move_to_end(key)
    return layers


def _layers_bytes(layers: StaticLayers) -> int:
    return layers.road.nbytes + layers.lane_markings.nbytes + layers.packed.nbytes


def _lane_borders(town: TownMap, lane: int) -> tuple[np.ndarray, np.ndarray]:
    """Left and right border (n,) complex of one lane, world frame."""
    part = town.lane_slice(lane)
    points = town.lane_points[part]
    centre = points[:, 0] + 1j * points[:, 1]
    left_normal = 1j * np.exp(1j * town.lane_point_yaw[part])
    half_width = 0.5 * float(town.lane_width_m[lane])
    return centre + half_width * left_normal, centre - half_width * left_normal


def _to_fixed(points_px: np.ndarray) -> np.ndarray:
    """Complex pixel coordinates (...,) to OpenCV's fixed-point int32 (..., 2)."""
    pairs = np.stack([points_px.real, points_px.imag], axis=-1)
    return np.rint(pairs * float(1 << _SHIFT)).astype(np.int32)


def _build_static_layers(town: TownMap, ppm: float) -> StaticLayers:
    x_min, y_min, x_max, y_max = (float(v) for v in town.bounds)
    x0, y0 = x_min - _STATIC_MARGIN_M, y_max + _STATIC_MARGIN_M
    width = int(math.ceil((x_max + _STATIC_MARGIN_M - x0) * ppm)) + 1
    height = int(math.ceil((y0 - (y_min - _STATIC_MARGIN_M)) * ppm)) + 1
    origin = complex(-ppm * x0, ppm * y0)
    road = np.zeros((height, width), np.uint8)
    marks = np.zeros((height, width), np.uint8)

    broken_segments, solid_lines = [], []
    for lane in range(town.num_lanes):
        left, right = _lane_borders(town, lane)
        polygon = ppm * np.conj(np.concatenate([left, right[::-1]])) + origin
        # one call per lane: fillPoly's even-odd rule would cut holes where lanes overlap
        cv2.fillPoly(road, [_to_fixed(polygon)], 255, cv2.LINE_8, _SHIFT)
        if town.lane_junction[lane] >= 0:
            continue
        s = town.lane_point_s[town.lane_slice(lane)]
        for side, border in ((0, left), (1, right)):
            mark = int(town.lane_marks[lane, side])
            border_px = _to_fixed(ppm * np.conj(border) + origin)
            if mark == MARK_SOLID:
                solid_lines.append(border_px)
            elif mark == MARK_BROKEN:
                painted = np.flatnonzero(np.mod(s[:-1], BROKEN_MARK_PERIOD_M) < 0.5 * BROKEN_MARK_PERIOD_M)
                broken_segments.append(np.stack([border_px[painted], border_px[painted + 1]], axis=1))
    thickness = max(1, int(round(LANE_MARK_WIDTH_M * ppm)))
    if broken_segments:
        cv2.polylines(marks, np.concatenate(broken_segments), False, LANE_MARK_VALUES[MARK_BROKEN], thickness, cv2.LINE_8, _SHIFT)
    if solid_lines:
        # solid after broken: where a solid and a broken line share a border, solid wins
        cv2.polylines(marks, solid_lines, False, LANE_MARK_VALUES[MARK_SOLID], thickness, cv2.LINE_8, _SHIFT)
    broken, solid = LANE_MARK_VALUES[MARK_BROKEN], LANE_MARK_VALUES[MARK_SOLID]
    packed = (road > 0).astype(np.uint8) | np.where(marks == broken, _CODE_BROKEN, 0).astype(np.uint8)
    packed |= np.where(marks == solid, _CODE_SOLID, 0).astype(np.uint8)
    for image in (road, marks, packed):
        image.setflags(write=False)
    return StaticLayers(road=road, lane_markings=marks, packed=packed, origin_px=origin, pixels_per_meter=ppm)
