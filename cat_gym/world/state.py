"""Plain-array containers shared by the world, the sensors and the criteria.

Frames and units used everywhere in cat-gym:

* world frame: x east, y north, metres; yaw counter-clockwise from +x, radians;
* ego frame: x forward, y left, metres, origin at the ego's centre;
* time in seconds, one simulation tick is ``DT_S`` = 0.1 s.

``TownMap`` is the static description of a town (built once per process and per
town). ``Snapshot`` is the dynamic world state of one tick; a short history of
snapshots plus the static map is all a sensor needs, so a scene log that stores
snapshots can reproduce every observation exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np

DT_S = 0.1
"""Length of one simulation tick in seconds (10 Hz)."""

# Lane marking types of a lane's left/right border (TownMap.lane_marks).
MARK_NONE, MARK_BROKEN, MARK_SOLID = 0, 1, 2

# Traffic-light states (Snapshot.light_state).
LIGHT_GREEN, LIGHT_YELLOW, LIGHT_RED = 0, 1, 2

# Static layout object kinds (TownMap.static_kind).
STATIC_BUILDING, STATIC_POLE, STATIC_PARKED_CAR = 0, 1, 2

# Background vehicle kinds (Snapshot.vehicle_kind).
VEHICLE_CAR, VEHICLE_VAN, VEHICLE_TRUCK, VEHICLE_BICYCLE = 0, 1, 2, 3


@dataclass
class TownMap:
    """Static town: lane polylines, lane graph, lights, crosswalks, layout.

    Lanes are sampled once into one concatenated polyline array; lane ``i`` owns
    points ``lane_start[i] : lane_start[i] + lane_num_points[i]``, spaced
    ``lane_step_m[i]`` (<= 0.5 m) apart along its centre line.
    """

    name: str
    bounds: np.ndarray
    """(4,) float64 ``[x_min, y_min, x_max, y_max]`` of everything in the town, metres."""

    # -- lanes, concatenated polylines ------------------------------------------------
    lane_points: np.ndarray
    """(P, 2) float64 centre-line points of all lanes, world frame."""
    lane_point_yaw: np.ndarray
    """(P,) float64 lane direction at each point, radians."""
    lane_point_s: np.ndarray
    """(P,) float64 arc length of each point from its lane's start, metres."""
    lane_point_lane: np.ndarray
    """(P,) int32 lane index of each point."""
    lane_start: np.ndarray
    """(L,) int64 index of each lane's first point in ``lane_points``."""
    lane_num_points: np.ndarray
    """(L,) int64 number of points of each lane (>= 2)."""
    lane_step_m: np.ndarray
    """(L,) float64 spacing of each lane's points, metres."""
    lane_length_m: np.ndarray
    """(L,) float64."""
    lane_width_m: np.ndarray
    """(L,) float64."""
    lane_speed_limit_mps: np.ndarray
    """(L,) float64 legal speed on the lane."""
    lane_marks: np.ndarray
    """(L, 2) uint8 marking of the (left, right) border, MARK_* (junction lanes: none)."""
    lane_successors: np.ndarray
    """(L, K) int32 successor lanes, padded with -1."""
    lane_predecessors: np.ndarray
    """(L, K) int32 predecessor lanes, padded with -1."""
    lane_left: np.ndarray
    """(L,) int32 left neighbour with the same direction, or -1."""
    lane_right: np.ndarray
    """(L,) int32 right neighbour with the same direction, or -1."""
    lane_junction: np.ndarray
    """(L,) int32 junction of a connector lane, -1 for road lanes."""
    lane_road: np.ndarray
    """(L,) int32 directed road (edge) of a road lane, -1 for connectors."""
    lane_conflicts: np.ndarray
    """(L, M) int32 connector lanes whose paths cross this connector, padded with -1."""
    lane_light: np.ndarray
    """(L,) int32 traffic light (stop line) at the end of the lane, or -1."""
    lane_turn: np.ndarray
    """(L,) int8 for connectors: 0 LEFT, 1 RIGHT, 2 STRAIGHT (command ids); 3 for road lanes."""

    # -- junctions and lights ---------------------------------------------------------
    junction_center: np.ndarray
    """(J, 2) float64."""
    junction_radius_m: np.ndarray
    """(J,) float64 radius of the junction area."""
    junction_signalised: np.ndarray
    """(J,) bool."""
    light_p0: np.ndarray
    """(S, 2) float64 one end of each stop line."""
    light_p1: np.ndarray
    """(S, 2) float64 other end of each stop line."""
    light_lane: np.ndarray
    """(S,) int32 lane that the stop line closes."""
    light_junction: np.ndarray
    """(S,) int32."""
    light_group: np.ndarray
    """(S,) int32 phase group within its junction (0, 1, ...)."""

    # -- pedestrians' network -----------------------------------------------------------
    crosswalks: np.ndarray
    """(C, 4, 2) float64 crosswalk quadrilaterals."""
    sidewalks: np.ndarray
    """(W, 4, 2) float64 sidewalk quadrilaterals (for rendering and layout)."""
    walk_p0: np.ndarray
    """(G, 2) float64 start of each pedestrian path segment."""
    walk_p1: np.ndarray
    """(G, 2) float64 end of each pedestrian path segment."""
    walk_next: np.ndarray
    """(G, K) int32 segments that may follow a segment at its end, padded with -1."""
    walk_crossing_light: np.ndarray
    """(G,) int32 for a crosswalk segment, a stop line whose red means 'walk'; -1 for a sidewalk, -2 for an unsignalised crossing."""

    # -- static layout ------------------------------------------------------------------
    static_boxes: np.ndarray
    """(O, 5) float64 ``[x, y, yaw, length, width]`` of buildings, poles, parked cars."""
    static_kind: np.ndarray
    """(O,) int8 STATIC_*."""

    # -- spawning -------------------------------------------------------------------------
    spawn_lane: np.ndarray
    """(V,) int32 lane of each vehicle spawn point."""
    spawn_s: np.ndarray
    """(V,) float64 arc length of each spawn point on its lane."""

    walk_cross: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(G, 2) float64 for a sidewalk segment, the vector across its road to the far
    sidewalk (sudden crossings); zeros elsewhere. May be empty (no crossings)."""

    @property
    def num_lanes(self) -> int:
        return int(self.lane_start.shape[0])

    def fingerprint(self) -> str:
        """A digest of the bounds and the lane geometry: two maps that share a name (tests) but not their
        lanes never share the rasters and textures cached per town."""
        import hashlib

        digest = hashlib.blake2b(digest_size=8)
        lanes = (self.lane_points, self.lane_point_yaw, self.lane_point_s, self.lane_width_m, self.lane_marks, self.lane_start)
        for array in (self.bounds,) + lanes:
            digest.update(np.ascontiguousarray(array).tobytes())
        return digest.hexdigest()

    def lane_slice(self, lane: int) -> slice:
        start = int(self.lane_start[lane])
        return slice(start, start + int(self.lane_num_points[lane]))

    def lane_polyline(self, lane: int) -> np.ndarray:
        """(n, 2) centre-line points of one lane."""
        return self.lane_points[self.lane_slice(lane)]


@dataclass
class Snapshot:
    """Dynamic world state of one tick: everything a sensor or a log needs.

    Per-actor arrays share their first dimension; ``*_id`` are stable actor ids
    (unique within an episode), so history frames can be matched.
    """

    t: float
    """Simulation time, seconds since reset."""
    ego: np.ndarray
    """(7,) float64 ``[x, y, yaw, speed_mps, steer_rad, length_m, width_m]``; steer is
    the front-wheel angle, positive turning left (counter-clockwise)."""
    vehicle_id: np.ndarray
    """(N,) int32."""
    vehicle_pose: np.ndarray
    """(N, 3) float64 ``[x, y, yaw]``."""
    vehicle_speed: np.ndarray
    """(N,) float64, m/s."""
    vehicle_yaw_rate: np.ndarray
    """(N,) float64, rad/s (for bicycle-model forecasts)."""
    vehicle_size: np.ndarray
    """(N, 2) float64 ``[length_m, width_m]``."""
    vehicle_kind: np.ndarray
    """(N,) int8 VEHICLE_*."""
    pedestrian_id: np.ndarray
    """(M,) int32."""
    pedestrian_pose: np.ndarray
    """(M, 3) float64 ``[x, y, yaw]``."""
    pedestrian_speed: np.ndarray
    """(M,) float64, m/s."""
    light_state: np.ndarray
    """(S,) uint8 LIGHT_* for each stop line of the town."""
    ego_control: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """(3,) float64 applied ``[throttle, steer, brake]`` (steer in [-1, 1], > 0 right)."""

    def copy(self) -> "Snapshot":
        return Snapshot(**{f.name: np.copy(getattr(self, f.name)) if isinstance(getattr(self, f.name), np.ndarray) else getattr(self, f.name) for f in fields(self)})

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat dict of arrays (for scene logs)."""
        return {f.name: np.asarray(getattr(self, f.name)) for f in fields(self)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> "Snapshot":
        values = {}
        for f in fields(cls):
            value = np.asarray(arrays[f.name])
            values[f.name] = float(value) if f.name == "t" else value
        return cls(**values)


PEDESTRIAN_RADIUS_M = 0.35
"""Physical half-extent of a pedestrian (collision), metres."""
