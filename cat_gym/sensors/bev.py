"""Privileged bird's-eye-view (BEV) renderer, the teacher's input (DESIGN section 4).

The channels, their order and the pixel geometry are ``cat_gym.sensors.bev_layout``'s;
the town-sized static rasters are ``cat_gym.sensors.bev_static``'s.

Speed. The static layers are rasterised once per (town, pixels_per_meter) and cropped
per step with one nearest-neighbour ``cv2.warpAffine`` straight into the output (IPP
does the warp: its rounding is its own, so it is not redone by hand). Everything else
(clearing the output, unpacking the crop, the route, frame changes, culling, bicycle
rollouts, attention tests, rasterising boxes and stop lines) happens in one call of a
compiled numba kernel: per-box numpy or ``cv2.fillPoly`` calls each cost microseconds,
and ``fillPoly`` fills with the even-odd rule, so overlapping boxes drawn in one call
would cancel where they overlap. The kernel writes the exact union of the boxes (their
maximum, for stop lines of different colours). Its helpers are compiled without numba's
reference counting (``_nrt=False``; they allocate nothing): counting the arrays passed
to each call would cost more than drawing most boxes.

The renderer is a pure function of (town, history, route): it keeps no state
between calls, so rendering a scene log reproduces the live observations bit-exactly.
"""

from __future__ import annotations

import math
from typing import Sequence

import cv2
import numpy as np
from numba import njit

from cat_gym.sensors.bev_layout import (
    ATTENTION_SWEEP_S,
    BEV_CHANNEL_PRESETS,
    FORECAST_TIMES_S,
    HISTORY_INDICES,
    LIGHT_VALUES,
    PEDESTRIAN_HALF_EXTENT_M,
    ROUTE_MAX_POINTS,
    ROUTE_WIDTH_M,
    STOP_LINE_WIDTH_M,
)
from cat_gym.sensors.bev_static import static_layers
from cat_gym.world.queries import rects_overlap as _boxes_overlap
from cat_gym.world.state import DT_S, LIGHT_RED, Snapshot, TownMap

_WARP_FLAGS = cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP
_ROUTE_TOLERANCE = 0.25
"""Pixels: route points this close to the chord of their neighbours are not drawn."""

_FORECAST_STEP_TICKS = int(round(FORECAST_TIMES_S[0] / DT_S))  # forecasts every 5 ticks
assert all(abs(t - (i + 1) * FORECAST_TIMES_S[0]) < 1e-9 for i, t in enumerate(FORECAST_TIMES_S))
_SWEEP_TICKS = int(round(ATTENTION_SWEEP_S / DT_S))

# layout of the kernel's slot table: output channel of each layer, -1 where not drawn
_SLOT_VEHICLES, _SLOT_PEDESTRIANS, _SLOT_LIGHTS, _SLOT_FORECAST, _SLOT_ATTENTION = 0, 4, 8, 12, 17
_SLOT_ROAD, _SLOT_ROUTE, _SLOT_MARKS = 18, 19, 20
_SLOT_TABLE_SIZE = 21


# ---------------------------------------------------------------------------------
# compiled kernels: geometry in the world frame, drawing in pixels
#
# Drawing goes through a ``canvas`` tuple (flat, height, width, spans, slot_list,
# value_list): ``flat`` the (C, H, W) output as one C-contiguous vector, written
# through unsigned indices (numba's signed or 3-d indexing adds a negative-index
# fix-up to every store, which costs several times the store); ``spans`` (2, H)
# int64 scratch for the row spans of one box; ``slot_list`` / ``value_list`` (8,)
# int64 scratch for the channels (and values) that one box is drawn into.


@njit(cache=True, nogil=True, _nrt=False)
def _raise_span(flat, row_start, first, last, value):
    """Raise to ``value`` the pixels ``row_start + first .. row_start + last`` of ``flat``."""
    if value == 255:
        for k in range(row_start + np.uint64(first), row_start + np.uint64(last + 1)):
            flat[k] = 255
    else:
        for k in range(row_start + np.uint64(first), row_start + np.uint64(last + 1)):
            if flat[k] < value:
                flat[k] = value


