"""Scripted events along a route (the ``longest6`` suite's scenarios).

``ScenarioRunner.update`` runs after each world tick: a scenario fires once, when
the ego's progress along the route comes within its ``trigger_m``.

* ``pedestrian_crossing``: the pedestrian farthest from the ego (not already
  crossing) appears at the road edge beside the route point, behind a parked car
  if the scenario says so, and walks briskly across the ego's lane.
* ``lead_vehicle_brake``: a vehicle drives ahead of the ego in its lane (the one
  already there within ``LEAD_MAX_M``, or the background vehicle farthest from the
  ego, moved ``lead_gap_m`` ahead at the ego's speed) and, ``LEAD_BRAKE_AFTER_S``
  later, brakes as hard as it can and stands for a while (``LEAD_BRAKE_S`` in all).
"""

from __future__ import annotations

import numpy as np

SCENARIO_KINDS = ("pedestrian_crossing", "lead_vehicle_brake")
CROSSING_SPEED_MPS = 1.8
EDGE_OFFSET_M = 2.2
"""How far beyond the lane's edge the crossing pedestrian starts (on the sidewalk, or
between parked cars)."""
LEAD_MIN_M, LEAD_MAX_M = 12.0, 30.0
"""A lead vehicle is this far ahead of the ego (centre to centre)."""
LEAD_BRAKE_AFTER_S = 1.0
LEAD_BRAKE_S = 4.0


def lead_gap_m(ego_speed_mps: float) -> float:
    """How far ahead a placed lead vehicle starts: two seconds at the ego's speed, within bounds."""
    return min(max(2.0 * ego_speed_mps, LEAD_MIN_M), LEAD_MAX_M)


class ScenarioRunner:
    def __init__(self, scenarios=(), route=None, town=None):
        for sc in scenarios:
            if sc.kind not in SCENARIO_KINDS:
                raise ValueError(f"unknown scenario kind {sc.kind!r}; valid kinds: {', '.join(SCENARIO_KINDS)}")
        self.pending = sorted(scenarios, key=lambda sc: sc.route_s_m)
        self.route = route
        self.town = town
        self.fired: list = []

        self._timed: list[tuple[float, int, float]] = []  # (time, vehicle, seconds): hard stops to come

    @property
    def active(self) -> bool:
        """Whether anything is left to fire."""
        return bool(self.pending or self._timed)

    def update(self, world, tracker) -> None:
        progress = tracker.progress_m
        while self.pending and progress >= self.pending[0].route_s_m - self.pending[0].trigger_m:
            sc = self.pending.pop(0)
            fire = self._fire if sc.kind == "pedestrian_crossing" else self._fire_lead
            if fire(world, sc, tracker):
                self.fired.append((round(world.t, 1), sc))
        while self._timed and world.t >= self._timed[0][0] - 1e-9:
            _, who, seconds = self._timed.pop(0)
            world.traffic.brake_hard(who, seconds)

    def _fire_lead(self, world, sc, tracker) -> bool:
        tr = world.traffic
        if tr.count == 0:
            return False
        i = min(tracker.index, len(self.route.points) - 1)
        lane = int(self.route.lane[i])
        if self.town.lane_junction[lane] >= 0:
            return False
        mask = np.zeros(self.town.num_lanes, dtype=bool)
        mask[lane] = True
        ego_s = world.lane_index.nearest(float(world.ego[0]), float(world.ego[1]), lane_mask=mask).s_m
        ahead = np.flatnonzero((tr.lane == lane) & (tr.s > ego_s + 0.5 * (world.ego[5] + tr.length)) & (tr.s < ego_s + LEAD_MAX_M))
        if len(ahead):
            who = int(ahead[np.argmin(tr.s[ahead])])
        else:
            s = ego_s + lead_gap_m(float(world.ego[3]))
            if s > self.town.lane_length_m[lane] - 8.0 or np.any((tr.lane == lane) & (np.abs(tr.s - s) < 10.0)):
                return False  # no room on this lane
            d = tr.xy - world.ego[:2]
            who = int(np.argmax(d[:, 0] ** 2 + d[:, 1] ** 2))
            tr.place(who, lane, s, float(world.ego[3]), world.rng)
        self._timed.append((world.t + LEAD_BRAKE_AFTER_S, who, LEAD_BRAKE_S))
        self._timed.sort()
        return True

    def _fire(self, world, sc, tracker=None) -> bool:
        ped = world.pedestrians
        if ped.count == 0:
            return False
        i = min(int(sc.route_s_m), len(self.route.points) - 1)
        p, yaw = self.route.points[i], float(self.route.yaw[i])
        lane = int(self.route.lane[i])
        half = 0.5 * float(self.town.lane_width_m[lane])
        out = sc.side * np.array([np.sin(yaw), -np.cos(yaw)])  # +1: the right of the route
        start = p + out * (half + EDGE_OFFSET_M + (1.0 if sc.behind_parked_car else 0.0))
        end = p - out * (half + 2.0)
        free = np.flatnonzero(~ped.crossing)
        if len(free) == 0:
            return False
        d = ped.xy[free] - world.ego[:2]
        who = int(free[np.argmax(d[:, 0] ** 2 + d[:, 1] ** 2)])
        ped.send_across(who, start, end, CROSSING_SPEED_MPS)
        return True
