"""Background vehicles as a structure of arrays.

Every vehicle rides a lane of the town at arc length ``s`` and picks, at random,
the successor lane it will take next (its own route, one lane ahead). A tick is
a handful of vectorised operations:

* leaders: all vehicles (and the egos that are on a lane) sorted by
  ``(lane, s)``; the leader of a vehicle is the next entry on its lane, or the
  first one on its next lane (and the one after a connector);
* stop points: red and yellow lights at the end of the lane, and yielding before
  a junction connector that crosses an occupied one;
* obstacles in a forward box: the egos and pedestrians on the road;
* IDM longitudinal control (own parameters, see REFERENCE.md for highway-env's),
  then motion along the lane polylines;
* lane changes on multi-lane roads when the neighbour lane has clearly more room
  and a safe gap behind.

The egos (one in the single-agent envs, several in ``CatUrbanMulti-v0``) enter as
arrays: ``egos`` (E, 6) ``[x, y, yaw, speed, length, width]`` with their lane
positions ``ego_lanes`` (E,) (-1 off every lane) and ``ego_s`` (E,), so one
compiled tick serves any number of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from cat_gym.world.state import (
    DT_S,
    LIGHT_RED,
    LIGHT_YELLOW,
    VEHICLE_BICYCLE,
    VEHICLE_CAR,
    VEHICLE_TRUCK,
    VEHICLE_VAN,
    TownMap,
)

_KEY = 1.0e5
EXTRA_SPAWN_OFFSET_M = 18.0
LANE_CHANGE_EVERY = 10
"""Lane changes are considered every this many ticks (for speed) ..."""
LANE_CHANGE_PROBABILITY = 0.2
"""... by this fraction of the vehicles (about 2 % of them per tick)."""
LANE_CHANGE_LATERAL_MPS = 1.0
"""Vehicles beyond the town's spawn points go this far (x 0.5) past one."""  # lane stride of the (lane, s) sort key; lanes are far shorter


@dataclass(frozen=True)
class IdmParams:
    comfort_accel_mps2: float = 2.5
    comfort_decel_mps2: float = 4.5
    max_decel_mps2: float = 9.0
    min_gap_m: float = 2.5
    time_gap_s: float = 1.3
    delta: float = 4.0
    lateral_accel_mps2: float = 2.2
    """Speed through curves: v <= sqrt(lateral_accel / curvature)."""


# kind: (probability, length_m, width_m, cruise speed factor)
VEHICLE_TYPES = {
    VEHICLE_CAR: (0.72, 4.6, 1.9, 1.0),
    VEHICLE_VAN: (0.12, 5.4, 2.1, 0.95),
    VEHICLE_TRUCK: (0.08, 8.0, 2.5, 0.85),
    VEHICLE_BICYCLE: (0.08, 1.8, 0.7, 0.5),
}