@njit(cache=True, nogil=True, _nrt=False)
def _box_spans(canvas, col, row, fwd_col, fwd_row, half_length_px, half_width_px):
    """Row spans of the pixels whose centres lie in a rectangle, into the ``canvas`` spans.

    The rectangle is given in pixels: centre (col, row), unit forward axis
    (fwd_col, fwd_row) and half extents; its width axis is the perpendicular.
    A pixel is inside when it is within both slabs |d . axis| <= half extent, so
    each row's span comes from two intervals that move linearly with the row.
    Returns (first row, number of rows); row ``first + j`` holds the columns
    ``spans[0, j] .. spans[1, j]`` (none where the first exceeds the last).
    """
    height, width, spans = canvas[1], canvas[2], canvas[3]
    left_col, left_row = -fwd_row, fwd_col
    half_rows = half_length_px * abs(fwd_row) + half_width_px * abs(left_row)
    half_cols = half_length_px * abs(fwd_col) + half_width_px * abs(left_col)
    if not (row + half_rows >= 0.0 and row - half_rows <= height - 1.0 and col + half_cols >= 0.0 and col - half_cols <= width - 1.0):
        return 0, 0  # off the image (or not finite)
    # slab along an axis a: |dc a_c + dr a_r| <= h  ->  dc in [-dr a_r / a_c -+ h / |a_c|]
    if abs(fwd_col) > 1e-9:
        slope_1, half_1 = -fwd_row / fwd_col, half_length_px / abs(fwd_col)
    else:
        slope_1, half_1 = 0.0, np.inf  # the row range alone bounds this slab
    if abs(left_col) > 1e-9:
        slope_2, half_2 = -left_row / left_col, half_width_px / abs(left_col)
    else:
        slope_2, half_2 = 0.0, np.inf
    row_first = max(int(math.ceil(row - half_rows)), 0)
    row_last = min(int(math.floor(row + half_rows)), height - 1)
    count = row_last + 1 - row_first
    for j in range(count):  # branch-free, so that it vectorises
        dr = (row_first + j) - row
        lo = col + max(slope_1 * dr - half_1, slope_2 * dr - half_2)
        hi = col + min(slope_1 * dr + half_1, slope_2 * dr + half_2)
        # clipped to the image (a negative stop would wrap); first > last between two pixel centres
        first, last = max(int(math.ceil(lo)), 0), min(int(math.floor(hi)), width - 1)
        spans[0, j] = width if lo > hi else first
        spans[1, j] = last
    return row_first, count


@njit(cache=True, nogil=True, _nrt=False)
def _paint_spans(canvas, slot, value, row_first, count):
    """Raise to ``value`` the pixels of channel ``slot`` in the spans that ``_box_spans`` left."""
    flat, height, width, spans = canvas[0], canvas[1], canvas[2], canvas[3]
    row_start = np.uint64((slot * height + row_first) * width)
    for j in range(count):
        first, last = spans[0, j], spans[1, j]
        if first <= last:
            _raise_span(flat, row_start, first, last, value)
        row_start += np.uint64(width)


@njit(cache=True, nogil=True, _nrt=False)
def _fill_box(canvas, slot, value, col, row, fwd_col, fwd_row, half_length_px, half_width_px):
    """Raise to ``value`` the pixels of channel ``slot`` whose centres lie in a rectangle (``_box_spans``)."""
    row_first, count = _box_spans(canvas, col, row, fwd_col, fwd_row, half_length_px, half_width_px)
    _paint_spans(canvas, slot, value, row_first, count)


@njit(cache=True, nogil=True, _nrt=False)
def _fill_box_multi(canvas, n, col, row, fwd_col, fwd_row, half_length_px, half_width_px):
    """``_fill_box`` into the first ``n`` channels (and values) of the ``canvas`` slot / value lists."""
    row_first, count = _box_spans(canvas, col, row, fwd_col, fwd_row, half_length_px, half_width_px)
    slot_list, value_list = canvas[4], canvas[5]
    for m in range(n):
        _paint_spans(canvas, slot_list[m], value_list[m], row_first, count)


@njit(cache=True, nogil=True, _nrt=False)
def _box_in_pixels(x, y, cos_yaw, sin_yaw, half_length, half_width, frame):
    """A world-frame box in pixels: (visible, col, row, fwd_col, fwd_row, half_length_px, half_width_px).

    ``frame`` = (ego x, ego y, cos ego yaw, sin ego yaw, pixels_per_meter, ego
    column, ego row, cull radius m); a box beyond the cull radius is not visible.
    """
    dx, dy = x - frame[0], y - frame[1]
    ego_cos, ego_sin, ppm = frame[2], frame[3], frame[4]
    ex, ey = ego_cos * dx + ego_sin * dy, -ego_sin * dx + ego_cos * dy
    reach = frame[7] + half_length + half_width
    if ex * ex + ey * ey > reach * reach:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    # heading in the ego frame, then in pixels: ego x is up (-row), ego y is left (-col)
    c, s = ego_cos * cos_yaw + ego_sin * sin_yaw, ego_cos * sin_yaw - ego_sin * cos_yaw
    return True, frame[5] - ppm * ey, frame[6] - ppm * ex, -s, -c, ppm * half_length, ppm * half_width


@njit(cache=True, nogil=True, _nrt=False)
def _culled(x, y, half_length, half_width, frame):
    """``_box_in_pixels``'s cull test alone, which needs no heading."""
    dx, dy = x - frame[0], y - frame[1]
    ex, ey = frame[2] * dx + frame[3] * dy, -frame[3] * dx + frame[2] * dy
    reach = frame[7] + half_length + half_width
    return ex * ex + ey * ey > reach * reach


