"""A naive privileged route follower: pure pursuit on the dense route at constant speed.

It ignores traffic, pedestrians and lights on purpose (a constant-speed lane
follower): it is the demo driver of the simulator and the agent every
infraction kind should catch.
"""

from __future__ import annotations

import numpy as np

from cat_gym.world.geometry import world_to_ego
from policies.controller import pursuit_steer_left


class RouteFollower:
    """Pure pursuit towards the route point ``lookahead_m`` ahead, P control on speed.

    ``act(env)`` reads the unwrapped env's route and ego state and returns the
    normalised action ``[steer, acceleration]`` (steer > 0 right).
    """

    name = "route_follower"
    observation = "none"

    def __init__(self, target_speed_mps: float = 6.0, lookahead_m: float = 5.0, speed_gain: float = 0.5):
        self.target_speed_mps = target_speed_mps
        self.lookahead_m = lookahead_m
        self.speed_gain = speed_gain

    def reset(self, env=None) -> None:
        """Stateless: nothing to reset."""

    def act(self, env, obs=None) -> np.ndarray:
        env = env.unwrapped
        speed = float(env.world.ego[3])
        route = env.route
        i = min(env.tracker.index + int(round(self.lookahead_m + speed * 0.3)), len(route.points) - 1)
        return pursue(route.points[i], env.world.ego, self.target_speed_mps, self.speed_gain)


def pursue(target_xy, ego, target_speed_mps: float, speed_gain: float) -> np.ndarray:
    """Pure pursuit of the world point ``target_xy`` (curvature 2 y / d^2, bicycle
    front-wheel angle atan(L kappa)) and P control towards ``target_speed_mps``: the
    normalised action ``[steer, acceleration]`` of the naive drivers."""
    x, y, yaw, speed, _, length, _ = ego
    target = world_to_ego(target_xy, x, y, yaw)
    steer = -pursuit_steer_left(float(target[0]), float(target[1]), float(length), min_distance_m=1e-3)
    accel = float(np.clip(speed_gain * (target_speed_mps - speed), -1.0, 1.0))
    return np.array([steer, accel], dtype=np.float32)


def corner_cutter() -> RouteFollower:
    """A sloppier naive driver: aims 14 m ahead at 9 m/s, so it cuts the corners of turns
    (onto other lanes, kerbs and sidewalks) as well as ignoring traffic and lights."""
    agent = RouteFollower(target_speed_mps=9.0, lookahead_m=14.0)
    agent.name = "corner_cutter"
    return agent


class LaneKeeper:
    """A naive driver that keeps to its lane and ignores the route: pure pursuit along the
    lane it starts on and, at each lane's end, the lane's first successor, at constant
    speed. It leaves the route at the first turn the route takes otherwise (route
    deviation), besides ignoring traffic and lights."""

    name = "lane_keeper"
    observation = "none"

    def __init__(self, target_speed_mps: float = 6.0, lookahead_m: float = 5.0, speed_gain: float = 0.5):
        self.target_speed_mps = target_speed_mps
        self.lookahead_m = lookahead_m
        self.speed_gain = speed_gain
        self._lane = -1

    def reset(self, env=None) -> None:
        self._lane = -1 if env is None else int(env.unwrapped.world.ego_match.lane)

    def act(self, env, obs=None) -> np.ndarray:
        world = env.unwrapped.world
        town = world.town
        x, y, speed = (float(v) for v in world.ego[[0, 1, 3]])
        if self._lane < 0:
            self._lane = int(world.ego_match.lane)
        if self._lane < 0:
            return np.array([0.0, -1.0], dtype=np.float32)  # off every lane: stop
        lane = self._lane
        pts = town.lane_polyline(lane)
        k = int(np.argmin(np.hypot(pts[:, 0] - x, pts[:, 1] - y)))
        if k >= len(pts) - 2 and town.lane_successors[lane, 0] >= 0:
            self._lane = lane = int(town.lane_successors[lane, 0])
            pts, k = town.lane_polyline(lane), 0
        # the point lookahead metres on along this lane and its first successor
        ahead = (self.lookahead_m + 0.3 * speed) / float(town.lane_step_m[lane])
        target_index = k + int(round(ahead))
        nxt = int(town.lane_successors[lane, 0])
        if target_index >= len(pts) and nxt >= 0:
            more = town.lane_polyline(nxt)
            target = more[min(target_index - len(pts), len(more) - 1)]
        else:
            target = pts[min(target_index, len(pts) - 1)]
        return pursue(target, world.ego, self.target_speed_mps, self.speed_gain)
