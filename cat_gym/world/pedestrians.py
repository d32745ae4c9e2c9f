"""Pedestrians as a structure of arrays.

Pedestrians walk the town's path graph (sidewalk, corner and crosswalk segments).
At the end of a segment they pick the next one at random; before a signalised
crosswalk they wait until the vehicles' light of that road is red. Now and then
one steps off the sidewalk and crosses the road where it is (a sudden crossing),
then goes on along the far sidewalk. Scenario code can trigger such crossings
on purpose with ``start_crossing``.
"""

from __future__ import annotations

import numba
import numpy as np

from cat_gym.world.state import DT_S, LIGHT_RED, PEDESTRIAN_RADIUS_M, TownMap

SUDDEN_CROSSING_PER_S = 1.0 / 400.0
"""Rate at which a pedestrian on a sidewalk starts crossing the road where it is."""


class Pedestrians:
    def __init__(self, town: TownMap):
        self.town = town
        self.seg_vec = town.walk_p1 - town.walk_p0
        self.seg_len = np.maximum(np.linalg.norm(self.seg_vec, axis=1), 1e-6)
        self.seg_dir = self.seg_vec / self.seg_len[:, None]
        self.seg_normal = np.stack([-self.seg_dir[:, 1], self.seg_dir[:, 0]], axis=-1)
        self.seg_yaw = np.arctan2(self.seg_dir[:, 1], self.seg_dir[:, 0])
        self.has_cross = np.abs(town.walk_cross).sum(axis=1) > 0 if len(town.walk_cross) == len(town.walk_p0) else np.zeros(len(town.walk_p0), dtype=bool)
        self.is_sidewalk = town.walk_crossing_light == -1
        self.num_next = (town.walk_next >= 0).sum(axis=1)
        has_cross = len(town.walk_cross) == len(town.walk_p0)
        self.cross_vec = town.walk_cross if has_cross else np.zeros_like(town.walk_p0)
        self.sudden_crossing_per_s = SUDDEN_CROSSING_PER_S
        self._alloc(0)

    def _alloc(self, n: int) -> None:
        self.id = np.zeros(n, dtype=np.int32)
        self.seg = np.zeros(n, dtype=np.int64)
        self.progress = np.zeros(n)
        self.speed = np.zeros(n)
        self.walk_speed = np.zeros(n)
        self.offset = np.zeros(n)
        self.waiting = np.zeros(n, dtype=bool)
        self.next_seg = np.zeros(n, dtype=np.int64)
        self.crossing = np.zeros(n, dtype=bool)
        self.cross_from = np.zeros((n, 2))
        self.cross_to = np.zeros((n, 2))
        self.cross_progress = np.zeros(n)
        self.blocked_s = np.zeros(n)
        """Seconds a pedestrian has waited for an ego in its way (0: walking)."""
        self.xy = np.zeros((n, 2))
        self.pose = np.zeros((n, 3))
        self.yaw = np.zeros(n)

    @property
    def count(self) -> int:
        return int(self.id.shape[0])

    def reset(self, rng: np.random.Generator, count: int, first_id: int) -> None:
        sidewalks = np.nonzero(self.is_sidewalk)[0]
        if count and len(sidewalks) == 0:
            raise ValueError(f"{self.town.name} has no sidewalks for {count} pedestrians")
        self._alloc(count)
        if count == 0:
            return
        self.id[:] = np.arange(first_id, first_id + count)
        self.seg[:] = sidewalks[rng.integers(0, len(sidewalks), size=count)]
        self.progress[:] = rng.uniform(0.0, 1.0, size=count) * self.seg_len[self.seg]
        self.walk_speed[:] = rng.uniform(1.0, 1.6, size=count)
        self.speed[:] = self.walk_speed
        self.offset[:] = rng.uniform(-0.8, 0.8, size=count)
        self.next_seg[:] = -1
        self._update_poses()

    def on_road(self) -> np.ndarray:
        """(M,) bool: pedestrians on a carriageway now (crossing at a crosswalk or suddenly)."""
        return self.crossing | (~self.is_sidewalk[self.seg] & ~self.waiting)

    def start_crossing(self, which: np.ndarray, speed_mps: float | None = None) -> None:
        """Make pedestrians ``which`` (indices) cross the road where they are, now."""
        which = np.asarray(which, dtype=np.int64)
        which = which[self.is_sidewalk[self.seg[which]] & ~self.crossing[which]]
        if len(which) == 0:
            return
        self.crossing[which] = True
        self.waiting[which] = False
        self.cross_from[which] = self.xy[which]
        self.cross_to[which] = self.xy[which] + self.cross_vec[self.seg[which]]
        self.cross_progress[which] = 0.0
        if speed_mps is not None:
            self.speed[which] = speed_mps

    def send_across(self, i: int, start_xy: np.ndarray, end_xy: np.ndarray, speed_mps: float) -> None:
        """Scenario hook: pedestrian ``i`` appears at ``start_xy`` and walks straight to
        ``end_xy`` (then on from the nearest sidewalk), like a sudden crossing."""
        self.crossing[i] = True
        self.waiting[i] = False
        self.blocked_s[i] = 0.0
        self.cross_from[i] = start_xy
        self.cross_to[i] = end_xy
        self.cross_progress[i] = 0.0
        self.speed[i] = speed_mps
        self._update_poses()

    def step(self, rng: np.random.Generator, light_state: np.ndarray, dt_s: float = DT_S, egos: np.ndarray | None = None) -> None:
        """One tick. ``egos`` (E, 6) ``[x, y, yaw, speed, length, width]``: a pedestrian on
        the road does not step into an ego's box (it waits until the way is clear)."""
        n = self.count
        if n == 0:
            return
        t = self.town
        rnd = rng.random((n, 2))
        light_state = light_state if len(light_state) else np.zeros(1, dtype=np.uint8)
        xy, yaw, pose = np.empty((n, 2)), np.empty(n), np.empty((n, 3))
        _pedestrian_step(
            self.seg, self.progress, self.speed, self.walk_speed, self.offset, self.waiting, self.next_seg,
            self.crossing, self.cross_from, self.cross_to, self.cross_progress, rnd,
            t.walk_p0, self.seg_dir, self.seg_normal, self.seg_yaw, self.seg_len, t.walk_next, self.num_next,
            t.walk_crossing_light, self.is_sidewalk, self.has_cross, self.cross_vec, light_state,
            self.sudden_crossing_per_s * dt_s, dt_s, xy, yaw, pose, _NO_EGOS if egos is None else egos, self.blocked_s,
        )
        # new arrays every tick: snapshots may keep references to the old ones
        self.xy, self.yaw, self.pose = xy, yaw, pose

    def _update_poses(self) -> None:
        n = self.count
        xy, yaw, pose = np.empty((n, 2)), np.empty(n), np.empty((n, 3))
        _pedestrian_poses(self.seg, self.progress, self.offset, self.crossing, self.cross_from, self.cross_to, self.cross_progress,
                          self.town.walk_p0, self.seg_dir, self.seg_normal, self.seg_yaw, xy, yaw, pose)
        self.xy, self.yaw, self.pose = xy, yaw, pose

    def current_speed(self) -> np.ndarray:
        """Walking speed now: 0 while waiting at a crossing or for an ego in the way."""
        return np.where(self.waiting | (self.blocked_s > 0.0), 0.0, self.speed)