@njit(cache=True, nogil=True, _nrt=False)
def _draw_box(canvas, slot, value, x, y, cos_yaw, sin_yaw, half_length, half_width, frame):
    """Draw a world-frame box (centre, heading cos/sin, half extents) into channel ``slot``."""
    visible, col, row, fwd_col, fwd_row, hl_px, hw_px = _box_in_pixels(x, y, cos_yaw, sin_yaw, half_length, half_width, frame)
    if visible:
        _fill_box(canvas, slot, value, col, row, fwd_col, fwd_row, hl_px, hw_px)


@njit(cache=True, nogil=True, _nrt=False)
def _draw_box_multi(canvas, n, x, y, cos_yaw, sin_yaw, half_length, half_width, frame):
    """``_draw_box`` into the first ``n`` channels (and values) of the ``canvas`` slot / value lists."""
    visible, col, row, fwd_col, fwd_row, hl_px, hw_px = _box_in_pixels(x, y, cos_yaw, sin_yaw, half_length, half_width, frame)
    if visible:
        _fill_box_multi(canvas, n, col, row, fwd_col, fwd_row, hl_px, hw_px)


@njit(cache=True, nogil=True, _nrt=False)
def _yaw_rate_to_steer(yaw_rate, speed, length):
    """Scalar ``kinematics.yaw_rate_to_steer`` (same formula)."""
    sin_beta = min(max(yaw_rate * 0.5 * length / max(speed, 0.5), -0.99), 0.99)
    return math.atan(2.0 * math.tan(math.asin(sin_beta)))


@njit(cache=True, nogil=True, _nrt=False)
def _roll(x, y, yaw, speed, steer_rad, length_m, num_ticks, states):
    """Constant-control bicycle rollout of one vehicle into ``states`` (num_ticks + 1, 5).

    highway-env's explicit Euler update at ``DT_S`` (``kinematics.bicycle_step``):
    the motion direction yaw + beta turns by a constant angle per tick, so it is
    carried as a rotating unit vector instead of two trig calls per tick.
    Rows ``[x, y, cos yaw, sin yaw, yaw]`` after 0 .. num_ticks ticks.
    """
    speed = max(speed, 0.0)
    beta = math.atan(0.5 * math.tan(steer_rad))
    yaw_step = speed * math.sin(beta) / (0.5 * length_m) * DT_S
    move_cos, move_sin = math.cos(yaw + beta), math.sin(yaw + beta)
    turn_cos, turn_sin = math.cos(yaw_step), math.sin(yaw_step)
    beta_cos, beta_sin = math.cos(beta), math.sin(beta)
    step = speed * DT_S
    for k in range(num_ticks + 1):
        if k > 0:
            x += step * move_cos
            y += step * move_sin
            move_cos, move_sin = move_cos * turn_cos - move_sin * turn_sin, move_sin * turn_cos + move_cos * turn_sin
            yaw += yaw_step
        states[k, 0], states[k, 1], states[k, 4] = x, y, yaw
        states[k, 2] = move_cos * beta_cos + move_sin * beta_sin
        states[k, 3] = move_sin * beta_cos - move_cos * beta_sin


@njit(cache=True, nogil=True)
def bicycle_forecast(x, y, yaw, speed, steer_rad, length_m, num_ticks):
    """``kinematics.rollout`` at constant speed and steer, every tick (compiled).

    Inputs (N,); returns (num_ticks + 1, N, 3) ``[x, y, yaw]``, row 0 the start.
    Speeds are clipped at 0.
    """
    n = x.shape[0]
    out = np.empty((num_ticks + 1, n, 3))
    states = np.empty((num_ticks + 1, 5))
    for i in range(n):
        _roll(x[i], y[i], yaw[i], speed[i], steer_rad[i], length_m[i], num_ticks, states)
        for k in range(num_ticks + 1):
            out[k, i, 0], out[k, i, 1], out[k, i, 2] = states[k, 0], states[k, 1], states[k, 4]
    return out


@njit(cache=True, nogil=True, _nrt=False)
def _draw_frame_vehicles(canvas, slot, pose, size, frame):
    """Boxes of one frame's vehicles, ``size`` (N, 2) ``[length, width]``."""
    for i in range(pose.shape[0]):
        half_length, half_width = 0.5 * size[i, 0], 0.5 * size[i, 1]
        if _culled(pose[i, 0], pose[i, 1], half_length, half_width, frame):
            continue  # before the trigonometry
        _draw_box(canvas, slot, 255, pose[i, 0], pose[i, 1], math.cos(pose[i, 2]), math.sin(pose[i, 2]), half_length, half_width, frame)


@njit(cache=True, nogil=True, _nrt=False)
def _draw_frame_pedestrians(canvas, slot, pose, half_extent, frame):
    for i in range(pose.shape[0]):
        if _culled(pose[i, 0], pose[i, 1], half_extent, half_extent, frame):
            continue  # before the trigonometry
        _draw_box(canvas, slot, 255, pose[i, 0], pose[i, 1], math.cos(pose[i, 2]), math.sin(pose[i, 2]), half_extent, half_extent, frame)


