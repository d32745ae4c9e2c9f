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
from cat_gym.world.queries import boxes_hit
from cat_gym.world.routes import RouteTracker
from cat_gym.world.state import PEDESTRIAN_RADIUS_M, TownMap

_NO_CORNERS = np.zeros((0, 4, 2))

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
        self._ped_half = np.zeros(0)
        sb = town.static_boxes.reshape(-1, 5)
        self.static_x, self.static_y, self.static_yaw = (np.ascontiguousarray(sb[:, k]) for k in range(3))
        self.static_hl, self.static_hw = np.ascontiguousarray(0.5 * sb[:, 3]), np.ascontiguousarray(0.5 * sb[:, 4])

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
        # collisions: one compiled pass finds the boxes that overlap the ego's; only those
        # (rarely any) go to the collision test, which keeps the records and their rules
        tr, pd = world.traffic, world.pedestrians
        if len(self._ped_half) != pd.count:
            self._ped_half = np.full(pd.count, PEDESTRIAN_RADIUS_M)
        ehl, ehw = 0.5 * float(ego[5]), 0.5 * float(ego[6])
        eyaw = float(ego[2])
        hit_v = boxes_hit(x, y, eyaw, ehl, ehw, tr.x, tr.y, tr.yaw, 0.5 * tr.length, 0.5 * tr.width)
        hit_p = boxes_hit(x, y, eyaw, ehl, ehw, pd.xy[:, 0], pd.xy[:, 1], pd.yaw, self._ped_half, self._ped_half)
        hit_s = boxes_hit(x, y, eyaw, ehl, ehw, self.static_x, self.static_y, self.static_yaw, self.static_hl, self.static_hw)
        v_ids = tr.id[hit_v]
        vc = box_corners(tr.x[hit_v], tr.y[hit_v], tr.yaw[hit_v], tr.length[hit_v], tr.width[hit_v]).reshape(-1, 4, 2) if len(hit_v) else _NO_CORNERS
        if other_vehicles is not None and len(other_vehicles[0]):
            o_ids, o_boxes = other_vehicles
            hit_o = boxes_hit(x, y, eyaw, ehl, ehw, o_boxes[:, 0].copy(), o_boxes[:, 1].copy(), o_boxes[:, 2].copy(), 0.5 * o_boxes[:, 3],
                              0.5 * o_boxes[:, 4])
            if len(hit_o):
                ob = o_boxes[hit_o]
                v_ids = np.concatenate([v_ids, o_ids[hit_o].astype(v_ids.dtype)])
                vc = np.concatenate([vc, box_corners(ob[:, 0], ob[:, 1], ob[:, 2], ob[:, 3], ob[:, 4]).reshape(-1, 4, 2)])
        if len(v_ids) or len(hit_p) or len(hit_s):
            d = 2 * PEDESTRIAN_RADIUS_M
            pc = box_corners(pd.xy[hit_p, 0], pd.xy[hit_p, 1], pd.yaw[hit_p], d, d)
            new += self.collision.update(t, world.ego_corners(), xy, v_ids, vc, pd.id[hit_p], pc, hit_s, world.static_corners[hit_s])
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
