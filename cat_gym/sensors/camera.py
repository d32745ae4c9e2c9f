"""Three RGB pinhole cameras on the ego: the student's sensors (DESIGN section 2).

Frames. Ego frame: x forward, y left, z up, origin at the ego's centre on the
ground. Camera frame (OpenCV's): x right, y down, z forward. A ``Camera``'s
``extrinsics`` maps ego-frame points to its frame, ``intrinsics`` is the usual
3x3 K, and ``project`` gives pixel coordinates with pixel centres at integers.
The default rig is CaT's: yaws +60 (left), 0 and -60 (right) degrees, 64 degree
horizontal field of view, 1.5 m behind the ego centre, 2.0 m above the ground.

How an image is made (``CameraRenderer.render``), all in compiled numba kernels:

1. Sky: a gradient from the horizon colour to the zenith colour by the elevation
   of each pixel's ray; it depends only on the rig and the weather, so it is built
   once and copied.
2. Ground: the ground is flat, so each ground pixel's ray meets it at a fixed
   ego-frame point; per frame that point is moved into the world by the ego pose
   and looked up in the town texture (``town_texture.py``), in the mip level that
   matches the pixel's footprint (bilinear in the two finest levels, nearest in the
   others). The light (sun, sky, headlights at night), wet darkening, the sky's
   reflection on wet ground and the haze by distance are folded into one gain and
   one offset per pixel and channel, built once per weather.
3. Objects: buildings, poles, parked cars, traffic-light poles and heads with
   their lamps, vehicles (body, cabin, lights; vans and trucks taller, bicycles
   with riders), pedestrians and the ego's own bonnet and roof are boxes. Each
   visible face is clipped at the near plane, projected, and filled with a
   z-buffer, so near things hide far ones whatever the drawing order. Faces are
   shaded by the sun and sky (and headlights at night); lamps and lights are
   emissive; everything fades into haze with its per-pixel depth.
4. Rain: streaks blended over the image, a fixed pattern per tick (chosen by the
   tick number, so rendering is a pure function of the scene).

The renderer keeps no state between frames: a scene log renders exactly what the
live env produced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import cv2
import numpy as np
from numba import njit

from collections import OrderedDict

from cat_gym.sensors.town_texture import town_texture
from cat_gym.sensors.weather_look import WeatherLook, weather_look
from cat_gym.world.state import (
    STATIC_BUILDING,
    STATIC_PARKED_CAR,
    STATIC_POLE,
    Snapshot,
    TownMap,
)

CAMERA_NAMES = ("rgb_left", "rgb_front", "rgb_right")
DEFAULT_RIG = {"yaws_deg": (60.0, 0.0, -60.0), "fov_deg": 64.0, "x_m": -1.5, "y_m": 0.0, "z_m": 2.0, "pitch_deg": 0.0}
"""CaT's rig. ``camera_rig`` settings override any of these keys."""
NEAR_M = 0.05
"""Near clipping plane."""
MAX_OBJECT_DISTANCE_M = 100.0
"""Vehicles, pedestrians, poles and lights farther from the ego than this are not drawn."""
MAX_BUILDING_DISTANCE_M = 120.0
"""Buildings are drawn up to this distance (they frame the streets at the horizon)."""
HAZE_LUT_STEP_M = 0.25
HAZE_LUT_SIZE = 2048
RAIN_PATTERNS = 4
LOOK_CACHE_BYTES = 96 * 2**20
"""Memory for the per-weather sky and ground-light images kept per process (all 36
weathers fit at the cpu size, about 40 at the paper size)."""


# ---------------------------------------------------------------------------------
# the rig


