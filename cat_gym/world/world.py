"""The world of one episode: a town, its lights, traffic, pedestrians and the egos.

``World`` knows nothing of observations or scores: sensors render its
``Snapshot`` history, criteria judge it, environments wire them together.

A world drives one ego (the single-agent envs: ``tick``, ``ego``, ``snapshot()``,
``history``) or several (``CatUrbanMulti-v0``: ``reset(..., extra_egos=...)``,
``tick_many``, ``snapshot(viewer)``, ``histories``). Egos are rows of ``egos``;
``ego`` is row 0. Each ego sees the others as vehicles in its snapshots, and
background traffic reacts to all of them. An ego taken out with ``remove_ego``
leaves the world: it is no longer drawn, hit or followed.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from cat_gym.world import kinematics
from cat_gym.world.geometry import box_corners, wrap_angle
from cat_gym.world.lane_index import LaneIndex, LaneMatch
from cat_gym.world.pedestrians import Pedestrians
from cat_gym.world.state import DT_S, VEHICLE_CAR, Snapshot, TownMap
from cat_gym.world.traffic_lights import TrafficLights
from cat_gym.world.vehicles import BackgroundTraffic

HISTORY_TICKS = 16
"""Snapshots kept: enough for the BEV history at -1.5 s."""
EGO_ACTOR_ID_BASE = 900_000
"""Ego ``k`` appears in the other egos' snapshots and collision records as vehicle id ``900_000 + k``."""
EGO_LANE_MATCH_M = 2.0
"""An ego farther than this from its matched lane is off every lane for background traffic."""
ROUTE_LANE_MATCH_M = 1.5
"""An ego within this of a lane of its planned route (``World.set_ego_route``) is matched to it."""

_INDEX_CACHE: dict[str, LaneIndex] = {}
_NO_MATCH = LaneMatch(-1, -1, 0.0, float("inf"), 0.0)


def lane_index_for(town: TownMap) -> LaneIndex:
    """Shared per-process lane index of a town."""
    if town.name not in _INDEX_CACHE:
        _INDEX_CACHE[town.name] = LaneIndex(town)
    return _INDEX_CACHE[town.name]


