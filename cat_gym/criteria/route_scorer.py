"""All criteria of one route, fed from a world and a route tracker each tick."""

from __future__ import annotations

import math

import numpy as np

from cat_gym.criteria.blocked import AgentBlockedTest
from cat_gym.criteria.collision import CollisionTest
from cat_gym.criteria.infraction import Infraction
from cat_gym.criteria.outside_lane import OutsideRouteLanesTest
from cat_gym.criteria.red_light import RunningRedLightTest
from cat_gym.criteria.route_completion import RouteCompletionTest
from cat_gym.criteria.route_deviation import InRouteTest
from cat_gym.criteria.scoring import route_score_record
from cat_gym.criteria.timeout import RouteTimeoutTest
from cat_gym.world.geometry import box_corners, wrap_angle
from cat_gym.world.kinematics import EGO_LENGTH_M, EGO_WIDTH_M
from cat_gym.world.queries import any_within, within
from cat_gym.world.routes import RouteTracker
from cat_gym.world.state import PEDESTRIAN_RADIUS_M, TownMap

OUTSIDE_LANE_MARGIN_M = 1.3
"""Allowed distance beyond the lane half-width before the ego is outside (CARLA's)."""
WRONG_WAY_RAD = np.deg2rad(120.0)


def light_yaws(town: TownMap) -> np.ndarray:
    """Direction of travel through each stop line (heading at the end of its lane)."""
    if len(town.light_lane) == 0:
        return np.zeros(0)
    last = town.lane_start[town.light_lane] + town.lane_num_points[town.light_lane] - 1
    return town.lane_point_yaw[last]


