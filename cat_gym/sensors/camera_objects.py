"""The objects of the camera images: a town's static props and the scene's boxes, in compiled kernels.

Buildings, poles, parked cars, traffic-light poles and heads with their lamps, vehicles (body,
cabin, lights; vans and trucks taller, bicycles with riders), pedestrians and the ego's own bonnet
and roof are boxes. ``collect_boxes`` gathers, per frame and in the ego frame, the boxes some
camera may see; ``draw_boxes`` fills one camera's image with them: each visible face is clipped at
the near plane, projected and filled with a z-buffer, so near things hide far ones whatever the
drawing order; faces are shaded by the sun and sky (and headlights at night), lamps and lights are
emissive, and everything fades into haze with its per-pixel depth. ``camera.CameraRenderer``
draws the sky and the ground first and calls both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from cat_gym.world.state import STATIC_BUILDING, STATIC_PARKED_CAR, STATIC_POLE, Snapshot, TownMap

MAX_OBJECT_DISTANCE_M = 100.0
"""Vehicles, pedestrians, poles and lights farther from the ego than this are not drawn."""
MAX_BUILDING_DISTANCE_M = 120.0
"""Buildings are drawn up to this distance (they frame the streets at the horizon)."""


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
class TownProps:
    boxes: np.ndarray
    """(B, 10) static boxes, world frame: x, y, z0, z1, yaw, half length, half width, r, g, b."""
    lamps: np.ndarray
    """(S * 3, 8) lamp boxes: x, y, z0, z1, yaw, half size, stop line, lamp (0 red, 1 yellow, 2 green)."""


_PROPS_CACHE: dict[tuple, TownProps] = {}


def town_props(town: TownMap) -> TownProps:
    """The static boxes and lamps of ``town`` (built once per town and process)."""
    key = (town.name, town.fingerprint())
    if key not in _PROPS_CACHE:
        _PROPS_CACHE[key] = _build_props(town)
    return _PROPS_CACHE[key]


def _build_props(town: TownMap) -> TownProps:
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
    return TownProps(boxes=np.ascontiguousarray(boxes), lamps=np.asarray(lamps, np.float64).reshape(-1, 8))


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
    """Boxes (world frame, the columns of ``TownProps.boxes``) of one vehicle; Python twin of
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
BOX_WIDTH = 13
"""Columns of a per-frame box record (``collect_boxes``)."""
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


_EGO_RGB = np.array([232.0, 232.0, 236.0])
_SKIN = np.asarray(_SKIN_RGB, np.float64)
_LAMP_OFF = np.asarray(_LAMP_OFF_RGB, np.float64)

def box_capacity(props: TownProps, snap: Snapshot) -> int:
    """Rows of a box table large enough for every box of ``snap`` (``collect_boxes``)."""
    return 8 + len(props.boxes) + len(props.lamps) + _PARTS_PER_VEHICLE * (len(snap.vehicle_pose) + 1) + 3 * len(snap.pedestrian_pose)


def collect_boxes(out: np.ndarray, views: np.ndarray, snap: Snapshot, props: TownProps, lights_on: bool) -> int:
    """Fill ``out`` ((``box_capacity`` or more, ``BOX_WIDTH``)) with the ego-frame boxes of ``snap`` that some camera of
    ``views`` (per camera: position, heading, tan and sec of the half field of view, focal length, height) may see;
    returns their count."""
    return _collect_boxes(out, views, snap.ego, snap.vehicle_id, snap.vehicle_pose, snap.vehicle_size, snap.vehicle_kind, snap.pedestrian_id,
                          snap.pedestrian_pose, props.boxes, props.lamps, snap.light_state, lights_on, MAX_OBJECT_DISTANCE_M,
                          MAX_BUILDING_DISTANCE_M, _PARTS_ARRAY, _PED_PARTS, _CAR_COLOURS, _SHIRT_COLOURS, _TROUSER_COLOURS, _SKIN, _LAMP_COLOURS,
                          _LAMP_OFF, _EGO_RGB)


def draw_boxes(image, zbuf, width, height, boxes, count, camera_bit, rot, trans, intrinsics, near, sun_ego, sun_rgb, ambient, headlights, haze_lut,
               lut_inv_step) -> None:
    """Draw ``boxes[:count]`` seen by camera ``camera_bit`` into the flat (H * W * 3) ``image`` over its ground and sky
    (``zbuf`` (H * W,) float32 is overwritten)."""
    k = intrinsics
    _draw_boxes(image, zbuf, width, height, boxes, count, camera_bit, rot, trans, k[0, 0], k[1, 1], k[0, 2], k[1, 2], near, sun_ego, sun_rgb,
                ambient, headlights, haze_lut, lut_inv_step, _FACES, _FACE_NORMALS)