class World:
    """Simulation state and tick of one episode.

    Attributes:
        egos: (E, 7) float64 ``[x, y, yaw, speed_mps, steer_rad, length_m, width_m]`` per ego.
        ego: row 0 of ``egos`` (a view: writing it moves ego 0).
        ego_active: (E,) bool, False once ``remove_ego`` took an ego out.
        ego_matches: nearest lane of each ego in its driving direction.
        histories: per ego, the last ``HISTORY_TICKS`` snapshots it viewed; ``history`` is ego 0's.
    """

    def __init__(self, town: TownMap):
        self.town = town
        self.lane_index = lane_index_for(town)
        self.lights = TrafficLights(town)
        self.traffic = BackgroundTraffic(town)
        self.pedestrians = Pedestrians(town)
        self.rng = np.random.default_rng(0)
        b = town.static_boxes
        self.static_corners = box_corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4]) if len(b) else np.zeros((0, 4, 2))
        self.t = 0.0
        self._set_egos([(0.0, 0.0, 0.0)], 0.0)

    def _set_egos(self, poses: Sequence[tuple[float, float, float]], speed_mps: float) -> None:
        n = len(poses)
        self.egos = np.array([[x, y, yaw, speed_mps, 0.0, kinematics.EGO_LENGTH_M, kinematics.EGO_WIDTH_M] for x, y, yaw in poses], dtype=np.float64)
        self.ego = self.egos[0]
        self.ego_active = np.ones(n, dtype=bool)
        self.ego_controls = [np.zeros(3) for _ in range(n)]
        self.ego_matches = [_NO_MATCH] * n
        self.ego_route_lanes: list[np.ndarray | None] = [None] * n
        self.histories: list[deque[Snapshot]] = [deque(maxlen=HISTORY_TICKS) for _ in range(n)]
        self.history = self.histories[0]
        # traffic inputs of the single-ego tick, written in place each tick
        self._ego_boxes = np.zeros((1, 6))
        self._ego_lanes = np.full(1, -1, dtype=np.int64)
        self._ego_s = np.zeros(1)

    @property
    def num_egos(self) -> int:
        return int(self.egos.shape[0])

    @property
    def ego_match(self) -> LaneMatch:
        """Nearest lane of ego 0 in its driving direction."""
        return self.ego_matches[0]

    @property
    def ego_control(self) -> np.ndarray:
        """(3,) applied ``[throttle, steer, brake]`` of ego 0."""
        return self.ego_controls[0]

    def reset(self, rng: np.random.Generator, ego_pose: tuple[float, float, float], num_vehicles: int | None, num_pedestrians: int,
              ego_speed_mps: float = 0.0, extra_egos: Sequence[tuple[float, float, float]] = ()) -> None:
        """Start an episode: lights at random phases, actors placed, the ego at ``ego_pose``.

        ``extra_egos``: poses ``(x, y, yaw)`` of more egos (rows 1, 2, ... of ``egos``),
        driven with ``tick_many``. No background vehicle starts within 15 m of an ego.
        """
        self.rng = rng
        self.t = 0.0
        poses = [tuple(float(v) for v in ego_pose)] + [tuple(float(v) for v in p) for p in extra_egos]
        self._set_egos(poses, float(ego_speed_mps))
        self.lights.reset(rng)
        keep_clear = np.array(poses[0][:2]) if len(poses) == 1 else np.array([p[:2] for p in poses])
        self.traffic.reset(rng, num_vehicles, keep_clear_xy=keep_clear, first_id=1)
        self.pedestrians.reset(rng, num_pedestrians, first_id=100_000)
        for k in range(self.num_egos):
            self._match_ego(k)
            self.histories[k].append(self.snapshot(k))

    def remove_ego(self, k: int) -> None:
        """Take ego ``k`` out of the world (its episode ended): from the next tick on it is
        no longer seen, hit or followed by anyone, and it no longer moves."""
        self.ego_active[k] = False
        self.egos[k, 3:5] = 0.0

    def set_ego_route(self, k: int, lanes) -> None:
        """Tell the world the lanes that ego ``k`` plans to follow (its route): where lanes
        overlap (the connectors of a junction fan out from one stop line) the ego is
        matched to the one it takes, as if it signalled, so that background vehicles yield
        to it on the right connector. None forgets the plan. Call after ``reset``."""
        if lanes is None:
            self.ego_route_lanes[k] = None
        else:
            mask = np.zeros(len(self.town.lane_length_m), dtype=bool)
            mask[np.asarray(lanes, dtype=np.int64)] = True
            self.ego_route_lanes[k] = mask
        self.ego_matches[k] = _NO_MATCH
        self._match_ego(k)

    def _match_ego(self, k: int) -> None:
        x, y, yaw = self.egos[k, :3].tolist()
        m = self.ego_matches[k]
        plan = self.ego_route_lanes[k]
        if plan is not None and not (m.lane >= 0 and plan[m.lane] and m.distance_m < 1.0):
            # a lane of its route within reach comes first (then the fast path below)
            m2 = self.lane_index.nearest(x, y, yaw, max_heading_error_rad=np.deg2rad(60.0), lane_mask=plan)
            if m2.lane >= 0 and m2.distance_m < ROUTE_LANE_MATCH_M:
                self.ego_matches[k] = m2
                return
        if m.lane >= 0 and m.distance_m < 1.0:
            # fast path: still close to the lane matched last tick
            m2 = self.lane_index.nearest_on_lane(m.lane, m.point, x, y, yaw)
            if m2 is not None and m2.distance_m < 1.0 and abs(m2.heading_error_rad) < np.deg2rad(60.0):
                self.ego_matches[k] = m2
                return
        self.ego_matches[k] = self.lane_index.nearest(x, y, yaw, max_heading_error_rad=np.deg2rad(60.0))

    def _move_ego(self, k: int, steer: float, acceleration: float) -> dict[str, float]:
        """One bicycle-model step of ego ``k`` with its normalised action; the applied control."""
        throttle = max(acceleration, 0.0)
        brake = max(-acceleration, 0.0)
        ego = self.egos[k]
        x, y, yaw, speed, _, length, _ = ego.tolist()
        steer_rad = -steer * kinematics.MAX_STEER_RAD
        accel = kinematics.control_to_accel(throttle, brake, speed)
        nx, ny, nyaw, nspeed = kinematics.bicycle_step(x, y, yaw, speed, steer_rad, accel, length, DT_S)
        nspeed = min(max(nspeed, 0.0), kinematics.MAX_SPEED_MPS)
        if nspeed == 0.0 and speed == 0.0:
            nx, ny, nyaw = x, y, yaw
        nyaw = wrap_angle(nyaw)
        ego[:5] = (nx, ny, nyaw, nspeed, steer_rad)
        self.ego_controls[k] = np.array([throttle, steer, brake])
        return {"throttle": float(throttle), "steer": float(steer), "brake": float(brake)}

    def _advance_actors(self, light_state: np.ndarray, egos: np.ndarray, ego_lanes: np.ndarray, ego_s: np.ndarray) -> None:
        on_road = self.pedestrians.on_road()
        self.traffic.step(self.rng, light_state, egos, ego_lanes, ego_s, np.ascontiguousarray(self.pedestrians.xy[on_road]))
        self.pedestrians.step(self.rng, light_state, egos=egos)

    def tick(self, steer: float, acceleration: float) -> dict[str, float]:
        """Advance the world by one tick with the (only) ego's normalised action.

        ``steer`` in [-1, 1], > 0 turns right (CARLA's convention);
        ``acceleration`` in [-1, 1], > 0 is throttle, < 0 brake. Returns the applied
        control ``{"throttle", "steer", "brake"}``. A world of several egos ticks with
        ``tick_many``.
        """
        if self.egos.shape[0] != 1:
            raise ValueError(f"this world drives {self.num_egos} egos: advance it with tick_many(controls)")
        control = self._move_ego(0, steer, acceleration)
        self.t = round(self.t + DT_S, 6)
        light_state = self.lights.update(self.t)
        x, y, yaw, speed, _, length, width = self.ego.tolist()
        m = self.ego_matches[0]
        self._ego_boxes[0] = (x, y, yaw, speed, length, width)
        self._ego_lanes[0] = m.lane if m.distance_m < EGO_LANE_MATCH_M else -1
        self._ego_s[0] = m.s_m
        self._advance_actors(light_state, self._ego_boxes, self._ego_lanes, self._ego_s)
        self._match_ego(0)
        self.history.append(self.snapshot())
        return control

    def tick_many(self, controls: Sequence[tuple[float, float] | None]) -> list[dict[str, float] | None]:
        """Advance the world by one tick with every ego's normalised ``(steer, acceleration)``.

        ``controls[k]`` drives ego ``k`` (conventions of ``tick``); it must be None for
        an ego taken out with ``remove_ego``. Returns the applied controls (None for
        those egos). With one ego this is the same tick as ``tick``.
        """
        if len(controls) != self.num_egos:
            raise ValueError(f"expected {self.num_egos} controls (one per ego), got {len(controls)}")
        active = np.flatnonzero(self.ego_active).tolist()
        for k, control in enumerate(controls):
            if self.ego_active[k] and control is None:
                raise ValueError(f"ego {k} drives: its control must be a (steer, acceleration) pair, not None")
            if not self.ego_active[k] and control is not None:
                raise ValueError(f"ego {k} was removed: its control must be None")
        applied: list[dict[str, float] | None] = [None] * self.num_egos
        for k in active:
            steer, acceleration = controls[k]
            applied[k] = self._move_ego(k, float(steer), float(acceleration))
        self.t = round(self.t + DT_S, 6)
        light_state = self.lights.update(self.t)
        egos = np.ascontiguousarray(self.egos[active][:, [0, 1, 2, 3, 5, 6]])
        matches = [self.ego_matches[k] for k in active]
        ego_lanes = np.array([m.lane if m.distance_m < EGO_LANE_MATCH_M else -1 for m in matches], dtype=np.int64)
        ego_s = np.array([m.s_m for m in matches], dtype=np.float64)
        self._advance_actors(light_state, egos, ego_lanes, ego_s)
        for k in active:
            self._match_ego(k)
            self.histories[k].append(self.snapshot(k))
        return applied

    def snapshot(self, viewer: int = 0) -> Snapshot:
        """The world state seen by ego ``viewer``: its own row as ``ego``; the other egos
        still in the world appended to the vehicle arrays (kind car, id ``900_000 + k``)."""
        tr, pd = self.traffic, self.pedestrians
        # Arrays that the world rebinds each tick (never writes in place after the
        # snapshot) are shared, not copied: a snapshot is immutable by convention.
        vehicle = (tr.id, tr.pose, tr.speed.copy(), tr.yaw_rate, tr.size, tr.kind)
        if self.egos.shape[0] > 1:
            others = [k for k in np.flatnonzero(self.ego_active).tolist() if k != viewer]
            if others:
                vehicle = _append_egos(vehicle, self.egos[others], np.asarray(others))
        return Snapshot(
            t=self.t,
            ego=self.egos[viewer].copy(),
            vehicle_id=vehicle[0],
            vehicle_pose=vehicle[1],
            vehicle_speed=vehicle[2],
            vehicle_yaw_rate=vehicle[3],
            vehicle_size=vehicle[4],
            vehicle_kind=vehicle[5],
            pedestrian_id=pd.id,
            pedestrian_pose=pd.pose,
            pedestrian_speed=pd.current_speed(),
            light_state=self.lights.state,
            ego_control=self.ego_controls[viewer].copy(),
        )

    def other_egos(self, viewer: int) -> tuple[np.ndarray, np.ndarray]:
        """Ids (K,) int32 and boxes (K, 5) ``[x, y, yaw, length, width]`` of the egos
        other than ``viewer`` still in the world (as vehicles, for collisions)."""
        others = [k for k in np.flatnonzero(self.ego_active).tolist() if k != viewer]
        ids = np.asarray(others, dtype=np.int32) + EGO_ACTOR_ID_BASE
        return ids, self.egos[others][:, [0, 1, 2, 5, 6]]

    # -- convenience for criteria and agents --------------------------------------------------
    def ego_corners(self, k: int = 0) -> np.ndarray:
        x, y, yaw, _, _, length, width = self.egos[k].tolist()
        return box_corners(x, y, yaw, length, width)

    def ego_front(self, k: int = 0) -> np.ndarray:
        x, y, yaw, _, _, length, _ = self.egos[k].tolist()
        return np.array([x + 0.5 * length * math.cos(yaw), y + 0.5 * length * math.sin(yaw)])


