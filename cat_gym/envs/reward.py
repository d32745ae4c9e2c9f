"""Roach's shaped reward (carla-roach ``valeo_action``), on cat-gym's world.

    r = r_speed + r_position + r_rotation + r_action + r_terminal
    r_speed    = 1 - |v - v_desired| / v_max          (v_max = the desired speed, 6 m/s)
    v_desired  = min(v_max, hazard speeds); a hazard at distance d with offset o
                 allows v_max * clip(d - o, 0, 5) / 5: o = 8 m for vehicles,
                 6 m for pedestrians, 5 m for red and yellow lights
    r_position = -lateral distance to the route / 2
    r_rotation = -|heading error to the route| (rad)
    r_action   = -0.1 when the steering changes by more than 0.01
    r_terminal = -1 at a failure ending, minus the speed for collision and red-light endings
"""

from __future__ import annotations

import bisect

import numpy as np

from cat_gym.world.queries import corridor_distance
from cat_gym.world.state import LIGHT_RED, LIGHT_YELLOW

HAZARD_RANGE_M = 20.0
VEHICLE_OFFSET_M, PEDESTRIAN_OFFSET_M, LIGHT_OFFSET_M = 8.0, 6.0, 5.0


class RoachReward:
    """Roach's reward of one ego.

    ``env`` provides ``world`` (a ``World``, or an ``EgoView`` of one ego of a
    multi-agent world), ``route``, ``tracker`` and ``scorer`` of that ego.
    """

    def __init__(self, env, desired_speed_mps: float = 6.0):
        self.env = env
        self.v_max = desired_speed_mps
        town = env.world.town
        route = env.route
        # stop lines on the route: where the route leaves a lane that ends at a light
        lanes = route.lane
        leave = np.nonzero(lanes[:-1] != lanes[1:])[0]
        lights = town.lane_light[lanes[leave]]
        keep = lights >= 0
        self.stop_index = [int(i) for i in leave[keep]]
        """Route indices where the route leaves a lane that ends at a stop line (sorted)."""
        self.stop_light = lights[keep]

    def hazard_distances(self, other_vehicle_xy: np.ndarray | None = None) -> tuple[float, float, float]:
        """Distances (m) to the nearest vehicle and pedestrian in the ego's corridor and to
        the next red or yellow stop line on the route (inf when none).

        ``other_vehicle_xy`` (K, 2): vehicles beside the background traffic (other egos)."""
        w = self.env.world
        x, y, yaw = (float(v) for v in w.ego[:3])
        d_vehicle = corridor_distance(x, y, yaw, w.traffic.xy, 2.5, HAZARD_RANGE_M)
        if other_vehicle_xy is not None and len(other_vehicle_xy):
            d_vehicle = min(d_vehicle, corridor_distance(x, y, yaw, np.ascontiguousarray(other_vehicle_xy, dtype=np.float64), 2.5, HAZARD_RANGE_M))
        d_ped = corridor_distance(x, y, yaw, w.pedestrians.xy, 3.0, HAZARD_RANGE_M)
        d_light = np.inf
        k = bisect.bisect_right(self.stop_index, self.env.tracker.index)
        if k < len(self.stop_index):
            dist = float(self.stop_index[k] - self.env.tracker.index)
            if dist < HAZARD_RANGE_M and w.lights.state[self.stop_light[k]] in (LIGHT_RED, LIGHT_YELLOW):
                d_light = dist
        return d_vehicle, d_ped, d_light

    def desired_speed(self, other_vehicle_xy: np.ndarray | None = None) -> float:
        d_v, d_p, d_l = self.hazard_distances(other_vehicle_xy)
        v = self.v_max
        for d, offset in ((d_v, VEHICLE_OFFSET_M), (d_p, PEDESTRIAN_OFFSET_M), (d_l, LIGHT_OFFSET_M)):
            if d < np.inf:
                v = min(v, self.v_max * min(max(d - offset, 0.0), 5.0) / 5.0)
        return v

    def __call__(self, steer: float, prev_steer: float, terminated: bool, infraction_end: str | None,
                 other_vehicle_xy: np.ndarray | None = None) -> float:
        """The reward of the tick that just happened; ``other_vehicle_xy`` as in ``hazard_distances``."""
        speed = float(self.env.world.ego[3])
        tracker = self.env.tracker
        r_speed = 1.0 - abs(speed - self.desired_speed(other_vehicle_xy)) / self.v_max
        r_position = -abs(tracker.lateral_m) / 2.0
        r_rotation = -abs(tracker.heading_error_rad)
        r_action = -0.1 if abs(steer - prev_steer) > 0.01 else 0.0
        r_terminal = 0.0
        status = self.env.scorer.status
        if terminated and status != "completed":
            r_terminal = -1.0
            if infraction_end is not None:
                r_terminal -= speed
        return r_speed + r_position + r_rotation + r_action + r_terminal
