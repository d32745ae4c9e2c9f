"""Background vehicles as a structure of arrays.

Every vehicle rides a lane of the town at arc length ``s`` and picks, at random,
the successor lane it will take next (its own route, one lane ahead). A tick is
a handful of vectorised operations:

* leaders: all vehicles (and the egos that are on a lane) sorted by
  ``(lane, s)``; the leader of a vehicle is the next entry on its lane, or the
  first one on the lanes ahead (its next lane, and on through lanes with a single
  successor: connectors, bends);
* stop points of the head of each lane (see ``traffic_kernels._stop_points``): red and yellow
  lights at the end of the lane; before a junction connector, no entry while the
  exit lane has no room ("don't block the box"), and yielding: the heads before
  conflicting connectors take turns, first come first served (turning traffic a
  little later), and the one whose turn it is waits until its conflict zones are
  clear in time of the vehicles that can no longer stop;
* obstacles on the way ahead: the egos (its box, 0.3 m larger, 2 cm for an ego standing
  still, slid along the lanes it will follow until it meets theirs) and the pedestrians
  on the road (a band along those lanes);
  a head before a junction keeps out of it while its box would meet a standing ego
  anywhere on its way through (``CLEAR_JUNCTION_MPS``);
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

import warnings
from dataclasses import dataclass

import numpy as np

from cat_gym.world.geometry import wrap_angle
from cat_gym.world.state import DT_S, VEHICLE_BICYCLE, VEHICLE_CAR, VEHICLE_TRUCK, VEHICLE_VAN, TownMap
from cat_gym.world.traffic_kernels import _conflict_zones, _lane_change_kernel, _lane_poses, _pick_successor, _traffic_step

EXTRA_SPAWN_OFFSET_M = 18.0
"""Vehicles beyond the town's spawn points go this far (x 0.5) past one."""
LANE_CHANGE_EVERY = 10
"""Lane changes are considered every this many ticks (for speed) ..."""
LANE_CHANGE_PROBABILITY = 0.2
"""... by this fraction of the vehicles (about 2 % of them per tick)."""
LANE_CHANGE_LATERAL_MPS = 1.0
"""Speed at which the lateral offset left by a lane change fades."""
CONFLICT_REACH_M = 2.75
"""Two connectors' conflict zone: where their centre lines are closer than this."""
TURN_DELAY_S = (5.0, 2.0, 0.0)
"""The turn of a head comes this much later when it turns left, right, or goes straight:
turning traffic lets oncoming and crossing traffic go first, for so long."""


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


_ZONES: dict[int, tuple[TownMap, np.ndarray]] = {}


