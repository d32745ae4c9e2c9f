"""Scripted events along a route (the ``longest6`` suite's scenarios).

``ScenarioRunner.update`` runs after each world tick: a scenario fires once, when
the ego's progress along the route comes within its ``trigger_m``.

* ``pedestrian_crossing``: the pedestrian farthest from the ego (not already
  crossing) appears at the road edge beside the route point, behind a parked car
  if the scenario says so, and walks briskly across the ego's lane.
"""

from __future__ import annotations

import numpy as np

SCENARIO_KINDS = ("pedestrian_crossing",)
CROSSING_SPEED_MPS = 1.8
EDGE_OFFSET_M = 2.2
"""How far beyond the lane's edge the crossing pedestrian starts (on the sidewalk, or
between parked cars)."""


class ScenarioRunner:
    def __init__(self, scenarios=(), route=None, town=None):
        for sc in scenarios:
            if sc.kind not in SCENARIO_KINDS:
                raise ValueError(f"unknown scenario kind {sc.kind!r}; valid kinds: {', '.join(SCENARIO_KINDS)}")
        self.pending = sorted(scenarios, key=lambda sc: sc.route_s_m)
        self.route = route
        self.town = town
        self.fired: list = []

    def update(self, world, tracker) -> None:
        progress = tracker.progress_m
        while self.pending and progress >= self.pending[0].route_s_m - self.pending[0].trigger_m:
            sc = self.pending.pop(0)
            if self._fire(world, sc):
                self.fired.append((round(world.t, 1), sc))

    def _fire(self, world, sc) -> bool:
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
