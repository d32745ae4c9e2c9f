"""The ground of a town as a colour texture with mip levels, for the cameras.

The ground is flat, so what a camera sees of it is the town texture seen through a
homography. The texture is painted once per town and process (grass, sidewalks
with kerbs, asphalt with a little grain, lane markings, stop lines, zebra
crossings, building lots) at ``TEXTURE_PIXELS_PER_METER`` and then reduced by
``cv2.pyrDown`` (a Gaussian blur and a 2x subsampling per level): far pixels of a
camera read a coarse level, so lane marks near the horizon fade out instead of
flickering. The texture does not depend on the weather; the camera renderer
lights it.

Texel ``(row, col)`` of level ``l`` has its centre at world
``x = x0 + (col + 0.5) / s_l``, ``y = y_top - (row + 0.5) / s_l``, with
``s_l = TEXTURE_PIXELS_PER_METER / 2 ** l``.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from cat_gym.world.state import MARK_BROKEN, MARK_SOLID, STATIC_BUILDING, TownMap

TEXTURE_PIXELS_PER_METER = 8.0
MIP_LEVELS = 6
"""Levels 0..5: 8, 4, 2, 1, 0.5 and 0.25 px/m."""
MARGIN_M = 60.0
"""Grass painted around the town, so the horizon is not the texture's edge."""
BROKEN_PERIOD_M, BROKEN_PAINTED_M = 6.0, 3.0
MARK_WIDTH_M = 0.15
STOP_LINE_WIDTH_M = 0.4
ZEBRA_PERIOD_M, ZEBRA_STRIPE_M = 1.0, 0.5
KERB_WIDTH_M = 0.25
CACHE_TOWNS = 2
"""Textures kept per process (each is tens of MB); least recently used go first."""

GRASS_RGB = (78, 104, 58)
LOT_RGB = (112, 108, 100)
SIDEWALK_RGB = (150, 148, 142)
KERB_RGB = (185, 183, 176)
ASPHALT_RGB = (62, 63, 66)
MARK_RGB = (225, 225, 215)


@dataclass(frozen=True)
class TownTexture:
    """Colour mip pyramid of one town's ground, flattened for the compiled sampler."""

    texels: np.ndarray
    """(T,) uint8: every level's (rows, cols, 3) RGB image, one after the other."""
    meta: np.ndarray
    """(levels, 4) float64 per level: offset into ``texels``, rows, cols, texels per metre."""
    x0: float
    y_top: float

    @property
    def levels(self) -> int:
        return int(self.meta.shape[0])

    def level_image(self, level: int) -> np.ndarray:
        offset, rows, cols, _ = (int(v) for v in self.meta[level])
        return self.texels[offset : offset + rows * cols * 3].reshape(rows, cols, 3)


_CACHE: OrderedDict[tuple, TownTexture] = OrderedDict()


def town_texture(town: TownMap) -> TownTexture:
    """The texture of ``town``, painted on first use (about a second) and cached."""
    key = (town.name, town.fingerprint())
    texture = _CACHE.get(key)
    if texture is None:
        texture = _paint(town)
        _CACHE[key] = texture
        while len(_CACHE) > CACHE_TOWNS:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
    return texture