@numba.njit(cache=True)
def _pedestrian_poses(seg, progress, offset, crossing, cross_from, cross_to, cross_progress, p0, seg_dir, seg_normal, seg_yaw, xy, yaw, pose):
    for i in range(seg.shape[0]):
        if crossing[i]:
            f = min(max(cross_progress[i], 0.0), 1.0)
            xy[i, 0] = cross_from[i, 0] + (cross_to[i, 0] - cross_from[i, 0]) * f
            xy[i, 1] = cross_from[i, 1] + (cross_to[i, 1] - cross_from[i, 1]) * f
            yaw[i] = np.arctan2(cross_to[i, 1] - cross_from[i, 1], cross_to[i, 0] - cross_from[i, 0])
        else:
            g = seg[i]
            xy[i, 0] = p0[g, 0] + seg_dir[g, 0] * progress[i] + seg_normal[g, 0] * offset[i]
            xy[i, 1] = p0[g, 1] + seg_dir[g, 1] * progress[i] + seg_normal[g, 1] * offset[i]
            yaw[i] = seg_yaw[g]
        pose[i, 0], pose[i, 1], pose[i, 2] = xy[i, 0], xy[i, 1], yaw[i]


EGO_CLEARANCE_M = PEDESTRIAN_RADIUS_M + 0.3
"""Pedestrians on the road keep this far from an ego's box."""
TURN_BACK_AFTER_S = 2.0
"""A crossing pedestrian blocked by an ego this long walks back to where it came from."""
_NO_EGOS = np.zeros((0, 6))


