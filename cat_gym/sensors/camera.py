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
3. Objects (``camera_objects.py``): buildings, poles, parked cars, traffic lights,
   vehicles, pedestrians and the ego's own bonnet and roof are boxes, filled with a
   z-buffer, shaded by the weather's light and faded into its haze.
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
from cat_gym.sensors.camera_objects import BOX_WIDTH, box_capacity, collect_boxes, draw_boxes, town_props
from cat_gym.world.state import Snapshot, TownMap

CAMERA_NAMES = ("rgb_left", "rgb_front", "rgb_right")
DEFAULT_RIG = {"yaws_deg": (60.0, 0.0, -60.0), "fov_deg": 64.0, "x_m": -1.5, "y_m": 0.0, "z_m": 2.0, "pitch_deg": 0.0}
"""CaT's rig. ``camera_rig`` settings override any of these keys."""
NEAR_M = 0.05
"""Near clipping plane."""
MIN_BAND_ROWS = 12
"""Ground bands (one texture level each) are at least this many rows high (but the last)."""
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
        self.props = town_props(town)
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
        self._boxes = np.zeros((64, BOX_WIDTH))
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
        capacity = box_capacity(self.props, snap)
        if self._boxes.shape[0] < capacity:
            self._boxes = np.zeros((capacity + 64, BOX_WIDTH))
        return collect_boxes(self._boxes, self._views, snap, self.props, self.look.lights_on)

    def _render_camera(self, ci: int, frame: tuple) -> np.ndarray:
        count, ego_to_tex, sun_ego, headlights, tick = frame
        cam, look = self.cameras[ci], self.look
        w, h = self.size
        self._render_ground(ci, ego_to_tex)
        draw_boxes(self._work[ci].reshape(-1), self._zbuf[ci], w, h, self._boxes, count, 1 << ci, self._rotations[ci], self._translations[ci],
                   cam.intrinsics, NEAR_M, sun_ego, look.sun_rgb, look.ambient_rgb, headlights, self._haze_lut, 1.0 / HAZE_LUT_STEP_M)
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
