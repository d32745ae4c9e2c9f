"""Stops a BEV-driven agent takes from its own observation: a pedestrian, or a red stop
line, just ahead of the front bumper along the path the agent plans.

Why: on longest6 (one repetition) the eighth teacher had 26 pedestrian collisions, every
one with a standing pedestrian and the ego below 3 m/s, 19 of them in front of it, and
11 red lights, all after standing 3 s or more: the shared controller's creep rule (roll
forward after 20 s standing) overrode its brake classifier on long reds
(``results/teacher_longest6_trace.jsonl``). The guard reads the BEV the agent already
gets (DESIGN section 4: ``pedestrians_t0``, and the red (255) stop lines of
``lights_t0``, and while the controller creeps ``vehicles_t0``) and the agent turns a
hit into the controller's ``hold``: a full stop that not even the creep rule overrides,
until the pixels leave the corridor (the pedestrian walks on or turns back, the light
changes). A hold restarts the creep rule's 20 s wait. (A variant that kept the time
stood, creeping as soon as the way cleared, was tried on one route where pedestrians
crossed in front again and again, and did worse there; it was not kept for pedestrians
ahead; ``TeacherRulesAgent``'s ``guard_pauses`` make it so by default for red lines and
for pedestrians beside the ego.)

Corridor: the BEV pixels whose centres lie within ``half_width_m`` of the planned path
(the ego centre, then the plan's waypoints, extended straight), at path arcs from
``back_m`` before to ``ahead_m`` beyond the front bumper (half the ego's length along
the path). Pedestrian boxes are drawn with a half extent of at least 0.8 m, so a
pedestrian whose centre is 0.8 m beyond the corridor already shows in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cat_gym.presets import bev_ego_offset_px
from cat_gym.sensors.bev_layout import BEV_CHANNEL_NAMES, BEV_CHANNEL_PRESETS, LIGHT_VALUES
from cat_gym.world.kinematics import EGO_LENGTH_M, EGO_WIDTH_M
from cat_gym.world.state import LIGHT_RED

VEHICLES_NOW = BEV_CHANNEL_NAMES.index("vehicles_t0")
PEDESTRIANS_NOW = BEV_CHANNEL_NAMES.index("pedestrians_t0")
LIGHTS_NOW = BEV_CHANNEL_NAMES.index("lights_t0")
ROUTE = BEV_CHANNEL_NAMES.index("route")
RED_VALUE = LIGHT_VALUES[LIGHT_RED]
GUARD_REASONS = ("pedestrian", "red_light", "vehicle", "vehicle_ahead", "pedestrian_beside")
"""What ``BevGuard`` may answer (None: no stop)."""
GUARD_BRAKES = ("vehicle_ahead",)
"""The reasons whose stop is a plain brake (the agent's own wish to stop), not a hold."""


def _check_finite(fields: object, names: tuple[str, ...], at_least: float | None = None) -> None:
    """Raise ValueError unless each named attribute of ``fields`` is a finite number (not a
    bool), and at least ``at_least`` where given."""
    for name in names:
        value = getattr(fields, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name}={value!r} is invalid: expected a finite number of metres")
        if at_least is not None and value < at_least:
            raise ValueError(f"{name}={value!r} is invalid: expected a finite number >= {at_least:g}")


@dataclass(frozen=True)
class PedestrianZone:
    """Pedestrians beside the ego that its side would sweep into along the plan, in metres.

    On longest6 (3 repetitions, ``results/standing_ego/teacher_longest6_3reps_trace.jsonl``)
    all 9 of the teacher's pedestrian collisions came in turns at 0.8-2.8 m/s, the
    pedestrian standing (waiting for the ego, 0.5 m from its box) beside the front corner
    on the outside of the turn or beside the flank on the inside: the simulator's
    kinematics turn the car about a point near its rear, so the whole flank ahead of it
    slides into the turn, and the pedestrian corridor (ahead of the bumper, along the
    path) never saw them. The zone reads the ``pedestrians_t0`` pixels outside the ego's
    box where it stands (a pedestrian waiting beside a car that goes straight on is
    passed) and asks whether one lies inside the ego's box, ``margin_m`` larger each way,
    at the plan's poses every ``step_m`` for ``sweep_m``, each box turned by how much the
    plan has turned since the ego's pose (so the box keeps the angle between the car and
    its path that it has now: the slip of the turn). A pedestrian's BEV box is at least
    1.6 m across (Roach's doubled radius, 0.45 m more than its body each side), so with
    the margin of 0.1 m the zone stops the ego about half a metre from a body."""

    sweep_m: float = 2.0
    step_m: float = 0.25
    margin_m: float = 0.1

    def __post_init__(self):
        _check_finite(self, ("sweep_m", "step_m"), at_least=0.0)
        _check_finite(self, ("margin_m",), at_least=-0.5 * EGO_WIDTH_M)
        if not self.step_m > 0.0:
            raise ValueError(f"step_m={self.step_m!r} is invalid: expected metres > 0")


PEDESTRIAN_ZONE = PedestrianZone()
"""Default zone for pedestrians beside the ego (``pedestrian_beside``;
``"pedestrians_beside"`` in ``TeacherRulesAgent``'s guard; watched by the default guard,
whose stop for it is a pause)."""


def route_channel(bev_channels: str) -> int | None:
    """The index of the route channel in a BEV of the ``bev_channels`` preset, or None (``basic``)."""
    if bev_channels not in BEV_CHANNEL_PRESETS:
        raise ValueError(f"bev_channels must be one of {sorted(BEV_CHANNEL_PRESETS)}, got {bev_channels!r}")
    kept = BEV_CHANNEL_PRESETS[bev_channels]
    return kept.index(ROUTE) if ROUTE in kept else None


def ego_pixel(size_px: int, ego_offset_px: int) -> tuple[float, float]:
    """(row, col) of the ego centre in pixel-centre coordinates (``cat_gym.sensors.bev_layout``)."""
    return size_px - ego_offset_px - 0.5, size_px / 2.0 - 0.5


def corridor_slices(size_px: int, pixels_per_meter: float, ego_offset_px: int, x_from_m: float, x_to_m: float,
                    half_width_m: float) -> tuple[slice, slice]:
    """(rows, cols) of the BEV pixels whose centres lie in the ego-frame rectangle
    ``x_from_m <= x <= x_to_m``, ``|y| <= half_width_m`` (clipped to the image; possibly empty).

    Pixel centres: ``row = size - offset - 0.5 - ppm x``, ``col = size / 2 - 0.5 - ppm y``."""
    if not (x_to_m >= x_from_m and half_width_m >= 0.0):
        raise ValueError(f"empty corridor: x from {x_from_m} to {x_to_m}, half width {half_width_m}")
    ppm = float(pixels_per_meter)
    centre_row, centre_col = ego_pixel(size_px, ego_offset_px)
    row0 = max(0, math.ceil(centre_row - ppm * x_to_m))
    row1 = min(size_px - 1, math.floor(centre_row - ppm * x_from_m))
    col0 = max(0, math.ceil(centre_col - ppm * half_width_m))
    col1 = min(size_px - 1, math.floor(centre_col + ppm * half_width_m))
    return slice(row0, max(row0, row1 + 1)), slice(col0, max(col0, col1 + 1))


@dataclass(frozen=True)
class Corridor:
    """A corridor along the plan (see the module docstring), in metres: path arcs from
    ``back_m`` before the front bumper (negative: beyond it) to ``ahead_m`` beyond it,
    ``half_width_m`` either side of the path."""

    ahead_m: float
    half_width_m: float
    back_m: float = 0.0
    on_route: bool = False
    """Count only the pixels that the BEV's route channel also covers (where it has one)."""
    decel_mps2: float = 0.0
    """When > 0, the corridor reaches further by the distance to stop from the ego's speed
    at this deceleration (v^2 / 2 decel)."""
    min_speed_mps: float = 0.0
    """Watched only at this speed or more."""

    def reach_m(self, speed_mps: float = 0.0) -> float:
        """How far beyond the bumper the corridor reaches at ``speed_mps``."""
        return self.ahead_m + (speed_mps * speed_mps / (2.0 * self.decel_mps2) if self.decel_mps2 > 0.0 else 0.0)

    def __post_init__(self):
        if type(self.on_route) is not bool:
            raise ValueError(f"on_route={self.on_route!r} is invalid: expected true or false")
        _check_finite(self, ("ahead_m", "half_width_m", "back_m", "decel_mps2", "min_speed_mps"))
        if not (self.ahead_m >= 0.0 and self.half_width_m >= 0.0 and self.ahead_m + self.back_m > 0.0
                and self.decel_mps2 >= 0.0 and self.min_speed_mps >= 0.0):
            raise ValueError(f"{self} is invalid: expected ahead_m >= 0, half_width_m >= 0, ahead_m + back_m > 0, "
                             "decel_mps2 >= 0 and min_speed_mps >= 0")


PEDESTRIAN_CORRIDOR = Corridor(ahead_m=2.0, half_width_m=0.5 * EGO_WIDTH_M + 0.3)
"""Default pedestrian corridor: 2 m beyond the bumper, the ego's width and 0.3 m either side."""
RED_LINE_CORRIDOR = Corridor(ahead_m=3.5, half_width_m=0.5, back_m=-0.5, on_route=True)
"""Default red-line corridor: narrow (a stop line of the next lane must not show), on the
route (the stop line of a lane the route does not take, the crossing road's seen from
inside a junction, asks for nothing), from 0.5 m to 3.5 m beyond the bumper. Stop lines
are drawn 1 m thick about the line the red-light rule counts, so this sees the far half
of a line whose middle lies 0-4 m ahead of the bumper (the teacher, like the expert, stops about 1.5 m before it), and
nothing of a line the bumper is already past: standing on a line it has crossed helps
nothing, and on longest6 route 22 the first guard (which counted lines up to 0.5 m
behind the bumper) held the car over its own stop line until the route ended blocked."""
MAX_GUARD_SPEED_MPS = 12.0
"""The fastest speed a speed-dependent corridor's pixels are looked for at (the shared
controller's limit is 35 km/h, 9.7 m/s)."""
VEHICLE_AHEAD_CORRIDOR = Corridor(ahead_m=1.0, half_width_m=0.5 * EGO_WIDTH_M + 0.2, decel_mps2=3.0)
"""Default corridor for vehicles ahead of the ego (``vehicles_ahead``, watched by
``TeacherRulesAgent(guard=True)``): 1 m
plus the distance to stop at 3 m/s^2 beyond the bumper, the ego's width and 0.2 m either
side, at any speed but not while creeping (the creep rule must still be able to free a
deadlock: a plain brake lets the time stood count). A hit is a plain brake, not a hold.
Why: on longest6 the eighth teacher drove into bicycles (1.8 x 0.7 m, a 2 x 5 pixel box
in the cpu BEV) standing in its lane at up to 8 m/s without its brake classifier
stirring; with this corridor, longest6 repetition 0 went 59.8 -> 67.5
(results/teacher_route_keeper/).

It was watched only at 1 m/s or more (``min_speed_mps=1.0``) in every result recorded
before ``results/teacher_slow_brake/``. On longest6 (repetitions 0-1, junction-clearing
traffic) 30 of the teacher's 64 vehicle collisions came with this brake on in the last
3 s, 11 of them at 0.2-1.0 m/s into a bicycle standing straight ahead: the model, blind to
it, asked for 6-8 m/s all the way; the brake let go whenever the ego fell under the
stopping curve, and under 1 m/s it let go for good, so the throttle rolled the car
into the bicycle (``tests/test_bev_guard.py`` drives that approach). Watched at every
speed: longest6, 3 repetitions, DS 68.8 (+4.6 ± 2.7 on repetitions 0-1 drive by drive)."""
VEHICLE_CORRIDOR = Corridor(ahead_m=1.5, half_width_m=0.5 * EGO_WIDTH_M + 0.2)
"""Default vehicle corridor, watched only while the controller creeps (or is about to):
1.5 m beyond the bumper, the ego's width and 0.2 m either side. The expert's creep, too,
still brakes for what it would meet within 0.75 s."""


def plan_path(waypoints: np.ndarray | None, reach_m: float) -> np.ndarray:
    """(P, 2) ego-frame polyline of the planned path: the ego centre, then ``waypoints`` (K, 2)
    without repeated points, extended straight along its last segment to at least
    ``reach_m``; with no waypoints, or a plan shorter than 0.5 m, straight ahead."""
    path = np.array([[0.0, 0.0], [1.0, 0.0]])  # straight ahead
    if waypoints is not None:
        plan = np.vstack([np.zeros((1, 2)), np.asarray(waypoints, np.float64).reshape(-1, 2)])
        steps = np.linalg.norm(np.diff(plan, axis=0), axis=1)
        if steps.sum() >= 0.5:
            path = plan[np.concatenate([[True], steps > 1e-6])]  # without repeated points
    length = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    if length < reach_m:
        direction = path[-1] - path[-2]
        path = np.vstack([path, path[-1] + direction / np.linalg.norm(direction) * (reach_m - length + 1.0)])
    return path


def path_poses(waypoints: np.ndarray | None, arcs_m: np.ndarray) -> np.ndarray:
    """(A, 3) ego-frame poses ``(x, y, yaw)`` on the planned path (``plan_path``) at path arcs
    ``arcs_m`` from the ego centre, each facing along its segment."""
    arcs = np.asarray(arcs_m, np.float64).reshape(-1)
    path = plan_path(waypoints, float(arcs.max(initial=0.0)))
    seg = np.diff(path, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    ends = np.cumsum(seg_len)
    k = np.minimum(np.searchsorted(ends, arcs, side="left"), len(seg) - 1)
    f = (arcs - (ends[k] - seg_len[k])) / seg_len[k]
    xy = path[k] + f[:, None] * seg[k]
    return np.column_stack([xy, np.arctan2(seg[k, 1], seg[k, 0])])


def path_coordinates(points: np.ndarray, waypoints: np.ndarray | None, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(arc, offset) of ego-frame ``points`` (N, 2) along the path that starts at the ego centre
    and runs through ``waypoints`` (K, 2): the arc length of each point's nearest path point
    and its distance from the path. The path is extended straight along its last segment
    to ``reach_m``; with no waypoints, or a plan shorter than 0.5 m, it runs straight ahead."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    path = plan_path(waypoints, reach_m)
    seg0, seg = path[:-1], np.diff(path, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    arc0 = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    rel = pts[:, None, :] - seg0[None]  # (N, S, 2)
    f = np.clip((rel * seg[None]).sum(-1) / (seg_len * seg_len)[None], 0.0, 1.0)
    dist = np.linalg.norm(rel - f[..., None] * seg[None], axis=-1)
    best = dist.argmin(axis=1)
    rows = np.arange(len(pts))
    return arc0[best] + f[rows, best] * seg_len[best], dist[rows, best]


class BevGuard:
    """Which stop, if any, the BEV asks for: ``"pedestrian"``, ``"red_light"``, ``"vehicle"``
    (only asked while creeping), ``"vehicle_ahead"`` (only asked while not creeping),
    ``"pedestrian_beside"`` (``PedestrianZone``, asked last) or None.

    A corridor follows the agent's planned path (the ego centre, then its waypoints):
    the pixels whose nearest path point lies ``back_m`` before to ``ahead_m`` beyond the
    front bumper's arc (half the ego's length) and within ``half_width_m`` of the path.
    Without a plan it runs straight ahead. A corridor ``on_route`` counts only the pixels
    the BEV's route channel covers too (every pixel where the BEV has none: ``basic``).

    Args:
        bev_channels, bev_size, pixels_per_meter: the BEV the agent observes (its model's
            ``env_settings``).
        pedestrians, red_lights, vehicles, vehicles_ahead: the corridors to watch (None:
            not watched); vehicles only while creeping, vehicles_ahead only while not.
        pedestrians_beside: the ``PedestrianZone`` to watch (None: not watched), asked after
            every other check. The defaults are those of ``TeacherRulesAgent``'s default guard.
    """

    def __init__(self, bev_channels: str, bev_size: int, pixels_per_meter: float,
                 pedestrians: Corridor | None = PEDESTRIAN_CORRIDOR, red_lights: Corridor | None = RED_LINE_CORRIDOR,
                 vehicles: Corridor | None = None, vehicles_ahead: Corridor | None = VEHICLE_AHEAD_CORRIDOR,
                 pedestrians_beside: PedestrianZone | None = PEDESTRIAN_ZONE):
        if bev_channels not in BEV_CHANNEL_PRESETS:
            raise ValueError(f"bev_channels must be one of {sorted(BEV_CHANNEL_PRESETS)}, got {bev_channels!r}")
        kept = BEV_CHANNEL_PRESETS[bev_channels]
        self.size_px, self.pixels_per_meter = int(bev_size), float(pixels_per_meter)
        offset = bev_ego_offset_px(self.size_px)
        self.bumper_m = 0.5 * EGO_LENGTH_M
        # (reason, channel, threshold, corridor, when creeping: None = always, True = only then, False = never, window)
        self._checks: list[tuple[str, int, int, Corridor, bool | None, tuple[slice, slice]]] = []
        for reason, corridor, channel, threshold, creeping in (("pedestrian", pedestrians, PEDESTRIANS_NOW, 1, None),
                                                               ("red_light", red_lights, LIGHTS_NOW, RED_VALUE, None),
                                                               ("vehicle", vehicles, VEHICLES_NOW, 1, True),
                                                               ("vehicle_ahead", vehicles_ahead, VEHICLES_NOW, 1, False)):
            if corridor is None:
                continue
            # the pixels any path could bring into the corridor: within reach of the bumper, ahead of the rear axle
            reach = self.bumper_m + corridor.reach_m(MAX_GUARD_SPEED_MPS) + corridor.half_width_m
            window = corridor_slices(self.size_px, self.pixels_per_meter, offset, 0.0, reach, reach)
            self._checks.append((reason, kept.index(channel), threshold, corridor, creeping, window))
        self._centre_row, self._centre_col = ego_pixel(self.size_px, offset)
        self._route = route_channel(bev_channels)
        self.pedestrians_beside = pedestrians_beside
        if pedestrians_beside is not None:
            if not isinstance(pedestrians_beside, PedestrianZone):
                raise ValueError(f"pedestrians_beside={pedestrians_beside!r} is invalid: expected a PedestrianZone or None")
            self._pedestrians_now = kept.index(PEDESTRIANS_NOW)
            # (every box of the sweep lies within sweep_m + its half diagonal of the ego centre)
            reach = self.bumper_m + pedestrians_beside.sweep_m + EGO_WIDTH_M + pedestrians_beside.margin_m
            self._pedestrian_window = corridor_slices(self.size_px, self.pixels_per_meter, offset, -self.bumper_m, reach, reach)

    def __call__(self, bev: np.ndarray, waypoints: np.ndarray | None = None, creeping: bool = False,
                 speed_mps: float = 0.0) -> str | None:
        """The first watched corridor with a hit in ``bev`` (C, H, W) uint8 along the plan
        ``waypoints`` (K, 2) ego-frame (None: straight ahead), or None. ``creeping``: the
        controller creeps (or will this tick), so the vehicle corridor is watched too, and
        the vehicles-ahead corridor is not. ``speed_mps``: the ego's speed (the
        vehicles-ahead corridor's length and minimum speed)."""
        bev = np.asarray(bev)
        if bev.ndim != 3 or bev.shape[1:] != (self.size_px, self.size_px):
            raise ValueError(f"bev must be (C, {self.size_px}, {self.size_px}), got shape {bev.shape}")
        for reason, channel, threshold, corridor, when_creeping, (rows, cols) in self._checks:
            if when_creeping is not None and when_creeping != creeping:
                continue
            if speed_mps < corridor.min_speed_mps:
                continue
            ahead = corridor.reach_m(min(max(float(speed_mps), 0.0), MAX_GUARD_SPEED_MPS))
            hits = bev[channel, rows, cols] >= threshold
            if corridor.on_route and self._route is not None:
                hits &= bev[self._route, rows, cols] > 0
            x, y = self._pixels_m(hits, rows, cols)
            if x.size == 0:
                continue
            arc, off = path_coordinates(np.stack([x, y], axis=1), waypoints, self.bumper_m + ahead)
            inside = (off <= corridor.half_width_m) & (arc >= self.bumper_m - corridor.back_m) & (arc <= self.bumper_m + ahead)
            if inside.any():
                return reason
        if self.pedestrians_beside is not None and self._pedestrian_beside_hit(bev, waypoints):
            return "pedestrian_beside"
        return None

    def _pixels_m(self, mask: np.ndarray, rows: slice, cols: slice) -> tuple[np.ndarray, np.ndarray]:
        """Ego-frame (x, y) in metres of the set pixels of ``mask``, the BEV window ``rows, cols``."""
        hit_rows, hit_cols = np.nonzero(mask)
        return ((self._centre_row - (hit_rows + rows.start)) / self.pixels_per_meter,
                (self._centre_col - (hit_cols + cols.start)) / self.pixels_per_meter)

    def _pedestrian_beside_hit(self, bev: np.ndarray, waypoints: np.ndarray | None) -> bool:
        """Whether a pedestrian pixel beside the ego lies in its box along the plan (``PedestrianZone``)."""
        zone, (rows, cols) = self.pedestrians_beside, self._pedestrian_window
        x, y = self._pixels_m(bev[self._pedestrians_now, rows, cols] > 0, rows, cols)
        if x.size == 0:
            return False
        half_length, half_width = self.bumper_m + zone.margin_m, 0.5 * EGO_WIDTH_M + zone.margin_m
        # only pixels the box does not cover already: a pedestrian waiting beside the ego is passed
        keep = ~((np.abs(x) <= half_length) & (np.abs(y) <= half_width))
        x, y = x[keep], y[keep]
        if x.size == 0:
            return False
        poses = path_poses(waypoints, np.arange(0.0, zone.sweep_m + 1e-9, zone.step_m))
        yaw = poses[:, 2] - poses[0, 2]  # the box keeps the angle it has now to its path
        cos, sin = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        dx, dy = x[None] - poses[:, 0, None], y[None] - poses[:, 1, None]
        along, across = cos * dx + sin * dy, -sin * dx + cos * dy
        return bool(((np.abs(along) <= half_length) & (np.abs(across) <= half_width)).any())