@njit(cache=True, nogil=True, _nrt=False)
def _draw_stop_lines(canvas, slots, states_0, states_1, states_2, states_3, lights, frame):
    """Stop lines of the four history frames: one box per line, drawn with each frame's
    light value (where lines of different colours overlap, a channel holds the highest)."""
    slot_list, value_list = canvas[4], canvas[5]
    if slots[_SLOT_LIGHTS] < 0 and slots[_SLOT_LIGHTS + 1] < 0 and slots[_SLOT_LIGHTS + 2] < 0 and slots[_SLOT_LIGHTS + 3] < 0:
        return
    for i in range(lights.shape[0]):
        if _culled(lights[i, 0], lights[i, 1], lights[i, 4], lights[i, 5], frame):
            continue  # (the test that _draw_box_multi repeats) before gathering the four values
        n = 0
        if slots[_SLOT_LIGHTS] >= 0:
            slot_list[n], value_list[n] = slots[_SLOT_LIGHTS], LIGHT_VALUES[min(states_0[i], 2)]
            n += 1
        if slots[_SLOT_LIGHTS + 1] >= 0:
            slot_list[n], value_list[n] = slots[_SLOT_LIGHTS + 1], LIGHT_VALUES[min(states_1[i], 2)]
            n += 1
        if slots[_SLOT_LIGHTS + 2] >= 0:
            slot_list[n], value_list[n] = slots[_SLOT_LIGHTS + 2], LIGHT_VALUES[min(states_2[i], 2)]
            n += 1
        if slots[_SLOT_LIGHTS + 3] >= 0:
            slot_list[n], value_list[n] = slots[_SLOT_LIGHTS + 3], LIGHT_VALUES[min(states_3[i], 2)]
            n += 1
        _draw_box_multi(canvas, n, lights[i, 0], lights[i, 1], lights[i, 2], lights[i, 3], lights[i, 4], lights[i, 5], frame)


@njit(cache=True, nogil=True, _nrt=False)
def _clear_and_split_static(out, road_slot, marks_slot):
    """Zero every channel but the static ones, and unpack the static ones in place.

    The warp left the packed static codes (see ``StaticLayers.packed``) in the marks
    channel, or in the road channel where marks are not drawn.
    """
    size = out.shape[1] * out.shape[2]
    flat = out.reshape(-1)
    for channel in range(out.shape[0]):
        if channel != road_slot and channel != marks_slot:
            flat[channel * size : (channel + 1) * size] = 0  # a memset (an index loop over this range is not)
    if marks_slot >= 0:
        codes = flat[marks_slot * size : (marks_slot + 1) * size]
        if road_slot >= 0:
            road = flat[road_slot * size : (road_slot + 1) * size]
            for i in range(size):
                road[i] = (codes[i] & 1) * 255
        for i in range(size):
            code = codes[i]
            codes[i] = (code & 0xFE) | (code >> 7)
    elif road_slot >= 0:
        road = flat[road_slot * size : (road_slot + 1) * size]
        for i in range(size):
            road[i] = (road[i] & 1) * 255


@njit(cache=True, nogil=True, _nrt=False)
def _fill_capsule(canvas, slot, col_a, row_a, col_b, row_b, radius):
    """Set to 255 the pixels whose centres lie within ``radius`` of segment a-b."""
    flat, height, width = canvas[0], canvas[1], canvas[2]
    length = math.hypot(col_b - col_a, row_b - row_a)
    if length > 1e-9:
        axis_col, axis_row = (col_b - col_a) / length, (row_b - row_a) / length
    else:
        axis_col, axis_row = 1.0, 0.0
    # the body's slabs as in _fill_box; a slab whose axis is vertical bounds rows only
    vertical_body = abs(axis_col) <= 1e-9
    if not vertical_body:
        slope_1, half_1 = -axis_row / axis_col, 0.5 * length / abs(axis_col)
    else:
        slope_1, half_1 = 0.0, np.inf
    if abs(axis_row) > 1e-9:
        slope_2, half_2 = axis_col / axis_row, radius / abs(axis_row)
    else:
        slope_2, half_2 = 0.0, np.inf  # horizontal body: the row range is the width slab
    mid_col, mid_row = 0.5 * (col_a + col_b), 0.5 * (row_a + row_b)
    row_first = max(int(math.ceil(min(row_a, row_b) - radius)), 0)
    row_last = min(int(math.floor(max(row_a, row_b) + radius)), height - 1)
    for r in range(row_first, row_last + 1):
        lo, hi = np.inf, -np.inf
        # the capsule is convex: its row span is the hull of the discs' and the body's spans
        for centre_col, centre_row in ((col_a, row_a), (col_b, row_b)):
            dr = r - centre_row
            if abs(dr) <= radius:
                half = math.sqrt(radius * radius - dr * dr)
                lo, hi = min(lo, centre_col - half), max(hi, centre_col + half)
        dr = r - mid_row
        if length > 1e-9 and not (vertical_body and abs(dr) > 0.5 * length):
            body_lo = mid_col + max(slope_1 * dr - half_1, slope_2 * dr - half_2)
            body_hi = mid_col + min(slope_1 * dr + half_1, slope_2 * dr + half_2)
            if body_lo <= body_hi:
                lo, hi = min(lo, body_lo), max(hi, body_hi)
        if lo > hi:
            continue
        first, last = max(int(math.ceil(lo)), 0), min(int(math.floor(hi)), width - 1)
        if first <= last:
            _raise_span(flat, np.uint64((slot * height + r) * width), first, last, 255)