def _append_egos(vehicle: tuple, egos: np.ndarray, indices: np.ndarray) -> tuple:
    """Vehicle arrays ``(id, pose, speed, yaw_rate, size, kind)`` with egos (K, 7) appended as cars."""
    vid, pose, speed, yaw_rate, size, kind = vehicle
    ego_speed, steer, length = egos[:, 3], egos[:, 4], egos[:, 5]
    # the bicycle model's yaw rate at the egos' current front-wheel angle
    ego_yaw_rate = ego_speed * np.sin(np.arctan(0.5 * np.tan(steer))) / (0.5 * length)
    return (
        np.concatenate([vid, (indices + EGO_ACTOR_ID_BASE).astype(vid.dtype)]),
        np.concatenate([pose, egos[:, :3]]),
        np.concatenate([speed, ego_speed]),
        np.concatenate([yaw_rate, ego_yaw_rate]),
        np.concatenate([size, egos[:, 5:7]]),
        np.concatenate([kind, np.full(len(indices), VEHICLE_CAR, dtype=kind.dtype)]),
    )


class EgoView:
    """One ego of a ``World``, seen through the attributes that criteria
    (``RouteScorer``) and rewards (``RoachReward``) read from a world: ``ego``,
    ``ego_match``, ``ego_corners()``, ``ego_front()``, ``history`` of this ego, and
    the shared ``t``, ``town``, ``lane_index``, ``lights``, ``traffic``,
    ``pedestrians``, ``static_corners``."""

    def __init__(self, world: World, index: int):
        self.world = world
        self.index = int(index)

    @property
    def t(self) -> float:
        return self.world.t

    @property
    def town(self) -> TownMap:
        return self.world.town

    @property
    def lane_index(self) -> LaneIndex:
        return self.world.lane_index

    @property
    def lights(self) -> TrafficLights:
        return self.world.lights

    @property
    def traffic(self) -> BackgroundTraffic:
        return self.world.traffic

    @property
    def pedestrians(self) -> Pedestrians:
        return self.world.pedestrians

    @property
    def static_corners(self) -> np.ndarray:
        return self.world.static_corners

    @property
    def ego(self) -> np.ndarray:
        return self.world.egos[self.index]

    @property
    def ego_match(self) -> LaneMatch:
        return self.world.ego_matches[self.index]

    @property
    def history(self) -> deque[Snapshot]:
        return self.world.histories[self.index]

    def ego_corners(self) -> np.ndarray:
        return self.world.ego_corners(self.index)

    def ego_front(self) -> np.ndarray:
        return self.world.ego_front(self.index)

    def other_egos(self) -> tuple[np.ndarray, np.ndarray]:
        """See ``World.other_egos``."""
        return self.world.other_egos(self.index)