class RouteScorer:
    """Runs the leaderboard criteria on one route and builds its score record."""

    def __init__(self, town: TownMap, route_length_m: float):
        self.town = town
        self.collision = CollisionTest()
        self.red_light = RunningRedLightTest(town.light_p0, town.light_p1, light_yaws(town))
        self.outside_lane = OutsideRouteLanesTest()
        self.deviation = InRouteTest()
        self.blocked = AgentBlockedTest()
        self.timeout = RouteTimeoutTest(route_length_m)
        self.completion = RouteCompletionTest(route_length_m)
        self.route_length_m = route_length_m
        self.infractions: list[Infraction] = []
        self.driven_m = 0.0
        self.outside_now = False
        self.red_light_this_tick = False
        self.ego_radius = 0.5 * float(np.hypot(EGO_LENGTH_M, EGO_WIDTH_M))
        self._ped_extra = np.zeros(0)
        sb = town.static_boxes
        self.static_radius = 0.5 * np.hypot(sb[:, 3], sb[:, 4]) if len(sb) else np.zeros(0)
        self.static_xy = np.ascontiguousarray(sb[:, :2]) if len(sb) else np.zeros((0, 2))

    def update(self, world, tracker: RouteTracker, prev_front: np.ndarray, prev_xy: np.ndarray,
               other_vehicles: tuple[np.ndarray, np.ndarray] | None = None) -> list[Infraction]:
        """Judge the tick that just happened; returns its new infraction records.

        ``world`` is a ``World`` (its ego 0) or an ``EgoView`` of one ego.
        ``other_vehicles``: ids (K,) and boxes (K, 5) ``[x, y, yaw, length, width]`` of
        vehicles beside the background traffic that the ego can hit (the other egos of
        a multi-agent world); a hit is a ``vehicle`` infraction.
        """
        t = world.t
        ego = world.ego
        xy = ego[:2].copy()
        x, y = float(xy[0]), float(xy[1])
        new: list[Infraction] = []
        # collisions: only boxes whose bounding circles meet the ego's reach the exact test
        tr, pd = world.traffic, world.pedestrians
        d = 2 * PEDESTRIAN_RADIUS_M
        if len(self._ped_extra) != pd.count:
            self._ped_extra = np.full(pd.count, d)
        near_o = None
        if other_vehicles is not None and len(other_vehicles[0]):
            o_ids, o_boxes = other_vehicles
            near_o = within(x, y, self.ego_radius, np.ascontiguousarray(o_boxes[:, :2]), 0.5 * np.hypot(o_boxes[:, 3], o_boxes[:, 4]))
            near_o = near_o if len(near_o) else None
        if near_o is not None or any_within(x, y, self.ego_radius, tr.xy, tr.half_diagonal, pd.xy, self._ped_extra, self.static_xy, self.static_radius):
            near_v = within(x, y, self.ego_radius, tr.xy, tr.half_diagonal)
            near_p = within(x, y, self.ego_radius, pd.xy, self._ped_extra)
            near_s = within(x, y, self.ego_radius, self.static_xy, self.static_radius)
            v_ids = tr.id[near_v]
            vc = box_corners(tr.x[near_v], tr.y[near_v], tr.yaw[near_v], tr.length[near_v], tr.width[near_v])
            if near_o is not None:
                ob = o_boxes[near_o]
                v_ids = np.concatenate([v_ids, o_ids[near_o].astype(v_ids.dtype)])
                vc = np.concatenate([vc.reshape(-1, 4, 2), box_corners(ob[:, 0], ob[:, 1], ob[:, 2], ob[:, 3], ob[:, 4])])
            pc = box_corners(pd.xy[near_p, 0], pd.xy[near_p, 1], pd.yaw[near_p], d, d)
            sc = world.static_corners[near_s]
            new += self.collision.update(t, world.ego_corners(), xy, v_ids, vc, pd.id[near_p], pc, near_s, sc)
        else:
            self.collision.collided_this_tick = False
        red = self.red_light.update(t, prev_front, world.ego_front(), ego[2], world.lights.state)
        self.red_light_this_tick = bool(red)
        new += red
        # outside the driving lanes, or against the lane direction outside junctions
        step_m = math.hypot(x - float(prev_xy[0]), y - float(prev_xy[1]))
        self.driven_m += step_m
        m = world.ego_match  # nearest lane in the driving direction, tracked by the world
        if m.lane < 0 or m.distance_m > 0.5 * self.town.lane_width_m[m.lane]:
            m = world.lane_index.nearest(xy[0], xy[1])
        outside = m.lane < 0 or m.distance_m > 0.5 * self.town.lane_width_m[m.lane] + OUTSIDE_LANE_MARGIN_M
        if not outside and self.town.lane_junction[m.lane] < 0:
            err = abs(wrap_angle(float(ego[2]) - float(self.town.lane_point_yaw[m.point])))
            outside = err > WRONG_WAY_RAD
        self.outside_now = bool(outside)
        new += self.outside_lane.update(t, xy, step_m, self.outside_now)
        new += self.deviation.update(t, xy, tracker.distance_m)
        new += self.blocked.update(t, xy, float(ego[3]))
        new += self.timeout.update(t, xy)
        end = tracker.route.points[-1]
        self.completion.update(tracker.progress_m, math.hypot(x - float(end[0]), y - float(end[1])))
        self.infractions += new
        return new

    @property
    def status(self) -> str | None:
        """How the route ended, or None while it goes on."""
        if self.completion.completed:
            return "completed"
        if self.deviation.failed:
            return "route_deviation"
        if self.blocked.failed:
            return "blocked"
        if self.timeout.failed:
            return "timeout"
        return None

    def record(self, route_name: str, town: str, weather: str, repetition: int, status: str | None = None) -> dict:
        status = status or self.status or "failed"
        return route_score_record(
            route=route_name,
            town=town,
            weather=weather,
            repetition=repetition,
            length_m=self.route_length_m,
            driven_m=self.driven_m,
            outside_lane_pct=self.outside_lane.outside_lane_pct,
            route_completion=self.completion.route_completion,
            infractions=list(self.infractions),
            status=status,
        )