@njit(cache=True, nogil=True, _nrt=False)
def _draw_route(canvas, slot, route_xy, max_points, frame, radius_px, tolerance_px, scratch):
    """The route as a ``2 radius_px`` wide polyline; straight runs become one capsule.

    A point is skipped while the chord from the last kept point passes within
    ``tolerance_px`` of every point in between (an angular sleeve, linear time).
    """
    n = min(route_xy.shape[0], max_points)
    if n == 0:
        return
    ego_cos, ego_sin, ppm, col_ego, row_ego = frame[2], frame[3], frame[4], frame[5], frame[6]
    cols, rows = scratch[0], scratch[1]  # (max_points,) each
    for i in range(n):
        dx, dy = route_xy[i, 0] - frame[0], route_xy[i, 1] - frame[1]
        cols[i] = col_ego - ppm * (-ego_sin * dx + ego_cos * dy)
        rows[i] = row_ego - ppm * (ego_cos * dx + ego_sin * dy)
    anchor = 0
    lo, hi = -np.inf, np.inf
    ref_col, ref_row = 0.0, 0.0
    for m in range(1, n):
        d_col, d_row = cols[m] - cols[anchor], rows[m] - rows[anchor]
        distance = math.hypot(d_col, d_row)
        if distance <= tolerance_px:
            continue
        if lo == -np.inf and hi == np.inf:
            ref_col, ref_row = d_col / distance, d_row / distance
        angle = math.atan2(ref_col * d_row - ref_row * d_col, ref_col * d_col + ref_row * d_row)
        if angle < lo or angle > hi:
            _fill_capsule(canvas, slot, cols[anchor], rows[anchor], cols[m - 1], rows[m - 1], radius_px)
            anchor = m - 1
            d_col, d_row = cols[m] - cols[anchor], rows[m] - rows[anchor]
            distance = math.hypot(d_col, d_row)
            lo, hi = -np.inf, np.inf
            if distance <= tolerance_px:
                continue
            ref_col, ref_row = d_col / distance, d_row / distance
            angle = 0.0
        spread = math.asin(min(tolerance_px / distance, 1.0))
        lo, hi = max(lo, angle - spread), min(hi, angle + spread)
    _fill_capsule(canvas, slot, cols[anchor], rows[anchor], cols[n - 1], rows[n - 1], radius_px)