class BackgroundTraffic:
    """All background vehicles of one world."""

    def __init__(self, town: TownMap, params: IdmParams = IdmParams()):
        self.town = town
        self.p = params
        self.lane_max_speed = self._lane_max_speed()
        self.is_connector = town.lane_junction >= 0
        self.num_successors = (town.lane_successors >= 0).sum(axis=1)
        self._idm = np.array([params.comfort_accel_mps2, params.comfort_decel_mps2, params.max_decel_mps2,
                              params.min_gap_m, params.time_gap_s, params.delta])
        self._alloc(0)

    def _lane_max_speed(self) -> np.ndarray:
        t = self.town
        out = t.lane_speed_limit_mps.copy()
        for lane in range(t.num_lanes):
            sl = t.lane_slice(lane)
            yaw = np.unwrap(t.lane_point_yaw[sl])
            length = max(t.lane_length_m[lane], 1.0)
            # curvature over 5 m windows
            step = t.lane_step_m[lane]
            w = max(1, int(5.0 / step))
            if len(yaw) > w:
                kappa = np.abs(yaw[w:] - yaw[:-w]).max() / (w * step)
            else:
                kappa = abs(yaw[-1] - yaw[0]) / length
            if kappa > 1e-4:
                out[lane] = min(out[lane], np.sqrt(self.p.lateral_accel_mps2 / kappa))
        return np.maximum(out, 2.5)

    def _alloc(self, n: int) -> None:
        self.id = np.zeros(n, dtype=np.int32)
        self.lane = np.zeros(n, dtype=np.int64)
        self.s = np.zeros(n)
        self.speed = np.zeros(n)
        self.cruise = np.zeros(n)
        self.length = np.zeros(n)
        self.width = np.zeros(n)
        self.kind = np.zeros(n, dtype=np.int8)
        self.next_lane = np.zeros(n, dtype=np.int64)
        self.lateral = np.zeros(n)
        self.wait_s = np.zeros(n)
        self.xy = np.zeros((n, 2))
        self.pose = np.zeros((n, 3))
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.yaw = np.zeros(n)
        self.yaw_rate = np.zeros(n)
        self.size = np.zeros((n, 2))
        self.half_diagonal = np.zeros(n)
        self._gap = np.full(n, np.inf)
        self._tick = 0

    @property
    def count(self) -> int:
        return int(self.id.shape[0])

    # ------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, count: int | None, keep_clear_xy: np.ndarray | None = None, keep_clear_m: float = 15.0, first_id: int = 1) -> None:
        """Place ``count`` vehicles on the town's spawn points (None: on every free one;
        beyond their number, more are placed between spawn points).

        ``keep_clear_xy`` (2,) or (K, 2): points (the egos' starts) that no vehicle is
        placed within ``keep_clear_m`` of."""
        t = self.town
        lanes, ss = t.spawn_lane.astype(np.int64), t.spawn_s.copy()
        if count is not None and count > len(lanes):  # extra slots half-way between spawn points
            extra_s = ss + 0.5 * EXTRA_SPAWN_OFFSET_M
            ok = extra_s < t.lane_length_m[lanes] - 4.0
            lanes = np.concatenate([lanes, lanes[ok]])
            ss = np.concatenate([ss, extra_s[ok]])
        if keep_clear_xy is not None and len(lanes):
            pts = self._points(lanes, ss)[0]
            keep = np.asarray(keep_clear_xy, dtype=np.float64)
            if keep.ndim == 1:
                far = np.linalg.norm(pts - keep, axis=1) > keep_clear_m
            else:
                far = np.linalg.norm(pts[:, None, :] - keep[None], axis=2).min(axis=1, initial=np.inf) > keep_clear_m
            lanes, ss = lanes[far], ss[far]
        if count is None:
            count = len(lanes)
        if count > len(lanes):
            raise ValueError(f"{t.name} has room for {len(lanes)} vehicles, {count} requested")
        pick = np.sort(rng.permutation(len(lanes))[:count])
        self._alloc(count)
        self.id[:] = np.arange(first_id, first_id + count)
        self.lane[:] = lanes[pick]
        self.s[:] = ss[pick]
        kinds = np.array(list(VEHICLE_TYPES))
        probs = np.array([v[0] for v in VEHICLE_TYPES.values()])
        self.kind[:] = rng.choice(kinds, size=count, p=probs / probs.sum())
        scale = rng.uniform(0.95, 1.05, size=count)
        self.length[:] = np.array([VEHICLE_TYPES[k][1] for k in self.kind]) * scale
        self.width[:] = np.array([VEHICLE_TYPES[k][2] for k in self.kind]) * scale
        self.cruise[:] = np.array([VEHICLE_TYPES[k][3] for k in self.kind]) * rng.uniform(0.85, 1.05, size=count)
        self.speed[:] = 0.0
        self.next_lane[:] = self._choose_next(self.lane, rng)
        self.size = np.stack([self.length, self.width], axis=-1)
        self.half_diagonal = 0.5 * np.hypot(self.length, self.width)
        self._tick = 0
        self._update_poses(first=True)

    def _choose_next(self, lanes: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        u = rng.random(len(lanes))
        return np.array([_pick_successor(self.town.lane_successors, self.num_successors, int(lane), float(v)) for lane, v in zip(lanes, u)],
                        dtype=np.int64)

    def _points(self, lanes: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Centre-line points (n, 2) and yaw (n,) at arc lengths ``s`` of ``lanes``."""
        t = self.town
        u = s / t.lane_step_m[lanes]
        k = np.clip(u.astype(np.int64), 0, t.lane_num_points[lanes] - 2)
        i = t.lane_start[lanes] + k
        p0 = t.lane_points[i]
        f = np.clip(u - k, 0.0, 1.0)[:, None]
        return p0 + (t.lane_points[i + 1] - p0) * f, t.lane_point_yaw[i]

    def _update_poses(self, first: bool = False) -> None:
        t = self.town
        n = self.count
        xy, yaw, yaw_rate, pose = np.empty((n, 2)), np.empty(n), np.empty(n), np.empty((n, 3))
        _lane_poses(self.lane, self.s, self.lateral, t.lane_start, t.lane_num_points, t.lane_step_m, t.lane_points,
                    t.lane_point_yaw, self.yaw, DT_S, xy, yaw, yaw_rate, first, pose)
        # new arrays every tick: snapshots may keep references to the old ones
        self.xy, self.yaw, self.yaw_rate, self.pose = xy, yaw, yaw_rate, pose
        self.x, self.y = xy[:, 0], xy[:, 1]

    # ------------------------------------------------------------------------------------
    def step(self, rng: np.random.Generator, light_state: np.ndarray, egos: np.ndarray, ego_lanes: np.ndarray, ego_s: np.ndarray,
             obstacle_xy: np.ndarray, dt_s: float = DT_S) -> None:
        """Advance one tick.

        ``egos`` (E, 6) float64 ``[x, y, yaw, speed, length, width]`` of the egos every
        vehicle reacts to (leaders in lane order, obstacles in its forward box);
        ``ego_lanes`` (E,) int64 and ``ego_s`` (E,) float64 their lane positions (lane -1
        when off every lane). ``obstacle_xy`` (K, 2): pedestrians on the road.
        """
        n = self.count
        if n == 0:
            return
        t = self.town
        # lane changes decided on the gaps of the last tick, then one compiled tick
        self._tick += 1
        if self._tick % LANE_CHANGE_EVERY == 0:
            self._lane_changes(rng, self._gap, ego_lanes, ego_s)
        rnd = rng.random(n)
        light_state = light_state if len(light_state) else np.zeros(1, dtype=np.uint8)
        xy, yaw, yaw_rate, pose = np.empty((n, 2)), np.empty(n), np.empty(n), np.empty((n, 3))
        self._gap = _traffic_step(
            self.lane, self.s, self.speed, self.cruise, self.length, self.width, self.next_lane, self.wait_s,
            self.xy, self.yaw, rnd, self.lateral,
            t.lane_length_m, t.lane_light, self.is_connector, t.lane_conflicts, self.lane_max_speed, t.lane_successors,
            self.num_successors, t.lane_start, t.lane_num_points, t.lane_step_m, t.lane_points, t.lane_point_yaw,
            light_state, egos, ego_lanes, ego_s, obstacle_xy, self._idm, dt_s, LANE_CHANGE_LATERAL_MPS * dt_s, xy, yaw, yaw_rate, pose,
        )
        # new arrays every tick: snapshots may keep references to the old ones
        self.xy, self.yaw, self.yaw_rate, self.pose = xy, yaw, yaw_rate, pose
        self.x, self.y = xy[:, 0], xy[:, 1]

    def _lane_changes(self, rng: np.random.Generator, gap: np.ndarray, ego_lanes: np.ndarray, ego_s: np.ndarray) -> None:
        t = self.town
        _lane_change_kernel(self.lane, self.s, self.speed, self.length, self.lateral, self.kind, self.next_lane, gap,
                            rng.random((self.count, 3)), self.is_connector, t.lane_length_m, t.lane_left, t.lane_right,
                            t.lane_width_m, t.lane_successors, self.num_successors, ego_lanes, ego_s,
                            LANE_CHANGE_PROBABILITY, VEHICLE_BICYCLE)


@numba.njit(cache=True)
def _pick_successor(successors, num_succ, lane, u):
    """The successor of ``lane`` picked by a uniform draw ``u`` in [0, 1); -1 at a dead end."""
    k = num_succ[lane]
    if k == 0:
        return -1
    return successors[lane, min(int(u * k), k - 1)]


@numba.njit(cache=True)
def _lane_order(lane, s, ego_lane, ego_s):
    """All vehicles, then the egos that are on a lane, sorted by (lane, s): the order,
    the sorted keys ``lane * 1e5 + s`` and ``ego_of``, the ego behind each entry
    ``n + m`` of the order (``n`` vehicles)."""
    n = lane.shape[0]
    m = 0
    for k in range(ego_lane.shape[0]):
        if ego_lane[k] >= 0:
            m += 1
    key = np.empty(n + m)
    ego_of = np.empty(m, dtype=np.int64)
    for i in range(n):
        key[i] = lane[i] * _KEY + s[i]
    m = 0
    for k in range(ego_lane.shape[0]):
        if ego_lane[k] >= 0:
            key[n + m] = ego_lane[k] * _KEY + ego_s[k]
            ego_of[m] = k
            m += 1
    order = np.argsort(key)
    return order, key[order], ego_of


@numba.njit(cache=True)
def _lane_change_kernel(lane, s, speed, length, lateral, kind, next_lane, gap, rnd, is_conn, lane_len, lane_left, lane_right,
                        lane_width, successors, num_succ, ego_lane, ego_s, probability, bicycle):
    """Lane changes on multi-lane roads (in place): a vehicle held up (gap < 25 m) moves to a
    neighbour lane with at least 8 m more room ahead and a safe gap behind."""
    n = lane.shape[0]
    order, sorted_key, ego_of = _lane_order(lane, s, ego_lane, ego_s)
    total = order.shape[0]
    for i in range(n):
        if rnd[i, 0] >= probability or is_conn[lane[i]] or lateral[i] != 0.0 or kind[i] == bicycle:
            continue
        li = lane[i]
        if s[i] <= 5.0 or lane_len[li] - s[i] <= 30.0 or gap[i] >= 25.0:
            continue
        go_left = rnd[i, 1] < 0.5
        target = lane_left[li] if go_left else lane_right[li]
        if target < 0:
            continue
        s_t = s[i] * lane_len[target] / lane_len[li]
        pos = np.searchsorted(sorted_key, target * _KEY + s_t)
        ahead, behind, back_v = np.inf, np.inf, 0.0
        if pos < total:
            j = order[pos]
            lj = lane[j] if j < n else ego_lane[ego_of[j - n]]
            if lj == target:
                ahead = (s[j] if j < n else ego_s[ego_of[j - n]]) - s_t - length[i]
        if pos > 0:
            j = order[pos - 1]
            lj = lane[j] if j < n else ego_lane[ego_of[j - n]]
            if lj == target:
                behind = s_t - (s[j] if j < n else ego_s[ego_of[j - n]]) - length[i]
                back_v = speed[j] if j < n else 0.0
        if ahead > min(gap[i], 1e6) + 8.0 and ahead > 8.0 and behind > 6.0 + 1.2 * back_v:
            lane[i] = target
            s[i] = s_t
            lateral[i] = -lane_width[target] if go_left else lane_width[target]
            next_lane[i] = _pick_successor(successors, num_succ, target, rnd[i, 2])


@numba.njit(cache=True)
def _traffic_step(lane, s, speed, cruise, length, width, next_lane, wait_s, xy, yaw, rnd, lateral,
                  lane_len, lane_light, is_conn, conflicts, lane_vmax, successors, num_succ,
                  lane_start, lane_num_points, lane_step, points, point_yaw, light_state,
                  ego, ego_lane, ego_s, obstacles, idm, dt, lateral_step, xy_out, yaw_out, yaw_rate_out, pose_out):
    """One tick of all vehicles: leaders, stop points, obstacles, IDM, motion along lanes.

    Updates ``lane, s, speed, next_lane, wait_s`` in place, writes the new poses into
    ``xy_out, yaw_out, yaw_rate_out`` and returns the gap (m) to what each vehicle
    followed (inf when free). ``idm`` = [a_max, b_comf, b_max, s0, time_gap, delta];
    ``ego`` (E, 6) with ``ego_lane``, ``ego_s`` (E,) as in ``BackgroundTraffic.step``."""
    a_max, b_comf, b_max, s0, time_gap, delta = idm[0], idm[1], idm[2], idm[3], idm[4], idm[5]
    inv_2sqrt_ab = 1.0 / (2.0 * math.sqrt(a_max * b_comf))
    n = lane.shape[0]
    num_lanes = lane_len.shape[0]
    num_egos = ego.shape[0]
    order, _, ego_of = _lane_order(lane, s, ego_lane, ego_s)
    total = order.shape[0]
    sorted_lane = np.empty(total, dtype=np.int64)
    for r in range(total):
        i = order[r]
        sorted_lane[r] = lane[i] if i < n else ego_lane[ego_of[i - n]]
    nxt_same = -np.ones(total, dtype=np.int64)
    first_on = -np.ones(num_lanes, dtype=np.int64)
    occupancy = np.zeros(num_lanes, dtype=np.int64)
    for r in range(total):
        li = sorted_lane[r]
        occupancy[li] += 1
        if r == 0 or sorted_lane[r - 1] != li:
            first_on[li] = order[r]
        if r + 1 < total and sorted_lane[r + 1] == li:
            nxt_same[order[r]] = order[r + 1]
    gaps = np.empty(n)
    for i in range(n):
        li = lane[i]
        rem = lane_len[li] - s[i]
        gap = np.inf
        lead_v = 0.0
        j = nxt_same[i]
        if j >= 0:
            if j < n:
                gap = s[j] - s[i] - 0.5 * (length[j] + length[i])
                lead_v = speed[j]
            else:
                e = ego_of[j - n]
                gap = ego_s[e] - s[i] - 0.5 * (ego[e, 4] + length[i])
                lead_v = ego[e, 3]
        else:
            nl = next_lane[i]
            extra = rem
            for depth in range(2):
                if nl < 0:
                    break
                f = first_on[nl]
                if f >= 0:
                    if f < n:
                        gap = extra + s[f] - 0.5 * (length[f] + length[i])
                        lead_v = speed[f]
                    else:
                        e = ego_of[f - n]
                        gap = extra + ego_s[e] - 0.5 * (ego[e, 4] + length[i])
                        lead_v = ego[e, 3]
                    break
                if not is_conn[nl]:
                    break
                extra += lane_len[nl]
                nl = successors[nl, 0]
        # stop points: red / yellow light at the lane end, yielding before a busy junction
        to_line = rem - 0.5 * length[i] - 0.5
        stop = False
        lt = lane_light[li]
        if lt >= 0 and to_line > -0.5:
            st = light_state[lt]
            if st == LIGHT_RED:
                stop = True
            elif st == LIGHT_YELLOW and to_line > speed[i] * speed[i] / (2.0 * b_comf):
                stop = True
        nl = next_lane[i]
        if not stop and nl >= 0 and is_conn[nl] and not is_conn[li] and to_line < 10.0 and wait_s[i] < 8.0:
            for c in conflicts[nl]:
                if c < 0:
                    break
                if occupancy[c] > 0:
                    stop = True
                    break
        if stop:
            g = max(to_line, 0.0)
            if g < gap:
                gap = g
                lead_v = 0.0
        # obstacles in a forward box: the egos and pedestrians on the road
        reach = 8.0 + 2.0 * speed[i]
        have_dir = False
        c_, s_ = 1.0, 0.0
        for k in range(num_egos + obstacles.shape[0]):
            if k < num_egos:
                ox, oy, hw, hl = ego[k, 0], ego[k, 1], 0.5 * ego[k, 5], 0.5 * ego[k, 4]
            else:
                ox, oy, hw, hl = obstacles[k - num_egos, 0], obstacles[k - num_egos, 1], 0.9, 0.9
            dx = ox - xy[i, 0]
            dy = oy - xy[i, 1]
            if dx * dx + dy * dy >= reach * reach:
                continue
            if not have_dir:
                c_, s_ = math.cos(yaw[i]), math.sin(yaw[i])
                have_dir = True
            fx = c_ * dx + s_ * dy
            if fx <= 0.0:
                continue
            fy = -s_ * dx + c_ * dy
            if abs(fy) < 0.5 * width[i] + hw + 0.3:
                g = max(fx - 0.5 * length[i] - hl, 0.0)
                if g < gap:
                    gap = g
                    lead_v = 0.0
        # IDM
        nl0 = nl if nl >= 0 else li
        vn = lane_vmax[nl0]
        v0 = min(cruise[i] * lane_vmax[li], math.sqrt(vn * vn + 4.0 * max(to_line, 0.0)))
        v0 = max(v0, 0.5)
        v = speed[i]
        r = v / v0
        free = r * r * r * r if delta == 4.0 else r**delta
        acc = a_max * (1.0 - free)
        if gap < np.inf:
            s_star = s0 + max(0.0, v * time_gap + v * (v - lead_v) * inv_2sqrt_ab)
            q = s_star / max(gap, 0.1)
            acc -= a_max * q * q
        acc = min(max(acc, -b_max), a_max)
        new_v = max(v + acc * dt, 0.0)
        wait_s[i] = wait_s[i] + dt if new_v < 0.2 else 0.0
        s[i] += 0.5 * (v + new_v) * dt
        speed[i] = new_v
        gaps[i] = gap
        # lane transitions, choosing the lane after next at random
        for _ in range(3):
            if s[i] < lane_len[lane[i]]:
                break
            if next_lane[i] < 0:
                s[i] = lane_len[lane[i]]
                speed[i] = 0.0
                break
            s[i] -= lane_len[lane[i]]
            lane[i] = next_lane[i]
            next_lane[i] = _pick_successor(successors, num_succ, lane[i], rnd[i])
    # the lateral offset left by a lane change fades towards the new lane's centre
    for i in range(n):
        if lateral[i] > 0.0:
            lateral[i] = max(lateral[i] - lateral_step, 0.0)
        elif lateral[i] < 0.0:
            lateral[i] = min(lateral[i] + lateral_step, 0.0)
    _lane_poses(lane, s, lateral, lane_start, lane_num_points, lane_step, points, point_yaw, yaw, dt, xy_out, yaw_out, yaw_rate_out, False, pose_out)
    return gaps


@numba.njit(cache=True)
def _lane_poses(lane, s, lateral, lane_start, lane_num_points, lane_step, points, point_yaw, prev_yaw, dt, xy, yaw, yaw_rate, first, pose):
    """World poses of vehicles at arc length ``s`` (plus lateral offset) of their lanes."""
    for i in range(lane.shape[0]):
        li = lane[i]
        u = s[i] / lane_step[li]
        k = min(max(int(u), 0), lane_num_points[li] - 2)
        f = min(max(u - k, 0.0), 1.0)
        p = lane_start[li] + k
        h = point_yaw[p]
        x = points[p, 0] + (points[p + 1, 0] - points[p, 0]) * f
        y = points[p, 1] + (points[p + 1, 1] - points[p, 1]) * f
        if lateral[i] != 0.0:
            x -= lateral[i] * np.sin(h)
            y += lateral[i] * np.cos(h)
        xy[i, 0] = x
        xy[i, 1] = y
        if first:
            yaw_rate[i] = 0.0
        else:
            d = h - prev_yaw[i]
            d = (d + np.pi) % (2.0 * np.pi) - np.pi
            yaw_rate[i] = d / dt
        yaw[i] = h
        pose[i, 0], pose[i, 1], pose[i, 2] = x, y, h