@numba.njit(cache=True)
def _ego_box_depth(x, y, egos):
    """How deep (m) the point lies inside the deepest ego box inflated by ``EGO_CLEARANCE_M``
    (the smaller of its two margins); negative outside every box."""
    deepest = -np.inf
    for e in range(egos.shape[0]):
        dx, dy = x - egos[e, 0], y - egos[e, 1]
        c, s = np.cos(egos[e, 2]), np.sin(egos[e, 2])
        depth = min(0.5 * egos[e, 4] + EGO_CLEARANCE_M - abs(c * dx + s * dy), 0.5 * egos[e, 5] + EGO_CLEARANCE_M - abs(-s * dx + c * dy))
        deepest = max(deepest, depth)
    return deepest


@numba.njit(cache=True)
def _step_blocked(x0, y0, x1, y1, egos):
    """Whether a step from (x0, y0) to (x1, y1) goes into an ego's inflated box. A step that
    starts inside one is blocked only when it goes deeper: a pedestrian whom an ego's own
    motion has put inside its margin (a braking car rolling on) walks out of it, or along
    it, instead of standing there until the ego leaves (before 2026-12-17 every step
    still inside the box was blocked, so a slow pedestrian whose step was shorter than
    its depth stood, turning back every 2 s, for as long as the ego stayed)."""
    depth = _ego_box_depth(x1, y1, egos)
    return depth >= 0.0 and depth > _ego_box_depth(x0, y0, egos)