@njit(cache=True, nogil=True)
def _render_dynamic(
    out,
    slots,
    config,
    ego,
    route_xy,
    vehicle_pose_0,
    vehicle_pose_1,
    vehicle_pose_2,
    vehicle_pose_3,
    vehicle_size_0,
    vehicle_size_1,
    vehicle_size_2,
    vehicle_size_3,
    pedestrian_pose_0,
    pedestrian_pose_1,
    pedestrian_pose_2,
    pedestrian_pose_3,
    light_state_0,
    light_state_1,
    light_state_2,
    light_state_3,
    vehicle_speed,
    vehicle_yaw_rate,
    pedestrian_speed,
    lights,
):
    """Everything of the BEV but the warp of the static codes, from the four history frames.

    ``out`` (C, H, W) uint8 C-contiguous is written in full: on entry only the channel
    that holds the warped static codes (marks, else road; see
    ``_clear_and_split_static``) is defined. ``slots`` (_SLOT_TABLE_SIZE,) int64:
    output channel of each layer (-1 where not drawn); ``config``: pixels_per_meter,
    ego column, ego row, cull radius (m), route half width (px), pedestrian half
    extent (m); ``ego`` the current Snapshot.ego; ``lights`` (S, 6) stop-line boxes
    ``[x, y, cos, sin, half_length, half_width]``; frame index 3 is the current one.
    """
    frame = np.empty(8)
    frame[0], frame[1], frame[2], frame[3] = ego[0], ego[1], math.cos(ego[2]), math.sin(ego[2])
    frame[4], frame[5], frame[6], frame[7] = config[0], config[1], config[2], config[3]
    _clear_and_split_static(out, slots[_SLOT_ROAD], slots[_SLOT_MARKS])
    height, width = out.shape[1], out.shape[2]
    canvas = (out.reshape(-1), height, width, np.empty((2, height), np.int64), np.empty(8, np.int64), np.empty(8, np.int64))
    if slots[_SLOT_ROUTE] >= 0:
        _draw_route(canvas, slots[_SLOT_ROUTE], route_xy, ROUTE_MAX_POINTS, frame, config[4], _ROUTE_TOLERANCE, np.empty((2, ROUTE_MAX_POINTS)))
    if slots[_SLOT_VEHICLES] >= 0:
        _draw_frame_vehicles(canvas, slots[_SLOT_VEHICLES], vehicle_pose_0, vehicle_size_0, frame)
    if slots[_SLOT_VEHICLES + 1] >= 0:
        _draw_frame_vehicles(canvas, slots[_SLOT_VEHICLES + 1], vehicle_pose_1, vehicle_size_1, frame)
    if slots[_SLOT_VEHICLES + 2] >= 0:
        _draw_frame_vehicles(canvas, slots[_SLOT_VEHICLES + 2], vehicle_pose_2, vehicle_size_2, frame)
    if slots[_SLOT_VEHICLES + 3] >= 0:
        _draw_frame_vehicles(canvas, slots[_SLOT_VEHICLES + 3], vehicle_pose_3, vehicle_size_3, frame)
    half_extent = config[5]
    if slots[_SLOT_PEDESTRIANS] >= 0:
        _draw_frame_pedestrians(canvas, slots[_SLOT_PEDESTRIANS], pedestrian_pose_0, half_extent, frame)
    if slots[_SLOT_PEDESTRIANS + 1] >= 0:
        _draw_frame_pedestrians(canvas, slots[_SLOT_PEDESTRIANS + 1], pedestrian_pose_1, half_extent, frame)
    if slots[_SLOT_PEDESTRIANS + 2] >= 0:
        _draw_frame_pedestrians(canvas, slots[_SLOT_PEDESTRIANS + 2], pedestrian_pose_2, half_extent, frame)
    if slots[_SLOT_PEDESTRIANS + 3] >= 0:
        _draw_frame_pedestrians(canvas, slots[_SLOT_PEDESTRIANS + 3], pedestrian_pose_3, half_extent, frame)
    _draw_stop_lines(canvas, slots, light_state_0, light_state_1, light_state_2, light_state_3, lights, frame)
    _draw_forecasts_and_attention(
        canvas,
        slots,
        ego,
        frame,
        vehicle_pose_3,
        vehicle_size_3,
        vehicle_speed,
        vehicle_yaw_rate,
        pedestrian_pose_3,
        pedestrian_speed,
        light_state_3,
        lights,
        half_extent,
        np.empty((5 * _FORECAST_STEP_TICKS + 1, 5)),
        np.empty((5 * _FORECAST_STEP_TICKS + 1, 5)),
    )