@dataclass(frozen=True)
class Camera:
    """One pinhole camera of the rig."""

    name: str
    width: int
    height: int
    intrinsics: np.ndarray
    """(3, 3) K: ``[[f, 0, cx], [0, f, cy], [0, 0, 1]]``, ``cx = width / 2``, ``cy = height / 2``."""
    extrinsics: np.ndarray
    """(4, 4) ego frame (x forward, y left, z up) -> camera frame (x right, y down, z forward)."""
    yaw_deg: float
    fov_deg: float
    position: np.ndarray
    """(3,) mounting point in the ego frame, metres."""

    @property
    def rotation(self) -> np.ndarray:
        return self.extrinsics[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.extrinsics[:3, 3]

    def to_camera(self, points_ego: np.ndarray) -> np.ndarray:
        """Ego-frame points (..., 3), or ground points (..., 2) at z = 0, in the camera frame."""
        p = np.asarray(points_ego, dtype=np.float64)
        if p.shape[-1] == 2:
            p = np.concatenate([p, np.zeros(p.shape[:-1] + (1,))], axis=-1)
        if p.shape[-1] != 3:
            raise ValueError(f"points must have 2 (ground) or 3 coordinates in the last axis, got shape {p.shape}")
        return p @ self.rotation.T + self.translation

    def project(self, points_ego: np.ndarray) -> np.ndarray:
        """Pixel coordinates (..., 2) ``(u, v)`` of ego-frame points (..., 3) or ground
        points (..., 2); NaN for points not in front of the camera (z <= near plane)."""
        pc = self.to_camera(points_ego)
        z = pc[..., 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc[..., :2] / z) * np.array([self.intrinsics[0, 0], self.intrinsics[1, 1]]) + self.intrinsics[:2, 2]
        return np.where(z > NEAR_M, uv, np.nan)

    def in_image(self, points_ego: np.ndarray) -> np.ndarray:
        """Whether each point projects inside the image (and in front of the camera)."""
        uv = self.project(points_ego)
        with np.errstate(invalid="ignore"):
            return (uv[..., 0] >= -0.5) & (uv[..., 0] < self.width - 0.5) & (uv[..., 1] >= -0.5) & (uv[..., 1] < self.height - 0.5)


def check_rig(rig: Mapping | None) -> dict:
    """The full rig dict from a partial ``camera_rig`` setting; ValueError names valid keys."""
    if rig is None:
        return dict(DEFAULT_RIG)
    if not isinstance(rig, Mapping):
        raise ValueError(f"camera_rig must be None or a dict with keys {sorted(DEFAULT_RIG)}, got {rig!r}")
    unknown = sorted(set(rig) - set(DEFAULT_RIG))
    if unknown:
        raise ValueError(f"unknown camera_rig key(s) {unknown}; valid keys: {sorted(DEFAULT_RIG)}")
    out = dict(DEFAULT_RIG)
    for key, value in rig.items():
        if key == "yaws_deg":
            ok = isinstance(value, (tuple, list)) and len(value) == 3 and all(_is_number(v) and -180 <= v <= 180 for v in value)
            if not ok:
                raise ValueError(f"camera_rig yaws_deg={value!r} is invalid: expected 3 numbers in [-180, 180] (left, front, right)")
            out[key] = tuple(float(v) for v in value)
            continue
        limits = {"fov_deg": (10.0, 150.0), "x_m": (-10.0, 10.0), "y_m": (-5.0, 5.0), "z_m": (0.3, 10.0), "pitch_deg": (-45.0, 45.0)}[key]
        if not _is_number(value) or not limits[0] <= float(value) <= limits[1]:
            raise ValueError(f"camera_rig {key}={value!r} is invalid: expected a number in [{limits[0]}, {limits[1]}]")
        out[key] = float(value)
    return out


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def make_rig(size: tuple[int, int] = (480, 270), rig: Mapping | None = None) -> tuple[Camera, ...]:
    """The three cameras (left, front, right) for images of ``size = (width, height)``."""
    r = check_rig(rig)
    width, height = int(size[0]), int(size[1])
    focal = 0.5 * width / math.tan(math.radians(r["fov_deg"]) / 2.0)
    intrinsics = np.array([[focal, 0.0, width / 2.0], [0.0, focal, height / 2.0], [0.0, 0.0, 1.0]])
    position = np.array([r["x_m"], r["y_m"], r["z_m"]])
    cameras = []
    for name, yaw_deg in zip(CAMERA_NAMES, r["yaws_deg"]):
        yaw, pitch = math.radians(yaw_deg), math.radians(r["pitch_deg"])
        # camera axes in the ego frame: forward (pitched down by ``pitch``), right, down
        forward = np.array([math.cos(yaw) * math.cos(pitch), math.sin(yaw) * math.cos(pitch), -math.sin(pitch)])
        right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
        down = np.cross(forward, right)
        rotation = np.stack([right, down, forward])
        extrinsics = np.eye(4)
        extrinsics[:3, :3] = rotation
        extrinsics[:3, 3] = -rotation @ position
        cameras.append(Camera(name, width, height, intrinsics.copy(), extrinsics, float(yaw_deg), float(r["fov_deg"]), position.copy()))
    return tuple(cameras)


# ---------------------------------------------------------------------------------
# what each camera pixel sees of the ground and the sky (fixed per rig)


@dataclass(frozen=True)
class _ViewGeometry:
    """What the pixels of one camera see of the flat ground (rig-dependent only)."""

    first_ground_row: int
    """Rows above this one see only sky (or ground farther than ``MAX_GROUND_M``)."""
    bands: tuple
    """((row0, row1, level), ...): ground rows textured from the same mip level."""
    pixel_to_ground: np.ndarray
    """(3, 3) homography from pixel ``(u, v, 1)`` to ego-frame ground ``(x, y, 1)``."""
    band_to_level: np.ndarray
    """(bands, 3, 3) level-0 texel -> the band's level: ``(t + 0.5) / 2 ** level - 0.5``."""
    band_shift: np.ndarray
    """(bands, 3, 3) band pixel -> image pixel (rows offset by the band's first row)."""
    ground_xy: np.ndarray
    """(H - first_ground_row, W, 2) ego-frame ground point of each ground-row pixel."""
    ground_depth: np.ndarray
    """(H - first_ground_row, W) camera depth of that point (inf where the ray misses)."""
    ray_elevation: np.ndarray
    """(H, W) elevation angle of each pixel's ray, radians."""


MAX_GROUND_M = 2000.0


def _view_geometry(camera: Camera, texels_per_meter: float, levels: int) -> _ViewGeometry:
    h, w = camera.height, camera.width
    k = camera.intrinsics
    rot_t = camera.rotation.T
    origin = camera.position

    def ground(u: np.ndarray, v: np.ndarray):
        rays = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], axis=-1)
        rays_ego = rays @ rot_t.T
        dz = rays_ego[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(dz < -1e-9, -origin[2] / np.where(dz < -1e-9, dz, -1.0), np.inf)
            points = origin[:2] + rays_ego[..., :2] * np.where(np.isfinite(t), t, 0.0)[..., None]
        return points, t, rays_ego

    cols, rows = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    points, depth, rays_ego = ground(cols, rows)
    elevation = np.arctan2(rays_ego[..., 2], np.hypot(rays_ego[..., 0], rays_ego[..., 1]))
    # mip level per row from the footprint of the centre column's pixel
    centre = np.full(h, w / 2.0)
    row_v = np.arange(h, dtype=np.float64)
    p, t, _ = ground(centre, row_v)
    p_right, t_right, _ = ground(centre + 1.0, row_v)
    p_below, t_below, _ = ground(centre, row_v + 1.0)
    ok = np.isfinite(t) & (t < MAX_GROUND_M) & np.isfinite(t_below) & np.isfinite(t_right)
    if not ok.any():
        first = h
    else:
        first = int(np.flatnonzero(ok)[0])
        if not ok[first:].all():
            raise ValueError("camera rig: the ground must fill every row below the horizon (roll is not supported)")
    footprint = np.maximum(np.linalg.norm(p_right - p, axis=-1), np.linalg.norm(p_below - p, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        level = np.floor(np.log2(np.maximum(footprint * texels_per_meter, 1e-9)) + 0.5)
    level = np.clip(np.where(np.isfinite(level), level, levels - 1), 0, levels - 1).astype(np.int64)
    bands = []
    r = first
    while r < h:
        r1 = r
        while r1 + 1 < h and level[r1 + 1] == level[r]:
            r1 += 1
        bands.append([r, r1 + 1, int(level[r])])
        r = r1 + 1
    # thin bands cost a warp call each (about 9 us even when small): merge one thinner than
    # H / 16 rows, and than MIN_BAND_ROWS, into the band below it (finer level: a little
    # aliasing rather than blur). Small images thus warp 3 bands instead of 5.
    min_rows = max(3, h // 16, MIN_BAND_ROWS)
    i = 0
    while i < len(bands) - 1:
        if bands[i][1] - bands[i][0] < min_rows:
            bands[i + 1][0] = bands[i][0]
            del bands[i]
        else:
            i += 1
    bands = [tuple(b) for b in bands]
    # homography: ground (x, y, 1) -> pixel is K [r1 r2 t]; invert it
    ground_to_pixel = k @ np.stack([camera.rotation[:, 0], camera.rotation[:, 1], camera.translation], axis=1)
    pixel_to_ground = np.linalg.inv(ground_to_pixel)
    to_level, shift = np.zeros((len(bands), 3, 3)), np.zeros((len(bands), 3, 3))
    for i, (r0, _, lv) in enumerate(bands):
        f = 0.5 ** lv
        to_level[i] = [[f, 0.0, 0.5 * f - 0.5], [0.0, f, 0.5 * f - 0.5], [0.0, 0.0, 1.0]]
        shift[i] = [[1.0, 0.0, 0.0], [0.0, 1.0, float(r0)], [0.0, 0.0, 1.0]]
    return _ViewGeometry(
        first_ground_row=first,
        bands=tuple(bands),
        pixel_to_ground=pixel_to_ground,
        band_to_level=to_level,
        band_shift=shift,
        ground_xy=np.ascontiguousarray(points[first:]),
        ground_depth=np.ascontiguousarray(np.where(depth[first:] < MAX_GROUND_M, depth[first:], np.inf)),
        ray_elevation=elevation,
    )


# ---------------------------------------------------------------------------------
# the static props of a town (buildings, poles, parked cars, traffic lights)

# box table columns, world frame: x, y, z0, z1, yaw, half length, half width, r, g, b
_BUILDING_COLOURS = np.array([(168, 150, 128), (140, 92, 74), (186, 180, 166), (118, 118, 124), (200, 190, 160), (150, 120, 100), (96, 104, 116)], np.float64)
_CAR_COLOURS = np.array([(196, 30, 32), (28, 60, 150), (220, 220, 222), (30, 30, 34), (150, 152, 156), (40, 110, 60), (210, 160, 40), (100, 40, 120), (120, 80, 50), (60, 150, 190)], np.float64)
_SHIRT_COLOURS = np.array([(180, 40, 40), (40, 80, 170), (230, 200, 60), (60, 140, 70), (220, 220, 220), (40, 40, 40), (200, 110, 40), (140, 60, 150)], np.float64)
_TROUSER_COLOURS = np.array([(40, 44, 70), (30, 30, 30), (90, 80, 60), (70, 70, 76)], np.float64)
_SKIN_RGB = (205, 160, 130)
_LIGHT_HEIGHT_M = 5.2
_LAMP_COLOURS = np.array([(255, 40, 30), (255, 190, 20), (40, 255, 90)], np.float64)
_LAMP_OFF_RGB = (45, 45, 42)


def _hash01(values: np.ndarray) -> np.ndarray:
    x = (np.asarray(values, np.uint64) * np.uint64(2654435761) + np.uint64(97)) % np.uint64(1 << 32)
    return x.astype(np.float64) / float(1 << 32)


@dataclass(frozen=True)
class _TownProps:
    boxes: np.ndarray
    """(B, 10) static boxes, columns as ``_BOX_COLUMNS``."""
    lamps: np.ndarray
    """(S * 3, 8) lamp boxes: x, y, z0, z1, yaw, half size, stop line, lamp (0 red, 1 yellow, 2 green)."""


_PROPS_CACHE: dict[tuple, _TownProps] = {}


def _town_props(town: TownMap) -> _TownProps:
    from cat_gym.sensors.bev import _town_fingerprint

    key = (town.name, _town_fingerprint(town))
    if key not in _PROPS_CACHE:
        _PROPS_CACHE[key] = _build_props(town)
    return _PROPS_CACHE[key]


def _build_props(town: TownMap) -> _TownProps:
    rows = []
    sb, kinds = town.static_boxes, town.static_kind
    h = _hash01(np.arange(len(sb)))
    for i, ((x, y, yaw, length, width), kind) in enumerate(zip(sb, kinds)):
        if kind == STATIC_BUILDING:
            colour = _BUILDING_COLOURS[int(h[i] * len(_BUILDING_COLOURS)) % len(_BUILDING_COLOURS)]
            rows.append((x, y, 0.0, 6.0 + 18.0 * _hash01([i + 7])[0], yaw, length / 2, width / 2, *colour))
        elif kind == STATIC_POLE:
            rows.append((x, y, 0.0, 4.5, yaw, 0.12, 0.12, 110, 110, 108))
        elif kind == STATIC_PARKED_CAR:
            colour = _CAR_COLOURS[int(h[i] * len(_CAR_COLOURS)) % len(_CAR_COLOURS)]
            rows.extend(_vehicle_rows(x, y, yaw, length, width, 0, colour))
    lamps = []
    for s in range(len(town.light_lane)):
        lane = int(town.light_lane[s])
        mid = 0.5 * (town.light_p0[s] + town.light_p1[s])
        last = int(town.lane_start[lane] + town.lane_num_points[lane] - 1)
        yaw = float(town.lane_point_yaw[last])
        fwd, right = np.array([math.cos(yaw), math.sin(yaw)]), np.array([math.sin(yaw), -math.cos(yaw)])
        # the head hangs over the lane on the far side of the junction, facing the stop line
        far = _far_side(town, lane, mid)
        head = mid + fwd * far
        lanes_right, probe = 0, lane
        while town.lane_right[probe] >= 0 and lanes_right < 8:
            probe, lanes_right = int(town.lane_right[probe]), lanes_right + 1
        width = float(town.lane_width_m[lane])
        reach = width * (lanes_right + 0.5) + 1.2
        pole = head + right * reach
        rows.append((pole[0], pole[1], 0.0, _LIGHT_HEIGHT_M + 0.3, yaw, 0.12, 0.12, 70, 72, 70))
        arm = head + right * (0.5 * reach)
        rows.append((arm[0], arm[1], _LIGHT_HEIGHT_M + 0.1, _LIGHT_HEIGHT_M + 0.25, yaw + math.pi / 2, 0.5 * reach, 0.06, 70, 72, 70))
        rows.append((head[0], head[1], _LIGHT_HEIGHT_M - 1.15, _LIGHT_HEIGHT_M + 0.1, yaw, 0.18, 0.22, 30, 32, 30))
        face = head - fwd * 0.2
        for lamp, z in ((0, _LIGHT_HEIGHT_M - 0.25), (1, _LIGHT_HEIGHT_M - 0.55), (2, _LIGHT_HEIGHT_M - 0.85)):
            lamps.append((face[0], face[1], z - 0.13, z + 0.13, yaw, 0.13, s, lamp))
    boxes = np.asarray(rows, np.float64).reshape(-1, 10)
    return _TownProps(boxes=np.ascontiguousarray(boxes), lamps=np.asarray(lamps, np.float64).reshape(-1, 8))


def _far_side(town: TownMap, lane: int, stop_mid: np.ndarray) -> float:
    """Distance from a stop line to the far side of its junction along the lane direction."""
    best = 0.0
    last = int(town.lane_start[lane] + town.lane_num_points[lane] - 1)
    yaw = float(town.lane_point_yaw[last])
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    for succ in town.lane_successors[lane]:
        if succ < 0:
            continue
        pts = town.lane_polyline(int(succ))
        best = max(best, float(np.max((pts - stop_mid) @ fwd)))
    if best <= 0.0:
        j = int(town.light_junction[0]) if len(town.light_junction) else -1
        best = 2.0 * float(town.junction_radius_m[j]) if j >= 0 else 12.0
    return best + 1.0


def _vehicle_rows(x, y, yaw, length, width, kind, colour, lights_on=False, with_lights=True):
    """Boxes (world frame, ``_BOX_COLUMNS`` plus emissive) of one vehicle; Python twin of
    the compiled ``_vehicle_parts`` for parked cars (static, built once)."""
    out = []
    c, s = math.cos(yaw), math.sin(yaw)
    for dx, lf, wf, z0, z1, mode in _PARTS[int(kind)]:
        if mode >= 3 and not with_lights:
            continue
        cx, cy = x + c * dx * length, y + s * dx * length
        rgb = _part_colour(mode, colour, lights_on)
        out.append((cx, cy, z0, z1, yaw, 0.5 * lf * length, 0.5 * wf * width, *rgb[:3]))
    return out


# vehicle parts: centre offset along the length (fraction), length and width
# fractions, z0, z1, colour mode (0 body, 1 glass, 2 dark, 3 head lamp, 4 tail lamp,
# 5 cargo, 6 skin)
_CAR_PARTS = ((0.0, 0.84, 0.96, 0.05, 0.3, 2), (0.0, 1.0, 1.0, 0.3, 0.92, 0), (-0.07, 0.5, 0.86, 0.92, 1.45, 1),
              (0.49, 0.03, 0.25, 0.58, 0.76, 3), (-0.49, 0.03, 0.25, 0.62, 0.8, 4))
_VAN_PARTS = ((0.0, 0.84, 0.96, 0.05, 0.32, 2), (0.0, 1.0, 1.0, 0.32, 1.3, 0), (-0.05, 0.84, 0.94, 1.3, 2.1, 0),
              (0.49, 0.03, 0.25, 0.62, 0.8, 3), (-0.49, 0.03, 0.25, 0.7, 0.9, 4))
_TRUCK_PARTS = ((0.0, 0.9, 0.96, 0.1, 0.55, 2), (0.37, 0.25, 1.0, 0.55, 2.7, 0), (-0.12, 0.74, 1.0, 0.65, 3.4, 5),
                (0.49, 0.02, 0.25, 0.75, 0.95, 3), (-0.49, 0.02, 0.25, 0.75, 0.95, 4))
_BICYCLE_PARTS = ((0.0, 1.0, 0.2, 0.25, 0.9, 2), (-0.05, 0.3, 1.0, 0.9, 1.55, 0), (-0.05, 0.14, 0.5, 1.55, 1.82, 6),
                  (0.49, 0.02, 0.25, 0.7, 0.82, 3), (-0.49, 0.02, 0.25, 0.7, 0.82, 4))
_PARTS = (_CAR_PARTS, _VAN_PARTS, _TRUCK_PARTS, _BICYCLE_PARTS)
_PARTS_ARRAY = np.array(_PARTS, np.float64)
"""(kind, part, 6)."""
_PARTS_PER_VEHICLE = _PARTS_ARRAY.shape[1]
_PED_PARTS = np.array([(0.0, 0.8, 1), (0.8, 1.45, 0), (1.45, 1.72, 6)], np.float64)
"""Pedestrian parts: z0, z1, colour (0 shirt, 1 trousers, 6 skin)."""


def _part_colour(mode, colour, lights_on):
    if mode == 0:
        return (colour[0], colour[1], colour[2], 0.0)
    if mode == 1:
        return (0.3 * colour[0] + 20, 0.3 * colour[1] + 24, 0.3 * colour[2] + 32, 0.0)
    if mode == 2:
        return (28.0, 28.0, 30.0, 0.0)
    if mode == 3:
        return (255.0, 246.0, 220.0, 1.0) if lights_on else (210.0, 210.0, 200.0, 0.0)
    if mode == 4:
        return (255.0, 30.0, 20.0, 1.0) if lights_on else (150.0, 20.0, 20.0, 0.0)
    if mode == 5:
        return (200.0, 200.0, 195.0, 0.0)
    return (float(_SKIN_RGB[0]), float(_SKIN_RGB[1]), float(_SKIN_RGB[2]), 0.0)


# ---------------------------------------------------------------------------------
# compiled kernels

# per-frame box record (ego frame): x, y, z0, z1, cos, sin, half length, half width,
# r, g, b, emissive, bit mask of the cameras that may see it
_BOX_WIDTH = 13
MIN_BAND_ROWS = 12
"""Ground bands (one texture level each) are at least this many rows high (but the last)."""
MIN_PIXELS = 0.6
"""Boxes whose bounding sphere would span fewer pixels than this are not drawn."""
LOD_PIXELS = 12.0
"""Vehicles shorter than this on screen are drawn as one box instead of body, cabin and lights."""


@njit(cache=True, nogil=True)
def _seen_by(views, x, y, z_mid, radius, thickness):
    """Bit mask of the cameras whose view the sphere may reach; 0 also where the box's
    ``thickness`` (its middle half extent: a pole's width) is under MIN_PIXELS / 2."""
    mask = 0
    for j in range(views.shape[0]):
        dx, dy, dz = x - views[j, 0], y - views[j, 1], z_mid - views[j, 7]
        forward = dx * views[j, 2] + dy * views[j, 3]
        lateral = -dx * views[j, 3] + dy * views[j, 2]
        if forward + radius < 0.0:
            continue
        if abs(lateral) - views[j, 4] * forward > radius * views[j, 5]:
            continue
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist > radius and 2.0 * thickness * views[j, 6] < MIN_PIXELS * dist:
            continue
        mask |= 1 << j
    return mask


@njit(cache=True, nogil=True)
def _put_box(out, n, views, ex, ey, ec, es, x, y, z0, z1, yaw_c, yaw_s, hl, hw, r, g, b, emissive):
    """Append one box (world frame in, ego frame out) if some camera may see it."""
    dx, dy = x - ex, y - ey
    bx, by = ec * dx + es * dy, -es * dx + ec * dy
    hz = 0.5 * (z1 - z0)
    middle = max(min(hl, hw), min(max(hl, hw), hz))
    mask = _seen_by(views, bx, by, 0.5 * (z0 + z1), math.sqrt(hl * hl + hw * hw + hz * hz), middle)
    if mask == 0:
        return n
    out[n, 0] = bx
    out[n, 1] = by
    out[n, 2] = z0
    out[n, 3] = z1
    out[n, 4] = ec * yaw_c + es * yaw_s
    out[n, 5] = ec * yaw_s - es * yaw_c
    out[n, 6] = hl
    out[n, 7] = hw
    out[n, 8] = r
    out[n, 9] = g
    out[n, 10] = b
    out[n, 11] = emissive
    out[n, 12] = mask
    return n + 1


@njit(cache=True, nogil=True)
def _colour_of(mode, body, lights_on, skin):
    # returns r, g, b, emissive (see ``_part_colour``)
    if mode == 0:
        return body[0], body[1], body[2], 0.0
    if mode == 1:
        return 0.3 * body[0] + 20.0, 0.3 * body[1] + 24.0, 0.3 * body[2] + 32.0, 0.0
    if mode == 2:
        return 28.0, 28.0, 30.0, 0.0
    if mode == 3:
        if lights_on:
            return 255.0, 246.0, 220.0, 1.0
        return 210.0, 210.0, 200.0, 0.0
    if mode == 4:
        if lights_on:
            return 255.0, 30.0, 20.0, 1.0
        return 150.0, 20.0, 20.0, 0.0
    if mode == 5:
        return 200.0, 200.0, 195.0, 0.0
    return skin[0], skin[1], skin[2], 0.0


@njit(cache=True, nogil=True)
def _vehicle_parts(out, n, views, ex, ey, ec, es, x, y, yaw, length, width, kind, body, lights_on, parts, skin):
    dx, dy = x - ex, y - ey
    bx, by = ec * dx + es * dy, -es * dx + ec * dy
    if _seen_by(views, bx, by, 1.7, 0.5 * math.sqrt(length * length + width * width + 12.0), 0.5 * width) == 0:
        return n
    c, s = math.cos(yaw), math.sin(yaw)
    dist = math.sqrt(bx * bx + by * by)
    if length * views[0, 6] < LOD_PIXELS * dist:
        # far away: one box in the body colour, as tall as the vehicle
        top = 0.0
        for p in range(parts.shape[1]):
            top = max(top, parts[kind, p, 4])
        return _put_box(out, n, views, ex, ey, ec, es, x, y, 0.05, top, c, s, 0.5 * length, 0.5 * width, body[0], body[1], body[2], 0.0)
    for p in range(parts.shape[1]):
        dx, lf, wf, z0, z1, mode = parts[kind, p, 0], parts[kind, p, 1], parts[kind, p, 2], parts[kind, p, 3], parts[kind, p, 4], int(parts[kind, p, 5])
        r, g, b, em = _colour_of(mode, body, lights_on, skin)
        n = _put_box(out, n, views, ex, ey, ec, es, x + c * dx * length, y + s * dx * length, z0, z1, c, s, 0.5 * lf * length, 0.5 * wf * width, r, g, b, em)
    return n


@njit(cache=True, nogil=True)
def _collect_boxes(out, views, ego, vehicle_id, vehicle_pose, vehicle_size, vehicle_kind, pedestrian_id, pedestrian_pose, static_boxes, lamps, light_state,
                   lights_on, max_distance, building_distance, parts, ped_parts, car_colours, shirt_colours, trouser_colours, skin, lamp_colours, lamp_off, ego_colour):
    """Every box near the ego into ``out`` (ego frame); returns how many."""
    ex, ey = ego[0], ego[1]
    ec, es = math.cos(ego[2]), math.sin(ego[2])
    d2max = max_distance * max_distance
    n = 0
    # the ego's own body (the cameras see its roof and bonnet)
    n = _vehicle_parts(out, n, views, ex, ey, ec, es, ex, ey, ego[2], ego[5], ego[6], 0, ego_colour, lights_on, parts, skin)
    for i in range(static_boxes.shape[0]):
        x, y = static_boxes[i, 0], static_boxes[i, 1]
        reach = (building_distance if static_boxes[i, 3] > 5.9 else max_distance) + static_boxes[i, 5] + static_boxes[i, 6]
        if (x - ex) * (x - ex) + (y - ey) * (y - ey) > reach * reach:
            continue
        yaw = static_boxes[i, 4]
        n = _put_box(out, n, views, ex, ey, ec, es, x, y, static_boxes[i, 2], static_boxes[i, 3], math.cos(yaw), math.sin(yaw), static_boxes[i, 5],
                     static_boxes[i, 6], static_boxes[i, 7], static_boxes[i, 8], static_boxes[i, 9], 0.0)
    for i in range(lamps.shape[0]):
        x, y = lamps[i, 0], lamps[i, 1]
        if (x - ex) * (x - ex) + (y - ey) * (y - ey) > d2max:
            continue
        state = light_state[int(lamps[i, 6])]
        lamp = int(lamps[i, 7])
        on = (lamp == 0 and state == 2) or (lamp == 1 and state == 1) or (lamp == 2 and state == 0)
        yaw = lamps[i, 4]
        if on:
            r, g, b, em = lamp_colours[lamp, 0], lamp_colours[lamp, 1], lamp_colours[lamp, 2], 1.0
        else:
            r, g, b, em = lamp_off[0], lamp_off[1], lamp_off[2], 0.0
        n = _put_box(out, n, views, ex, ey, ec, es, x, y, lamps[i, 2], lamps[i, 3], math.cos(yaw), math.sin(yaw), 0.03, lamps[i, 5], r, g, b, em)
    for i in range(vehicle_pose.shape[0]):
        x, y = vehicle_pose[i, 0], vehicle_pose[i, 1]
        if (x - ex) * (x - ex) + (y - ey) * (y - ey) > d2max:
            continue
        h = (np.uint64(vehicle_id[i]) * np.uint64(2654435761) + np.uint64(97)) % np.uint64(4294967296)
        body = car_colours[int(h % np.uint64(car_colours.shape[0]))]
        kind = int(vehicle_kind[i])
        n = _vehicle_parts(out, n, views, ex, ey, ec, es, x, y, vehicle_pose[i, 2], vehicle_size[i, 0], vehicle_size[i, 1], kind, body, lights_on, parts, skin)
    for i in range(pedestrian_pose.shape[0]):
        x, y = pedestrian_pose[i, 0], pedestrian_pose[i, 1]
        if (x - ex) * (x - ex) + (y - ey) * (y - ey) > d2max:
            continue
        h = (np.uint64(pedestrian_id[i]) * np.uint64(2654435761) + np.uint64(13)) % np.uint64(4294967296)
        shirt = shirt_colours[int(h % np.uint64(shirt_colours.shape[0]))]
        trousers = trouser_colours[int((h // np.uint64(16)) % np.uint64(trouser_colours.shape[0]))]
        c, s = math.cos(pedestrian_pose[i, 2]), math.sin(pedestrian_pose[i, 2])
        for p in range(ped_parts.shape[0]):
            mode = int(ped_parts[p, 2])
            colour = shirt if mode == 0 else (trousers if mode == 1 else skin)
            hl, hw = (0.12, 0.12) if mode == 6 else (0.16, 0.24)
            n = _put_box(out, n, views, ex, ey, ec, es, x, y, ped_parts[p, 0], ped_parts[p, 1], c, s, hl, hw, colour[0], colour[1], colour[2], 0.0)
    return n


@njit(cache=True, nogil=True)
def _clip_near(xs, ys, zs, count, near, ox, oy, oz):
    """Sutherland-Hodgman clip of a polygon against z >= near; returns the new count."""
    m = 0
    for i in range(count):
        j = (i + 1) % count
        ai, aj = zs[i] >= near, zs[j] >= near
        if ai:
            ox[m], oy[m], oz[m] = xs[i], ys[i], zs[i]
            m += 1
        if ai != aj:
            t = (near - zs[i]) / (zs[j] - zs[i])
            ox[m] = xs[i] + t * (xs[j] - xs[i])
            oy[m] = ys[i] + t * (ys[j] - ys[i])
            oz[m] = near
            m += 1
    return m


_FACES = np.array([[0, 3, 7, 4], [1, 5, 6, 2], [0, 4, 5, 1], [3, 2, 6, 7], [4, 7, 6, 5]], np.int64)
"""Corner indices of the front (+x), back, left (+y), right and top faces of a box."""
_FACE_NORMALS = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]])


@njit(cache=True, nogil=True)
def _box_hidden(corners, near, fx, fy, cx, cy, width, height, row_lo, row_hi, row_iz):
    """Whether a box (8 corners, camera frame) lies wholly behind what the rows' covered
    intervals hold (conservative: False when unsure)."""
    umin, umax, vmin, vmax, zmin = 1e30, -1e30, 1e30, -1e30, 1e30
    for k in range(8):
        z = corners[k, 2]
        if z <= near:
            return False
        u = fx * corners[k, 0] / z + cx
        v = fy * corners[k, 1] / z + cy
        umin, umax = min(umin, u), max(umax, u)
        vmin, vmax = min(vmin, v), max(vmax, v)
        zmin = min(zmin, z)
    r0, r1 = max(0, int(math.ceil(vmin))), min(height - 1, int(math.floor(vmax)))
    c0, c1 = max(0, int(math.ceil(umin))), min(width - 1, int(math.floor(umax)))
    if r1 < r0 or c1 < c0:
        return True  # covers no pixel centre
    nearest = 1.0 / zmin
    for row in range(r0, r1 + 1):
        if c0 < row_lo[row] or c1 > row_hi[row] or nearest > row_iz[row]:
            return False
    return True


@njit(cache=True, nogil=True)
def _draw_boxes(image, zbuf, width, height, boxes, count, camera_bit, rot, trans, fx, fy, cx, cy, near, sun_ego, sun_rgb, ambient, headlights, haze_lut,
                lut_inv_step, faces, face_normals):
    """Fill the visible faces of ``boxes[:count]`` into one (H, W, 3) image (flat).

    ``zbuf`` (H * W,) holds inverse depths (0: nothing drawn); a face pixel is drawn
    where it is nearer than what is there. Boxes are drawn nearest first, so far
    faces mostly fail the depth test instead of being overdrawn. Along each row span
    the inverse depth is linear; the colour (lit, then hazed by depth) is computed at
    the span's ends and interpolated between them.
    """
    tan_h = (0.5 * width + 1.0) / fx
    tan_v = (0.5 * height + 1.0) / fy
    sec_h = math.sqrt(1.0 + tan_h * tan_h)
    sec_v = math.sqrt(1.0 + tan_v * tan_v)
    corners = np.empty((8, 3))
    px = np.empty(4)
    py = np.empty(4)
    pz = np.empty(4)
    qx = np.empty(8)
    qy = np.empty(8)
    qz = np.empty(8)
    us = np.empty(8)
    vs = np.empty(8)
    slope = np.empty(8)
    lut_n = haze_lut.shape[0]
    # per row, one interval of columns already covered and the farthest inverse depth
    # drawn in it: a later span inside it and farther than that is hidden, skipped whole
    zbuf[:] = 0.0
    row_lo = np.ones(height, np.int64)
    row_hi = np.zeros(height, np.int64)
    row_iz = np.zeros(height)
    # nearest first: sort the boxes by camera depth of their centres
    depth = np.empty(count)
    visible = np.zeros(count, np.bool_)
    for bi in range(count):
        if (int(boxes[bi, 12]) & camera_bit) == 0:
            depth[bi] = 1e30
            continue
        bx, by = boxes[bi, 0], boxes[bi, 1]
        zm, hz = 0.5 * (boxes[bi, 2] + boxes[bi, 3]), 0.5 * (boxes[bi, 3] - boxes[bi, 2])
        ccx = rot[0, 0] * bx + rot[0, 1] * by + rot[0, 2] * zm + trans[0]
        ccy = rot[1, 0] * bx + rot[1, 1] * by + rot[1, 2] * zm + trans[1]
        ccz = rot[2, 0] * bx + rot[2, 1] * by + rot[2, 2] * zm + trans[2]
        hl, hwid = boxes[bi, 6], boxes[bi, 7]
        radius = math.sqrt(hl * hl + hwid * hwid + hz * hz)
        # nearest corner's depth: the sort key (a sphere would rank tall buildings too near)
        depth[bi] = ccz - hl * abs(rot[2, 0] * boxes[bi, 4] + rot[2, 1] * boxes[bi, 5]) - hwid * abs(rot[2, 1] * boxes[bi, 4] - rot[2, 0] * boxes[bi, 5]) \
            - hz * abs(rot[2, 2])
        # bounding-sphere cull against the near plane and the four sides of the view
        visible[bi] = not (ccz + radius < near or abs(ccx) - tan_h * ccz > radius * sec_h or abs(ccy) - tan_v * ccz > radius * sec_v)
    order = np.argsort(depth)
    for oi in range(count):
        bi = order[oi]
        if not visible[bi]:
            continue
        bx, by, z0, z1 = boxes[bi, 0], boxes[bi, 1], boxes[bi, 2], boxes[bi, 3]
        bc, bs, hl, hwid = boxes[bi, 4], boxes[bi, 5], boxes[bi, 6], boxes[bi, 7]
        for k in range(8):
            sx = hl if (k % 4) == 0 or (k % 4) == 3 else -hl
            sy = hwid if (k % 4) < 2 else -hwid
            ex_ = bx + bc * sx - bs * sy
            ey_ = by + bs * sx + bc * sy
            ez_ = z0 if k < 4 else z1
            corners[k, 0] = rot[0, 0] * ex_ + rot[0, 1] * ey_ + rot[0, 2] * ez_ + trans[0]
            corners[k, 1] = rot[1, 0] * ex_ + rot[1, 1] * ey_ + rot[1, 2] * ez_ + trans[1]
            corners[k, 2] = rot[2, 0] * ex_ + rot[2, 1] * ey_ + rot[2, 2] * ez_ + trans[2]
        # whole-box occlusion: in front of the near plane, inside every row's covered
        # interval and farther than all drawn there -> hidden
        if _box_hidden(corners, near, fx, fy, cx, cy, width, height, row_lo, row_hi, row_iz):
            continue
        emissive = boxes[bi, 11] > 0.5
        for f in range(faces.shape[0]):
            # face normal: box frame -> ego frame -> camera frame
            nx_b, ny_b, nz_b = face_normals[f, 0], face_normals[f, 1], face_normals[f, 2]
            nex = bc * nx_b - bs * ny_b
            ney = bs * nx_b + bc * ny_b
            nez = nz_b
            ncx = rot[0, 0] * nex + rot[0, 1] * ney + rot[0, 2] * nez
            ncy = rot[1, 0] * nex + rot[1, 1] * ney + rot[1, 2] * nez
            ncz = rot[2, 0] * nex + rot[2, 1] * ney + rot[2, 2] * nez
            v0 = faces[f, 0]
            d = ncx * corners[v0, 0] + ncy * corners[v0, 1] + ncz * corners[v0, 2]
            if d >= -1e-9:
                continue  # back face (or seen edge-on)
            for k in range(4):
                ci = faces[f, k]
                px[k], py[k], pz[k] = corners[ci, 0], corners[ci, 1], corners[ci, 2]
            m = _clip_near(px, py, pz, 4, near, qx, qy, qz)
            if m < 3:
                continue
            vmin, vmax = 1e30, -1e30
            zmin, zmax = 1e30, 0.0
            for k in range(m):
                us[k] = fx * qx[k] / qz[k] + cx
                vs[k] = fy * qy[k] / qz[k] + cy
                zmin = min(zmin, qz[k])
                zmax = max(zmax, qz[k])
                vmin = min(vmin, vs[k])
                vmax = max(vmax, vs[k])
            r0 = max(0, int(math.ceil(vmin)))
            r1 = min(height - 1, int(math.floor(vmax)))
            if r1 < r0:
                continue
            # colour of the face before haze
            if emissive:
                cr, cg, cb = boxes[bi, 8], boxes[bi, 9], boxes[bi, 10]
            else:
                lambert = max(0.0, nex * sun_ego[0] + ney * sun_ego[1] + nez * sun_ego[2])
                sky = 0.78 + 0.22 * nez
                lit = 0.0
                if headlights > 0.0 and bx > 1.0 and nex < -0.3:
                    dist = math.sqrt(bx * bx + by * by)
                    if dist < 45.0 and abs(by) < 0.45 * bx + 2.0:
                        lit = headlights * (1.0 - dist / 45.0)
                cr = boxes[bi, 8] * (ambient[0] * sky + sun_rgb[0] * lambert + lit)
                cg = boxes[bi, 9] * (ambient[1] * sky + sun_rgb[1] * lambert + lit)
                cb = boxes[bi, 10] * (ambient[2] * sky + sun_rgb[2] * lambert + lit)
            # inverse depth is linear in (u, v) over a plane
            a_u = ncx / (fx * d)
            a_v = ncy / (fy * d)
            a_c = (ncz - ncx * cx / fx - ncy * cy / fy) / d
            for k in range(m):
                j = k + 1 if k + 1 < m else 0
                slope[k] = (us[j] - us[k]) / (vs[j] - vs[k]) if vs[j] != vs[k] else 0.0
            a_u32 = np.float32(a_u)
            # a face whose depths share one haze step is one colour (most small faces)
            lz0 = min(int(zmin * lut_inv_step), lut_n - 1)
            lz1 = min(int(zmax * lut_inv_step), lut_n - 1)
            flat_haze = lz0 == lz1 or (haze_lut[lz0, 0] - haze_lut[lz1, 0]) < 0.004
            face_r = np.uint8(min(cr * haze_lut[lz0, 0] + haze_lut[lz0, 1] + 0.5, 255.0))
            face_g = np.uint8(min(cg * haze_lut[lz0, 0] + haze_lut[lz0, 2] + 0.5, 255.0))
            face_b = np.uint8(min(cb * haze_lut[lz0, 0] + haze_lut[lz0, 3] + 0.5, 255.0))
            for row in range(r0, r1 + 1):
                xl, xr = 1e30, -1e30
                for k in range(m):
                    j = k + 1 if k + 1 < m else 0
                    va, vb = vs[k], vs[j]
                    if (va <= row < vb) or (vb <= row < va):
                        x = us[k] + (row - va) * slope[k]
                        xl = min(xl, x)
                        xr = max(xr, x)
                c0 = max(0, int(math.ceil(xl)))
                c1 = min(width - 1, int(math.floor(xr)))
                if c1 < c0:
                    continue
                # colour at both ends of the span, hazed by their depths, in 16.16 fixed point
                iz0 = a_u * c0 + a_v * row + a_c
                iz1 = a_u * c1 + a_v * row + a_c
                if iz0 <= 0.0 or iz1 <= 0.0:
                    continue
                lo, hi = row_lo[row], row_hi[row]
                if c0 >= lo and c1 <= hi and max(iz0, iz1) <= row_iz[row]:
                    continue
                far = min(iz0, iz1)
                if hi < lo:
                    row_lo[row], row_hi[row], row_iz[row] = c0, c1, far
                elif c0 <= hi + 1 and c1 >= lo - 1:
                    row_lo[row], row_hi[row], row_iz[row] = min(lo, c0), max(hi, c1), min(row_iz[row], far)
                elif c1 - c0 > hi - lo:
                    row_lo[row], row_hi[row], row_iz[row] = c0, c1, far
                if flat_haze:
                    idx = np.uint64(row * width + c0)
                    stop = idx + np.uint64(c1 - c0 + 1)
                    inv_z = np.float32(iz0)
                    while idx < stop:
                        if inv_z > zbuf[idx]:
                            zbuf[idx] = inv_z
                            o = np.uint64(3) * idx
                            image[o] = face_r
                            image[o + np.uint64(1)] = face_g
                            image[o + np.uint64(2)] = face_b
                        idx += np.uint64(1)
                        inv_z += a_u32
                    continue
                l0 = min(int(lut_inv_step / iz0), lut_n - 1)
                l1 = min(int(lut_inv_step / iz1), lut_n - 1)
                r_0 = min(cr * haze_lut[l0, 0] + haze_lut[l0, 1], 255.0)
                g_0 = min(cg * haze_lut[l0, 0] + haze_lut[l0, 2], 255.0)
                b_0 = min(cb * haze_lut[l0, 0] + haze_lut[l0, 3], 255.0)
                r_1 = min(cr * haze_lut[l1, 0] + haze_lut[l1, 1], 255.0)
                g_1 = min(cg * haze_lut[l1, 0] + haze_lut[l1, 2], 255.0)
                b_1 = min(cb * haze_lut[l1, 0] + haze_lut[l1, 3], 255.0)
                span = c1 - c0
                inv = 65536.0 / span if span > 0 else 0.0
                fr, fg, fb = np.int64(r_0 * 65536.0 + 32768.0), np.int64(g_0 * 65536.0 + 32768.0), np.int64(b_0 * 65536.0 + 32768.0)
                dr, dg, db = np.int64((r_1 - r_0) * inv), np.int64((g_1 - g_0) * inv), np.int64((b_1 - b_0) * inv)
                inv_z = np.float32(iz0)
                idx = np.uint64(row * width + c0)
                stop = idx + np.uint64(span + 1)
                while idx < stop:
                    if inv_z > zbuf[idx]:
                        zbuf[idx] = inv_z
                        o = np.uint64(3) * idx
                        image[o] = np.uint8(fr >> 16)
                        image[o + np.uint64(1)] = np.uint8(fg >> 16)
                        image[o + np.uint64(2)] = np.uint8(fb >> 16)
                    idx += np.uint64(1)
                    inv_z += a_u32
                    fr += dr
                    fg += dg
                    fb += db


@njit(cache=True, nogil=True)
def _finish(image, out, n, rain_pixel, rain_alpha, rain_rgb):
    """Rain streaks into the (H, W, 3) image, then the image channels first into ``out``."""
    for k in range(rain_pixel.shape[0]):
        a = rain_alpha[k]
        o = 3 * rain_pixel[k]
        for ch in range(3):
            v = image[o + ch]
            image[o + ch] = np.uint8(v + a * (rain_rgb[ch] - v) + 0.5)
    for i in range(n):
        out[i] = image[3 * i]
        out[n + i] = image[3 * i + 1]
        out[2 * n + i] = image[3 * i + 2]


# ---------------------------------------------------------------------------------
# the renderer

_LOOK_CACHE: "OrderedDict[tuple, list]" = OrderedDict()


@dataclass(frozen=True)
class _ViewLook:
    """Per camera and weather: the sky image and the ground's gain and offset."""

    sky: np.ndarray
    """(H, W, 3) uint8 sky (and haze below the horizon)."""
    gain: np.ndarray
    """(H - first ground row, W, 3) uint8 light on the ground x 128 (sun, sky, headlights, wetness, haze)."""
    add: np.ndarray
    """(H - first ground row, W, 3) uint8 sky reflection and haze added to the ground."""
    rain_pixels: tuple
    rain_alpha: tuple


class CameraRenderer:
    """Renders the three camera images of a town's scene.

    ``render(history)`` draws ``history[-1]`` (a ``Snapshot``) seen from its ego and
    returns ``{"rgb_left", "rgb_front", "rgb_right"}``, each ``(3, H, W)`` uint8.
    """

    def __init__(self, town: TownMap, size: tuple[int, int] = (480, 270), weather: str = "ClearNoon", rig: Mapping | None = None):
        self.town = town
        self.size = (int(size[0]), int(size[1]))
        self._rig = check_rig(rig)
        self.cameras = make_rig(self.size, self._rig)
        self.texture = town_texture(town)
        self.props = _town_props(town)
        self._levels = [self.texture.level_image(i) for i in range(self.texture.levels)]
        self._geometry = [_view_geometry(cam, float(self.texture.meta[0, 3]), self.texture.levels) for cam in self.cameras]
        w, h = self.size
        self._work = [np.empty((h, w, 3), np.uint8) for _ in self.cameras]
        self._zbuf = [np.empty(w * h, np.float32) for _ in self.cameras]
        self._rotations = [np.ascontiguousarray(c.rotation) for c in self.cameras]
        # per camera, for culling in the ego frame: position, heading, tan and sec of
        # the half field of view (horizontal, widened by the pitch), focal length, height
        views = []
        for c in self.cameras:
            forward = c.rotation[2]
            heading = forward[:2] / max(np.linalg.norm(forward[:2]), 1e-9)
            tan_h = (0.5 * c.width + 1.0) / c.intrinsics[0, 0] + abs(forward[2])
            views.append((c.position[0], c.position[1], heading[0], heading[1], tan_h, math.sqrt(1.0 + tan_h * tan_h), c.intrinsics[0, 0], c.position[2]))
        self._views = np.array(views, np.float64)
        self._translations = [np.ascontiguousarray(c.translation) for c in self.cameras]
        self._boxes = np.zeros((64, _BOX_WIDTH))
        self._looks: dict[str, list[_ViewLook]] = {}
        self.weather = ""
        self.set_weather(weather)

    # -- weather ----------------------------------------------------------------------------
    def set_weather(self, name: str) -> None:
        """Switch to another weather (ValueError for an unknown name); cheap after the first time."""
        self.look: WeatherLook = weather_look(name)
        self.weather = name
        if name not in self._looks:
            # the looks depend on the rig, the image size and the weather, not on the town:
            # kept per process for every renderer, least recently used dropped past a budget
            key = (self.size, tuple(sorted(self._rig.items())), name)
            views = _LOOK_CACHE.get(key)
            if views is None:
                views = [self._view_look(cam, geo, self.look) for cam, geo in zip(self.cameras, self._geometry)]
                _LOOK_CACHE[key] = views
                nbytes = sum(v.sky.nbytes + v.gain.nbytes + v.add.nbytes for v in views)
                while len(_LOOK_CACHE) > max(6, LOOK_CACHE_BYTES // max(nbytes, 1)):
                    _LOOK_CACHE.popitem(last=False)
            else:
                _LOOK_CACHE.move_to_end(key)
            self._looks = {name: views}
        look = self.look
        steps = (np.arange(HAZE_LUT_SIZE) + 0.5) * HAZE_LUT_STEP_M
        haze = 1.0 - np.exp(-steps / look.haze_distance_m)
        self._haze_lut = np.ascontiguousarray(np.stack([1.0 - haze, *(haze[None, :] * look.haze_rgb[:, None])], axis=1))

    def _view_look(self, camera: Camera, geo: _ViewGeometry, look: WeatherLook) -> _ViewLook:
        h, w = camera.height, camera.width
        elevation = geo.ray_elevation
        blend = np.clip(elevation / 0.6, 0.0, 1.0) ** 0.7
        sky = look.sky_horizon * (1.0 - blend[..., None]) + look.sky_zenith * blend[..., None]
        sky[elevation < 0] = look.haze_rgb
        sky_image = np.clip(sky + 0.5, 0, 255).astype(np.uint8)
        # ground light: sky and sun on a flat surface, headlights in the ego frame
        sun_up = max(0.0, float(look.sun_dir_world[2]))
        light = np.broadcast_to(look.ambient_rgb + look.sun_rgb * sun_up, geo.ground_xy.shape[:2] + (3,))
        gx, gy = geo.ground_xy[..., 0], geo.ground_xy[..., 1]
        if look.lights_on:
            angle = np.abs(np.arctan2(gy, gx - 2.0))
            beam = np.where(gx > 0.5, np.exp(-(angle / 0.32) ** 2) * np.clip(1.0 - (gx - 2.0) / 40.0, 0.0, 1.0) * np.clip(gx / 6.0, 0.0, 1.0), 0.0)
            light = light + 1.1 * beam[..., None] * np.array([1.0, 0.96, 0.86])
        wet = look.wetness
        depth = geo.ground_depth
        keep = np.exp(-depth / look.haze_distance_m)[..., None]
        # wet ground is darker and mirrors the sky more at grazing angles (far away)
        finite = np.where(np.isfinite(depth), np.maximum(depth, 2.0), 1e9)
        fresnel = (wet * np.clip(0.08 + 0.5 * (1.0 - 2.0 / finite) ** 4, 0.0, 0.6))[..., None]
        gain = light * (1.0 - 0.4 * wet) * (1.0 - fresnel) * keep
        reflection = 0.5 * (look.sky_horizon + look.sky_zenith)
        add = fresnel * reflection * keep + (1.0 - keep) * look.haze_rgb
        pixels, alphas = [], []
        if look.rain > 0:
            rng = np.random.default_rng(1234)
            for _ in range(RAIN_PATTERNS):
                p, a = _rain_pattern(rng, w, h, look.rain)
                pixels.append(p)
                alphas.append(a)
        return _ViewLook(
            sky=sky_image,
            gain=np.clip(gain * 128.0 + 0.5, 0, 255).astype(np.uint8),
            add=np.clip(add + 0.5, 0, 255).astype(np.uint8),
            rain_pixels=tuple(pixels),
            rain_alpha=tuple(alphas),
        )

    # -- rendering ---------------------------------------------------------------------------
    def render(self, history: Sequence[Snapshot] | Snapshot) -> dict[str, np.ndarray]:
        snap = history if isinstance(history, Snapshot) else history[-1]
        look = self.look
        count = self._collect(snap)
        ex, ey, eyaw = float(snap.ego[0]), float(snap.ego[1]), float(snap.ego[2])
        ec, es = math.cos(eyaw), math.sin(eyaw)
        sun_w = look.sun_dir_world
        sun_ego = np.array([ec * sun_w[0] + es * sun_w[1], -es * sun_w[0] + ec * sun_w[1], sun_w[2]])
        headlights = 0.9 if look.lights_on else 0.0
        tick = int(round(float(snap.t) / 0.1))
        tex = self.texture
        # ego ground (x, y, 1) -> texture pixel of level 0
        s0 = float(tex.meta[0, 3])
        ego_to_tex = np.array([[s0 * ec, -s0 * es, s0 * (ex - tex.x0) - 0.5], [-s0 * es, -s0 * ec, s0 * (tex.y_top - ey) - 0.5], [0.0, 0.0, 1.0]])
        frame = (count, ego_to_tex, sun_ego, headlights, tick)
        return {cam.name: self._render_camera(ci, frame) for ci, cam in enumerate(self.cameras)}

    def _collect(self, snap: Snapshot) -> int:
        """Fill ``self._boxes`` with the boxes of the scene that some camera may see."""
        props = self.props
        capacity = 8 + len(props.boxes) + len(props.lamps) + _PARTS_PER_VEHICLE * (len(snap.vehicle_pose) + 1) + 3 * len(snap.pedestrian_pose)
        if self._boxes.shape[0] < capacity:
            self._boxes = np.zeros((capacity + 64, _BOX_WIDTH))
        return _collect_boxes(self._boxes, self._views, snap.ego, snap.vehicle_id, snap.vehicle_pose, snap.vehicle_size, snap.vehicle_kind, snap.pedestrian_id,
                              snap.pedestrian_pose, props.boxes, props.lamps, snap.light_state, self.look.lights_on, MAX_OBJECT_DISTANCE_M,
                              MAX_BUILDING_DISTANCE_M, _PARTS_ARRAY, _PED_PARTS, _CAR_COLOURS, _SHIRT_COLOURS, _TROUSER_COLOURS, _SKIN, _LAMP_COLOURS,
                              _LAMP_OFF, _EGO_RGB)

    def _render_camera(self, ci: int, frame: tuple) -> np.ndarray:
        count, ego_to_tex, sun_ego, headlights, tick = frame
        cam, look = self.cameras[ci], self.look
        w, h = self.size
        self._render_ground(ci, ego_to_tex)
        k = cam.intrinsics
        _draw_boxes(self._work[ci].reshape(-1), self._zbuf[ci], w, h, self._boxes, count, 1 << ci, self._rotations[ci], self._translations[ci], k[0, 0],
                    k[1, 1], k[0, 2], k[1, 2], NEAR_M, sun_ego, look.sun_rgb, look.ambient_rgb, headlights, self._haze_lut, 1.0 / HAZE_LUT_STEP_M, _FACES,
                    _FACE_NORMALS)
        return self._finish_camera(ci, tick)

    def _render_ground(self, ci: int, ego_to_tex: np.ndarray) -> None:
        """Sky, and the town texture warped onto the ground rows, lit by the weather."""
        geo, view = self._geometry[ci], self._looks[self.weather][ci]
        w, h = self.size
        work = self._work[ci]
        matrices = np.matmul(np.matmul(geo.band_to_level, ego_to_tex @ geo.pixel_to_ground), geo.band_shift)
        for (r0, r1, level), matrix in zip(geo.bands, matrices):
            # bilinear where the texture is magnified (near), nearest in the prefiltered far levels
            interpolation = cv2.INTER_LINEAR if level < 2 else cv2.INTER_NEAREST
            cv2.warpPerspective(self._levels[level], matrix, (w, r1 - r0), dst=work[r0:r1], flags=interpolation | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_REPLICATE)
        g0 = geo.first_ground_row
        np.copyto(work[:g0], view.sky[:g0])
        ground = work[g0:]
        cv2.multiply(ground, view.gain, dst=ground, scale=1.0 / 128.0)
        cv2.add(ground, view.add, dst=ground)

    def _finish_camera(self, ci: int, tick: int) -> np.ndarray:
        """Rain into camera ``ci``'s image, then channels first into a new array."""
        view = self._looks[self.weather][ci]
        w, h = self.size
        flat = self._work[ci].reshape(-1)
        image = np.empty((3, h, w), np.uint8)
        i = tick % len(view.rain_pixels) if view.rain_pixels else -1
        _finish(flat, image.reshape(-1), w * h, view.rain_pixels[i] if i >= 0 else _NO_PIXELS, view.rain_alpha[i] if i >= 0 else _NO_ALPHA, _RAIN_RGB)
        return image

    def close(self) -> None:
        """Nothing to release (kept for symmetry with the envs' ``close``)."""


_EGO_RGB = np.array([232.0, 232.0, 236.0])
_SKIN = np.asarray(_SKIN_RGB, np.float64)
_LAMP_OFF = np.asarray(_LAMP_OFF_RGB, np.float64)
_RAIN_RGB = np.array([200.0, 205.0, 215.0])
_NO_PIXELS = np.zeros(0, np.int64)
_NO_ALPHA = np.zeros(0, np.float64)


def _rain_pattern(rng: np.random.Generator, width: int, height: int, intensity: float) -> tuple[np.ndarray, np.ndarray]:
    """Pixels and blend weights of one frame of rain streaks (slanted short lines)."""
    count = int(intensity * 0.004 * width * height) + 1
    length = max(3, int(round(0.05 * height)))
    x = rng.uniform(0, width, count)
    y = rng.uniform(-length, height, count)
    strength = rng.uniform(0.15, 0.35 + 0.2 * intensity, count)
    steps = np.arange(length)
    xs = np.rint(x[:, None] + 0.25 * steps[None, :]).astype(np.int64)
    ys = np.rint(y[:, None] + steps[None, :]).astype(np.int64)
    alpha = np.broadcast_to(strength[:, None], xs.shape)
    ok = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    pixel = (ys * width + xs)[ok]
    pixel, first = np.unique(pixel, return_index=True)
    return np.ascontiguousarray(pixel), np.ascontiguousarray(alpha[ok][first])