def conflict_zones(town: TownMap) -> np.ndarray:
    """(L, M, 4) the conflict zone of each junction connector with each of its conflicts
    ``lane_conflicts`` (see ``_conflict_zones``), computed once per town and process."""
    cached = _ZONES.get(id(town))
    if cached is None or cached[0] is not town:
        cached = (town, _conflict_zones(town.lane_start, town.lane_num_points, town.lane_step_m, town.lane_points,
                                        town.lane_conflicts, CONFLICT_REACH_M))
        _ZONES[id(town)] = cached
    return cached[1]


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
        self.conflict_zones = conflict_zones(town)
        # per light: the state it was in on the last tick and for how long (s)
        self._light_clock = np.zeros((max(len(town.light_lane), 1), 2))
        self._turn_delay = np.array([TURN_DELAY_S[k] if 0 <= k < 3 else 0.0 for k in town.lane_turn])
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
        self._perm = np.arange(n, dtype=np.int64)  # the vehicles in (lane, s) order, kept from tick to tick
        self.brake_s = np.zeros(n)
        """Seconds of forced full braking left per vehicle (``brake_hard``; scenarios)."""
        self.why = np.zeros(n, dtype=np.int8)
        """What each vehicle braked for on the last tick (``WHY_*``: the nearest of its leader,
        a stop point or an obstacle; ``WHY_FREE`` when nothing was in reach)."""
        self._tick = 0

    @property
    def count(self) -> int:
        return int(self.id.shape[0])

    # ------------------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator, count: int | None, keep_clear_xy: np.ndarray | None = None, keep_clear_m: float = 15.0, first_id: int = 1) -> None:
        """Place ``count`` vehicles on the town's spawn points (None: on every free one;
        beyond their number, more are placed between spawn points; beyond those, the town is
        full: as many as fit are placed, with a ``RuntimeWarning``, and ``count`` tells).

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
            warnings.warn(f"{t.name} has room for {len(lanes)} vehicles here, {count} requested: placing {len(lanes)}", RuntimeWarning,
                          stacklevel=2)
            count = len(lanes)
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
        self._light_clock[:, 0] = -1.0  # unknown: so far, as if each light were about to turn red
        self._light_clock[:, 1] = np.inf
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
        h0 = t.lane_point_yaw[i]
        return p0 + (t.lane_points[i + 1] - p0) * f, wrap_angle(h0 + wrap_angle(t.lane_point_yaw[i + 1] - h0) * f[:, 0])

    def _update_poses(self, first: bool = False) -> None:
        t = self.town
        n = self.count
        xy, yaw, yaw_rate, pose = np.empty((n, 2)), np.empty(n), np.empty(n), np.empty((n, 3))
        _lane_poses(self.lane, self.s, self.lateral, t.lane_start, t.lane_num_points, t.lane_step_m, t.lane_points,
                    t.lane_point_yaw, self.yaw, DT_S, xy, yaw, yaw_rate, first, pose)
        # new arrays every tick: snapshots may keep references to the old ones
        self.xy, self.yaw, self.yaw_rate, self.pose = xy, yaw, yaw_rate, pose
        self.x, self.y = xy[:, 0], xy[:, 1]

    def brake_hard(self, i: int, seconds: float) -> None:
        """Vehicle ``i`` brakes with its full deceleration for ``seconds`` (and stands while
        stopped), whatever is ahead: the lead vehicle of a scenario."""
        if not 0 <= int(i) < self.count:
            raise ValueError(f"no vehicle {i}: there are {self.count}")
        self.brake_s[int(i)] = max(float(seconds), 0.0)

    def place(self, i: int, lane: int, s: float, speed: float, rng: np.random.Generator) -> None:
        """Move vehicle ``i`` to arc length ``s`` of ``lane`` at ``speed`` (a scenario's actor)."""
        if not 0 <= int(i) < self.count:
            raise ValueError(f"no vehicle {i}: there are {self.count}")
        if not 0.0 <= s <= self.town.lane_length_m[lane]:
            raise ValueError(f"s={s:.1f} m is off lane {lane} (length {self.town.lane_length_m[lane]:.1f} m)")
        i = int(i)
        self.lane[i], self.s[i], self.speed[i] = int(lane), float(s), max(float(speed), 0.0)
        self.lateral[i], self.wait_s[i], self.brake_s[i] = 0.0, 0.0, 0.0
        self.next_lane[i] = self._choose_next(self.lane[i : i + 1], rng)[0]
        yaw_rate = self.yaw_rate.copy()
        self._update_poses()
        yaw_rate[i] = 0.0
        self.yaw_rate = yaw_rate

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
            self.xy, self.yaw, rnd, self.lateral, self.why, self._light_clock, self._perm,
            t.lane_length_m, t.lane_light, self.is_connector, t.lane_conflicts, self.conflict_zones, self._turn_delay, self.lane_max_speed, t.lane_successors,
            self.num_successors, t.lane_start, t.lane_num_points, t.lane_step_m, t.lane_points, t.lane_point_yaw,
            light_state, egos, ego_lanes, ego_s, obstacle_xy, self._idm, dt_s, LANE_CHANGE_LATERAL_MPS * dt_s, xy, yaw, yaw_rate, pose,
            self.brake_s,
        )
        # new arrays every tick: snapshots may keep references to the old ones
        self.xy, self.yaw, self.yaw_rate, self.pose = xy, yaw, yaw_rate, pose
        self.x, self.y = xy[:, 0], xy[:, 1]

    def _lane_changes(self, rng: np.random.Generator, gap: np.ndarray, ego_lanes: np.ndarray, ego_s: np.ndarray) -> None:
        t = self.town
        _lane_change_kernel(self.lane, self.s, self.speed, self.length, self.lateral, self.kind, self.next_lane, self.wait_s, gap,
                            rng.random((self.count, 3)), self._perm, self.is_connector, t.lane_length_m, t.lane_left, t.lane_right,
                            t.lane_width_m, t.lane_successors, self.num_successors, ego_lanes, ego_s,
                            LANE_CHANGE_PROBABILITY, VEHICLE_BICYCLE)