@njit(cache=True, nogil=True, _nrt=False)
def _draw_forecasts_and_attention(
    canvas,
    slots,
    ego,
    frame,
    pose,
    size,
    vehicle_speed,
    vehicle_yaw_rate,
    pedestrian_pose,
    pedestrian_speed,
    light_state,
    lights,
    pedestrian_half_extent,
    ego_states,
    states,
):
    """Forecast channels and the attention channel, from the current frame.

    ``ego_states``, ``states``: (5 _FORECAST_STEP_TICKS + 1, 5) scratch for the rollouts.
    """
    attention = slots[_SLOT_ATTENTION]
    drawing_forecasts = False
    for j in range(5):
        drawing_forecasts = drawing_forecasts or slots[_SLOT_FORECAST + j] >= 0
    if not drawing_forecasts and attention < 0:
        return
    cull_m = frame[7]
    step_ticks, sweep_ticks = _FORECAST_STEP_TICKS, _SWEEP_TICKS
    num_ticks = 5 * step_ticks

    # the ego's own rollout at its current speed and steer
    _roll(ego[0], ego[1], ego[2], ego[3], ego[4], ego[5], num_ticks, ego_states)
    ehl, ehw = 0.5 * ego[5], 0.5 * ego[6]

    for i in range(pose.shape[0]):
        v = max(vehicle_speed[i], 0.0)
        hl, hw = 0.5 * size[i, 0], 0.5 * size[i, 1]
        dx, dy = pose[i, 0] - ego[0], pose[i, 1] - ego[1]
        reach = cull_m + hl + hw + num_ticks * DT_S * v
        if dx * dx + dy * dy > reach * reach:
            continue
        steer = _yaw_rate_to_steer(vehicle_yaw_rate[i], v, size[i, 0])
        _roll(pose[i, 0], pose[i, 1], pose[i, 2], v, steer, size[i, 0], num_ticks, states)
        met = False
        for j in range(5):
            k = (j + 1) * step_ticks
            slot = slots[_SLOT_FORECAST + j]
            if slot >= 0:
                _draw_box(canvas, slot, 255, states[k, 0], states[k, 1], states[k, 2], states[k, 3], hl, hw, frame)
            if attention >= 0 and not met:
                e = ego_states[k]
                met = _boxes_overlap(e[0], e[1], e[2], e[3], ehl, ehw, states[k, 0], states[k, 1], states[k, 2], states[k, 3], hl, hw)
        if attention >= 0:
            for k in range(sweep_ticks + 1):
                if met:
                    break
                e = ego_states[k]
                met = _boxes_overlap(e[0], e[1], e[2], e[3], ehl, ehw, states[0, 0], states[0, 1], states[0, 2], states[0, 3], hl, hw)
            if met:
                _draw_box(canvas, attention, 255, pose[i, 0], pose[i, 1], math.cos(pose[i, 2]), math.sin(pose[i, 2]), hl, hw, frame)

    if attention < 0:
        return
    h = pedestrian_half_extent
    for i in range(pedestrian_pose.shape[0]):
        x, y = pedestrian_pose[i, 0], pedestrian_pose[i, 1]
        v = max(pedestrian_speed[i], 0.0)
        dx, dy = x - ego[0], y - ego[1]
        reach = cull_m + 2.0 * h
        if dx * dx + dy * dy > reach * reach:
            continue
        c0, s0 = math.cos(pedestrian_pose[i, 2]), math.sin(pedestrian_pose[i, 2])
        met = False
        for k in range(sweep_ticks + 1):
            e = ego_states[k]
            met = met or _boxes_overlap(e[0], e[1], e[2], e[3], ehl, ehw, x, y, c0, s0, h, h)
        for j in range(1, 6):
            # walkers at constant velocity
            k = j * step_ticks
            t = k * DT_S
            e = ego_states[k]
            met = met or _boxes_overlap(e[0], e[1], e[2], e[3], ehl, ehw, x + v * t * c0, y + v * t * s0, c0, s0, h, h)
        if met:
            _draw_box(canvas, attention, 255, x, y, c0, s0, h, h, frame)

    # a red line farther than this from the ego's start fails _boxes_overlap's distance
    # test at every tick (the rollout stays within `travel` of its start; 1 m spare)
    travel = 0.0
    for k in range(num_ticks + 1):
        travel = max(travel, math.hypot(ego_states[k, 0] - ego[0], ego_states[k, 1] - ego[1]))
    for i in range(lights.shape[0]):
        if light_state[i] != LIGHT_RED:
            continue
        reach = travel + ehl + ehw + lights[i, 4] + lights[i, 5] + 1.0
        dx, dy = lights[i, 0] - ego[0], lights[i, 1] - ego[1]
        if dx * dx + dy * dy > reach * reach:
            continue
        for k in range(num_ticks + 1):
            e = ego_states[k]
            line = lights[i]
            if _boxes_overlap(e[0], e[1], e[2], e[3], ehl, ehw, line[0], line[1], line[2], line[3], line[4], line[5]):
                _draw_box(canvas, attention, 255, line[0], line[1], line[2], line[3], line[4], line[5], frame)
                break


# ---------------------------------------------------------------------------------
# renderer


def _float_rows(array: np.ndarray, columns: int) -> np.ndarray:
    if isinstance(array, np.ndarray) and array.dtype == np.float64 and array.ndim == 2:
        return array
    return np.asarray(array, dtype=np.float64).reshape(-1, columns)