@numba.njit(cache=True)
def _pedestrian_step(seg, progress, speed, walk_speed, offset, waiting, next_seg, crossing, cross_from, cross_to, cross_progress,
                     rnd, p0, seg_dir, seg_normal, seg_yaw, seg_len, walk_next, num_next, crossing_light, is_sidewalk, has_cross,
                     cross_vec, light_state, cross_prob, dt, xy, yaw, pose, egos, blocked_s):
    """One tick of all pedestrians (in place), then their poses into ``xy``, ``yaw``."""
    n = seg.shape[0]
    for i in range(n):
        if waiting[i]:
            nxt = next_seg[i]
            light = crossing_light[nxt]
            if light < 0 or light_state[light] == LIGHT_RED:
                seg[i] = nxt
                progress[i] = 0.0
                waiting[i] = False
        if crossing[i]:
            length = max(np.hypot(cross_to[i, 0] - cross_from[i, 0], cross_to[i, 1] - cross_from[i, 1]), 1e-6)
            f0 = min(max(cross_progress[i], 0.0), 1.0)
            f = min(cross_progress[i] + speed[i] * dt / length, 1.0)
            if _step_blocked(cross_from[i, 0] + (cross_to[i, 0] - cross_from[i, 0]) * f0, cross_from[i, 1] + (cross_to[i, 1] - cross_from[i, 1]) * f0,
                             cross_from[i, 0] + (cross_to[i, 0] - cross_from[i, 0]) * f, cross_from[i, 1] + (cross_to[i, 1] - cross_from[i, 1]) * f, egos):
                # an ego stands in the way: wait, and after a while turn back
                blocked_s[i] += dt
                if blocked_s[i] > TURN_BACK_AFTER_S:
                    for k in range(2):
                        a = cross_from[i, k]
                        cross_from[i, k] = cross_to[i, k]
                        cross_to[i, k] = a
                    cross_progress[i] = 1.0 - cross_progress[i]
                    blocked_s[i] = 0.0
                continue
            blocked_s[i] = 0.0
            cross_progress[i] += speed[i] * dt / length
            if cross_progress[i] >= 1.0:
                # land on the nearest sidewalk and walk on
                best, best_d, best_proj = -1, np.inf, 0.0
                px, py = cross_to[i, 0], cross_to[i, 1]
                for g in range(seg_len.shape[0]):
                    if not is_sidewalk[g]:
                        continue
                    proj = (px - p0[g, 0]) * seg_dir[g, 0] + (py - p0[g, 1]) * seg_dir[g, 1]
                    proj = min(max(proj, 0.0), seg_len[g])
                    d = np.hypot(p0[g, 0] + proj * seg_dir[g, 0] - px, p0[g, 1] + proj * seg_dir[g, 1] - py)
                    if d < best_d:
                        best, best_d, best_proj = g, d, proj
                if best >= 0:
                    seg[i] = best
                    progress[i] = best_proj
                crossing[i] = False
                speed[i] = walk_speed[i]
            continue
        if waiting[i]:
            continue
        if has_cross[seg[i]] and rnd[i, 1] < cross_prob:
            g = seg[i]
            x = p0[g, 0] + seg_dir[g, 0] * progress[i] + seg_normal[g, 0] * offset[i]
            y = p0[g, 1] + seg_dir[g, 1] * progress[i] + seg_normal[g, 1] * offset[i]
            crossing[i] = True
            cross_from[i, 0], cross_from[i, 1] = x, y
            cross_to[i, 0], cross_to[i, 1] = x + cross_vec[g, 0], y + cross_vec[g, 1]
            cross_progress[i] = 0.0
            continue
        # (sidewalk paths too: an ego on the sidewalk, or a path that cuts a corner)
        g = seg[i]
        ahead = progress[i] + speed[i] * dt
        if _step_blocked(p0[g, 0] + seg_dir[g, 0] * progress[i] + seg_normal[g, 0] * offset[i], p0[g, 1] + seg_dir[g, 1] * progress[i] + seg_normal[g, 1] * offset[i],
                         p0[g, 0] + seg_dir[g, 0] * ahead + seg_normal[g, 0] * offset[i], p0[g, 1] + seg_dir[g, 1] * ahead + seg_normal[g, 1] * offset[i], egos):
            blocked_s[i] += dt
            if blocked_s[i] > TURN_BACK_AFTER_S:
                # walk back to the start of the path piece, then on from the nearest sidewalk
                crossing[i] = True
                cross_from[i, 0] = p0[g, 0] + seg_dir[g, 0] * progress[i] + seg_normal[g, 0] * offset[i]
                cross_from[i, 1] = p0[g, 1] + seg_dir[g, 1] * progress[i] + seg_normal[g, 1] * offset[i]
                cross_to[i, 0] = p0[g, 0] + seg_normal[g, 0] * offset[i]
                cross_to[i, 1] = p0[g, 1] + seg_normal[g, 1] * offset[i]
                cross_progress[i] = 0.0
                blocked_s[i] = 0.0
            continue
        blocked_s[i] = 0.0
        progress[i] += speed[i] * dt
        if progress[i] >= seg_len[seg[i]]:
            progress[i] = seg_len[seg[i]]
            k = max(num_next[seg[i]], 1)
            next_seg[i] = walk_next[seg[i], min(int(rnd[i, 0] * k), k - 1)]
            waiting[i] = True
    _pedestrian_poses(seg, progress, offset, crossing, cross_from, cross_to, cross_progress, p0, seg_dir, seg_normal, seg_yaw, xy, yaw, pose)