def _paint(town: TownMap) -> TownTexture:
    ppm = TEXTURE_PIXELS_PER_METER
    x_min, y_min, x_max, y_max = (float(v) for v in town.bounds)
    x0, y_top = x_min - MARGIN_M, y_max + MARGIN_M
    # sizes divisible by 2 ** (levels - 1), so every level covers the same area
    unit = 2 ** (MIP_LEVELS - 1)
    cols = int(math.ceil((x_max + MARGIN_M - x0) * ppm / unit)) * unit
    rows = int(math.ceil((y_top - (y_min - MARGIN_M)) * ppm / unit)) * unit

    def px(points: np.ndarray) -> np.ndarray:
        """World (..., 2) -> fixed-point pixel coordinates for cv2 (shift 4)."""
        p = np.asarray(points, dtype=np.float64)
        out = np.stack([(p[..., 0] - x0) * ppm - 0.5, (y_top - p[..., 1]) * ppm - 0.5], axis=-1)
        return np.rint(out * 16.0).astype(np.int32)

    rng = np.random.default_rng(7)
    image = np.empty((rows, cols, 3), np.uint8)
    image[:] = GRASS_RGB
    # building lots: paved grey under each building, a little larger
    lots = [b for b, k in zip(town.static_boxes, town.static_kind) if k == STATIC_BUILDING]
    for x, y, yaw, length, width in lots:
        corners = _box(x, y, yaw, length + 2.0, width + 2.0)
        cv2.fillPoly(image, [px(corners)], LOT_RGB, cv2.LINE_AA, 4)
    for quad in town.sidewalks:
        cv2.fillPoly(image, [px(quad)], SIDEWALK_RGB, cv2.LINE_AA, 4)
    for quad in town.sidewalks:
        cv2.polylines(image, [px(quad)], True, KERB_RGB, max(1, int(round(KERB_WIDTH_M * ppm))), cv2.LINE_AA, 4)
    road_mask = np.zeros((rows, cols), np.uint8)
    lane_borders = []
    for lane in range(town.num_lanes):
        part = town.lane_slice(lane)
        centre = town.lane_points[part]
        yaw = town.lane_point_yaw[part]
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1)
        half = 0.5 * float(town.lane_width_m[lane])
        left, right = centre + half * normal, centre - half * normal
        lane_borders.append((lane, left, right))
        cv2.fillPoly(road_mask, [px(np.concatenate([left, right[::-1]]))], 255, cv2.LINE_AA, 4)
    # asphalt where the road is, then a fixed grain over everything (in row bands, to
    # keep temporaries small: a town texture has tens of millions of texels)
    grain = rng.integers(-5, 6, size=(256, 256), dtype=np.int16)
    reps = (int(math.ceil(cols / 256)),)
    band = 256
    for r0 in range(0, rows, band):
        r1 = min(rows, r0 + band)
        alpha = road_mask[r0:r1].astype(np.float32)[..., None] * (1.0 / 255.0)
        part = image[r0:r1].astype(np.float32) * (1.0 - alpha) + np.asarray(ASPHALT_RGB, np.float32) * alpha
        noise = np.tile(grain[: r1 - r0], (1,) + reps)[:, :cols]
        image[r0:r1] = np.clip(part + noise[..., None], 0, 255).astype(np.uint8)
    del road_mask

    thickness = max(1, int(round(MARK_WIDTH_M * ppm)))
    for lane, left, right in lane_borders:
        if town.lane_junction[lane] >= 0:
            continue
        s = town.lane_point_s[town.lane_slice(lane)]
        for side, border in ((0, left), (1, right)):
            mark = int(town.lane_marks[lane, side])
            if mark == MARK_SOLID:
                cv2.polylines(image, [px(border)], False, MARK_RGB, thickness, cv2.LINE_AA, 4)
            elif mark == MARK_BROKEN:
                painted = np.mod(s, BROKEN_PERIOD_M) < BROKEN_PAINTED_M
                starts = np.flatnonzero(painted & ~np.r_[False, painted[:-1]])
                for i in starts:
                    j = i
                    while j + 1 < len(painted) and painted[j + 1]:
                        j += 1
                    if j > i:
                        cv2.polylines(image, [px(border[i : j + 1])], False, MARK_RGB, thickness, cv2.LINE_AA, 4)
    stop_thickness = max(1, int(round(STOP_LINE_WIDTH_M * ppm)))
    for p0, p1 in zip(town.light_p0, town.light_p1):
        cv2.line(image, tuple(px(p0)), tuple(px(p1)), MARK_RGB, stop_thickness, cv2.LINE_AA, 4)
    for quad in town.crosswalks:
        a, b = 0.5 * (quad[0] + quad[3]), 0.5 * (quad[1] + quad[2])  # across the road
        half_along = 0.5 * (quad[0] - quad[3])
        across = b - a
        length = float(np.linalg.norm(across))
        if length < 1e-6:
            continue
        unit_across = across / length
        k = 0.25
        while k + ZEBRA_STRIPE_M <= length:
            c0, c1 = a + unit_across * k, a + unit_across * (k + ZEBRA_STRIPE_M)
            stripe = np.array([c0 + half_along, c1 + half_along, c1 - half_along, c0 - half_along])
            cv2.fillPoly(image, [px(stripe)], MARK_RGB, cv2.LINE_AA, 4)
            k += ZEBRA_PERIOD_M

    levels = [image]
    for _ in range(MIP_LEVELS - 1):
        levels.append(cv2.pyrDown(levels[-1]))
    meta = np.zeros((len(levels), 4), np.float64)
    offset = 0
    for i, level in enumerate(levels):
        meta[i] = (offset, level.shape[0], level.shape[1], ppm / 2 ** i)
        offset += level.size
    texels = np.concatenate([level.reshape(-1) for level in levels])
    texels.setflags(write=False)
    return TownTexture(texels=texels, meta=meta, x0=x0, y_top=y_top)


def _box(x: float, y: float, yaw: float, length: float, width: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    f, l = np.array([c, s]) * 0.5 * length, np.array([-s, c]) * 0.5 * width
    centre = np.array([x, y])
    return np.array([centre + f + l, centre - f + l, centre - f - l, centre + f - l])