class BevRenderer:
    """Renders the BEV of DESIGN section 4 from a town and a snapshot history.

    Args:
        town: the static map (lanes, stop lines); its static layers are built on
            first use and shared by every renderer of the process.
        size_px: image height and width H = W.
        pixels_per_meter: resolution.
        ego_offset_px: distance of the ego centre from the bottom edge.
        channels: a key of ``BEV_CHANNEL_PRESETS``; only those channels are drawn.

    ``render(history, route_xy)`` returns ``(num_channels, size_px, size_px)`` uint8.
    """

    def __init__(self, town: TownMap, size_px: int = 192, pixels_per_meter: float = 5.0, ego_offset_px: int = 40, channels: str = "full"):
        if channels not in BEV_CHANNEL_PRESETS:
            raise ValueError(f"channels must be one of {sorted(BEV_CHANNEL_PRESETS)}, got {channels!r}")
        if int(size_px) != size_px or size_px < 8:
            raise ValueError(f"size_px must be an integer >= 8, got {size_px!r}")
        if not pixels_per_meter > 0:
            raise ValueError(f"pixels_per_meter must be > 0, got {pixels_per_meter!r}")
        if int(ego_offset_px) != ego_offset_px or not 0 <= ego_offset_px < size_px:
            raise ValueError(f"ego_offset_px must be an integer in [0, size_px), got {ego_offset_px!r}")
        self.town = town
        self.size_px = int(size_px)
        self.pixels_per_meter = float(pixels_per_meter)
        self.ego_offset_px = int(ego_offset_px)
        self.channels = channels
        self.channel_indices = BEV_CHANNEL_PRESETS[channels]
        self.num_channels = len(self.channel_indices)
        self._slot = {full: i for i, full in enumerate(self.channel_indices)}
        self._static = static_layers(town, self.pixels_per_meter)

        ppm, size = self.pixels_per_meter, self.size_px
        self._ego_px = complex(0.5 * size - 0.5, size - self.ego_offset_px - 0.5)  # (column, row)
        cull_radius_m = (size / ppm) * 0.75 + 10.0
        route_radius_px = 0.5 * ROUTE_WIDTH_M * ppm
        self._config = np.array([ppm, self._ego_px.real, self._ego_px.imag, cull_radius_m, route_radius_px, PEDESTRIAN_HALF_EXTENT_M])

        slots = np.full(_SLOT_TABLE_SIZE, -1, np.int64)
        layers = (
            (0, _SLOT_ROAD, 1),
            (1, _SLOT_ROUTE, 1),
            (2, _SLOT_MARKS, 1),
            (3, _SLOT_VEHICLES, 4),
            (7, _SLOT_PEDESTRIANS, 4),
            (11, _SLOT_LIGHTS, 4),
            (15, _SLOT_FORECAST, 5),
            (20, _SLOT_ATTENTION, 1),
        )
        for first, offset, count in layers:
            for k in range(count):
                slots[offset + k] = self._slot.get(first + k, -1)
        self._slots = slots
        self._shape = (self.num_channels, self.size_px, self.size_px)
        self._warp_size = (self.size_px, self.size_px)
        self._origin_col, self._origin_row = self._static.origin_px.real, self._static.origin_px.imag
        # the warp writes the packed static codes into this channel, the kernel unpacks them
        self._code_slot = int(slots[_SLOT_MARKS] if slots[_SLOT_MARKS] >= 0 else slots[_SLOT_ROAD])
        self._no_route = np.zeros((0, 2))

        # stop lines as STOP_LINE_WIDTH_M thick boxes, world frame
        p0, p1 = np.asarray(town.light_p0, np.float64).reshape(-1, 2), np.asarray(town.light_p1, np.float64).reshape(-1, 2)
        along = p1 - p0
        length = np.hypot(along[:, 0], along[:, 1])
        direction = np.where(length[:, None] > 0, along / np.maximum(length, 1e-12)[:, None], [1.0, 0.0])
        self._lights = np.ascontiguousarray(
            np.column_stack([0.5 * (p0 + p1), direction, 0.5 * length, np.full(len(length), 0.5 * STOP_LINE_WIDTH_M)])
        )

    def render(self, history: Sequence[Snapshot], route_xy: np.ndarray) -> np.ndarray:
        """BEV of the last snapshot of ``history`` (oldest first, 10 Hz).

        ``route_xy`` (K, 2): world points of the dense route ahead of the ego. A
        history shorter than 16 snapshots reuses its oldest one for older frames.
        Snapshot arrays are used as they are (float64 poses, uint8 light states);
        other dtypes work but compile the kernel once more.
        """
        n = len(history)
        if n >= 16:
            f0, f1, f2, f3 = history[-16], history[-11], history[-6], history[-1]
        elif n > 0:
            f0, f1, f2, f3 = (history[max(i, -n)] for i in HISTORY_INDICES)
        else:
            raise ValueError("history must hold at least the current snapshot")
        ego = f3.ego
        out = np.empty(self._shape, np.uint8)
        if self._code_slot >= 0:
            self._crop_static(ego, out[self._code_slot])
        route = _float_rows(route_xy, 2) if len(route_xy) else self._no_route
        _render_dynamic(
            out,
            self._slots,
            self._config,
            ego,
            route,
            f0.vehicle_pose,
            f1.vehicle_pose,
            f2.vehicle_pose,
            f3.vehicle_pose,
            f0.vehicle_size,
            f1.vehicle_size,
            f2.vehicle_size,
            f3.vehicle_size,
            f0.pedestrian_pose,
            f1.pedestrian_pose,
            f2.pedestrian_pose,
            f3.pedestrian_pose,
            f0.light_state,
            f1.light_state,
            f2.light_state,
            f3.light_state,
            f3.vehicle_speed,
            f3.vehicle_yaw_rate,
            f3.pedestrian_speed,
            self._lights,
        )
        return out

    def _crop_static(self, ego: np.ndarray, dst: np.ndarray) -> None:
        """Warp the packed static codes under the BEV into ``dst`` (H, W) uint8, by one nearest-neighbour warp."""
        ppm = self.pixels_per_meter
        yaw = float(ego[2])
        c, s = math.cos(yaw), math.sin(yaw)
        cu, cv = self._ego_px.real, self._ego_px.imag
        ego_col = ppm * float(ego[0]) + self._origin_col
        ego_row = -ppm * float(ego[1]) + self._origin_row
        # BEV pixel (column u, row v) -> town pixel, for WARP_INVERSE_MAP
        matrix = np.array([[s, -c, ego_col + c * cv - s * cu], [c, s, ego_row - s * cv - c * cu]])
        # positional arguments: keywords cost the binding a microsecond
        cv2.warpAffine(self._static.packed, matrix, self._warp_size, dst, _WARP_FLAGS, cv2.BORDER_CONSTANT, 0)
