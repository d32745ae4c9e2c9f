"""Routes: A* over the lane graph, dense route points, commands and goals.

* ``plan_route`` finds the lane sequence (successors and lane changes) from a
  start to a goal position with A* (cost in metres, straight-line heuristic);
* ``Route`` holds the dense points every 1 m with their yaw, lane and command
  (0 LEFT, 1 RIGHT, 2 STRAIGHT, 3 LANEFOLLOW, 4 CHANGELANELEFT, 5 CHANGELANERIGHT)
  and the sparse goal points: every lane change, every command change, at least
  every 50 m, and the end;
* ``GoalPlanner`` advances the goal the agent sees like CARLA's RoutePlanner
  (min distance 3.5 m, max distance 50 m).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numba
import numpy as np

from cat_gym.world.geometry import wrap_angle
from cat_gym.world.state import TownMap

LEFT, RIGHT, STRAIGHT, LANEFOLLOW, CHANGELANELEFT, CHANGELANERIGHT = range(6)
COMMAND_NAMES = ("LEFT", "RIGHT", "STRAIGHT", "LANEFOLLOW", "CHANGELANELEFT", "CHANGELANERIGHT")
LANE_CHANGE_COST_M = 25.0
LANE_CHANGE_LENGTH_M = 12.0
ROUTE_STEP_M = 1.0
MAX_GOAL_SPACING_M = 50.0


@dataclass
class Route:
    """A planned route. Arrays share their first dimension (dense points, 1 m apart)."""

    town: str
    points: np.ndarray
    """(R, 2) float64 world metres."""
    yaw: np.ndarray
    """(R,) float64 route direction, radians."""
    lane: np.ndarray
    """(R,) int32 lane of each point (the target lane during a lane change)."""
    command: np.ndarray
    """(R,) int8 command of each point."""
    goal_index: np.ndarray
    """(G,) int64 indices of the sparse goal points in ``points``."""

    @property
    def length_m(self) -> float:
        return float((len(self.points) - 1) * ROUTE_STEP_M)

    @property
    def goals(self) -> np.ndarray:
        return self.points[self.goal_index]


class RouteNotFound(ValueError):
    pass


def plan_lanes(town: TownMap, start_lane: int, goal_lane: int, goal_xy: np.ndarray) -> list[tuple[int, str]]:
    """A* over lanes; returns ``[(lane, how)]`` with how in {"start", "next", "left", "right"}."""
    ends = town.lane_points[town.lane_start + town.lane_num_points - 1]
    h = np.linalg.norm(ends - goal_xy, axis=1)
    best = {start_lane: 0.0}
    parent: dict[int, tuple[int, str]] = {}
    heap = [(h[start_lane], 0.0, start_lane)]
    while heap:
        _, g, lane = heapq.heappop(heap)
        if lane == goal_lane:
            out = [(lane, "")]
            while lane in parent:
                prev, how = parent[lane]
                out[-1] = (out[-1][0], how)
                out.append((prev, ""))
                lane = prev
            out[-1] = (out[-1][0], "start")
            return out[::-1]
        if g > best.get(lane, np.inf):
            continue
        moves = [(int(nxt), "next", float(town.lane_length_m[nxt])) for nxt in town.lane_successors[lane] if nxt >= 0]
        if town.lane_left[lane] >= 0:
            moves.append((int(town.lane_left[lane]), "left", LANE_CHANGE_COST_M))
        if town.lane_right[lane] >= 0:
            moves.append((int(town.lane_right[lane]), "right", LANE_CHANGE_COST_M))
        for nxt, how, cost in moves:
            ng = g + cost
            if ng < best.get(nxt, np.inf):
                best[nxt] = ng
                parent[nxt] = (lane, how)
                heapq.heappush(heap, (ng + h[nxt], ng, nxt))
    raise RouteNotFound(f"no route from lane {start_lane} to lane {goal_lane} in {town.name}")


def _lane_piece(town: TownMap, lane: int, s0: float, s1: float) -> np.ndarray:
    pts = town.lane_polyline(lane)
    s = town.lane_point_s[town.lane_slice(lane)]
    s0, s1 = max(0.0, s0), min(float(s[-1]), s1)
    if s1 <= s0:
        return np.zeros((0, 2))
    inner = (s > s0) & (s < s1)
    p0 = [np.interp(s0, s, pts[:, 0]), np.interp(s0, s, pts[:, 1])]
    p1 = [np.interp(s1, s, pts[:, 0]), np.interp(s1, s, pts[:, 1])]
    return np.concatenate([[p0], pts[inner], [p1]])


def _point_at(town: TownMap, lane: int, s: float) -> np.ndarray:
    s = min(max(s, 0.0), float(town.lane_length_m[lane]) - 0.02)
    return _lane_piece(town, lane, s, s + 0.01)[0]


def _lane_change_points(town: TownMap, lane: int, target: int, change_s: float, land_s: float, n: int = 13) -> np.ndarray:
    """A smooth (smoothstep-blended) path from ``lane`` at ``change_s`` to ``target`` at ``land_s``."""
    u = np.linspace(0.0, 1.0, n)
    w = (u * u * (3 - 2 * u))[:, None]
    s_from = change_s + u * (land_s - change_s)
    pa = np.array([_point_at(town, lane, x) for x in s_from])
    pb = np.array([_point_at(town, target, x) for x in s_from])
    return pa * (1 - w) + pb * w


def plan_route(town: TownMap, start: tuple[int, float], goal: tuple[int, float]) -> Route:
    """Dense route from ``start = (lane, s)`` to ``goal = (lane, s)``."""
    start_lane, start_s = start
    goal_lane, goal_s = goal
    goal_xy = _lane_piece(town, goal_lane, goal_s, goal_s + 0.1)[0]
    seq = plan_lanes(town, start_lane, goal_lane, goal_xy)
    if len(seq) == 1 and goal_s <= start_s:
        raise RouteNotFound("goal is behind the start on the same lane")
    pieces: list[tuple[np.ndarray, int, int]] = []  # (points, lane, command)
    s = start_s  # arc length at which the route enters the current lane
    for k, (lane, _) in enumerate(seq):
        length = float(town.lane_length_m[lane])
        last = k == len(seq) - 1
        nxt_how = "" if last else seq[k + 1][1]
        if nxt_how in ("left", "right"):
            nxt_lane = seq[k + 1][0]
            change_s = min(max(s + 2.0, min(s + 0.35 * (length - s), length - LANE_CHANGE_LENGTH_M - 2.0)), length - 1.0)
            ratio = float(town.lane_length_m[nxt_lane]) / max(length, 1e-6)
            if k + 1 == len(seq) - 1:
                # into the goal's lane: land before the goal, or the route would run past it
                change_s = min(change_s, (goal_s - 1.0) / ratio - LANE_CHANGE_LENGTH_M)
                if change_s < s:
                    raise RouteNotFound(f"no room to change into lane {nxt_lane} before the goal at s={goal_s:.1f} m")
            pieces.append((_lane_piece(town, lane, s, change_s), lane, int(town.lane_turn[lane])))
            land_s = min((change_s + LANE_CHANGE_LENGTH_M) * ratio, float(town.lane_length_m[nxt_lane]) - 0.5)
            pieces.append((_lane_change_points(town, lane, nxt_lane, change_s, land_s), nxt_lane,
                           CHANGELANELEFT if nxt_how == "left" else CHANGELANERIGHT))
            s = land_s
        else:
            pieces.append((_lane_piece(town, lane, s, goal_s if last else length), lane, int(town.lane_turn[lane])))
            s = 0.0
    # stitch: resample the whole polyline at 1 m and carry lane/command per point
    all_pts, all_lane, all_cmd = [], [], []
    for pts, lane, cmd in pieces:
        if len(pts) == 0:
            continue
        all_pts.append(pts)
        all_lane.append(np.full(len(pts), lane))
        all_cmd.append(np.full(len(pts), cmd))
    pts = np.concatenate(all_pts)
    lanes = np.concatenate(all_lane)
    cmds = np.concatenate(all_cmd)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6])
    pts, lanes, cmds = pts[keep], lanes[keep], cmds[keep]
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(2, int(round(cum[-1] / ROUTE_STEP_M)) + 1)
    s_dense = np.linspace(0.0, cum[-1], n)
    dense = np.stack([np.interp(s_dense, cum, pts[:, 0]), np.interp(s_dense, cum, pts[:, 1])], axis=-1)
    src = np.clip(np.searchsorted(cum, s_dense, side="right") - 1, 0, len(pts) - 1)
    lane_d = lanes[src].astype(np.int32)
    cmd_d = cmds[src].astype(np.int8)
    cmd_d[cmd_d > 5] = LANEFOLLOW
    d = np.gradient(dense, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    return Route(town.name, dense, yaw, lane_d, cmd_d, _goal_indices(cmd_d))


def _goal_indices(command: np.ndarray) -> np.ndarray:
    n = len(command)
    idx = [0]
    change = np.nonzero(np.diff(command.astype(np.int64)) != 0)[0] + 1
    for c in change:
        idx.append(int(c))
    idx.append(n - 1)
    idx = sorted(set(idx))
    out = [idx[0]]
    step = int(MAX_GOAL_SPACING_M / ROUTE_STEP_M)
    for i in idx[1:]:
        while i - out[-1] > step:
            out.append(out[-1] + step)
        out.append(i)
    return np.asarray(sorted(set(out)), dtype=np.int64)


def random_route(town: TownMap, rng: np.random.Generator, min_length_m: float = 150.0, max_length_m: float = 400.0,
                 tries: int = 50) -> Route:
    """A route between two random spawn points, of a length within the bounds when possible."""
    best = None
    for _ in range(tries):
        i, j = rng.integers(0, len(town.spawn_lane), size=2)
        start = (int(town.spawn_lane[i]), float(town.spawn_s[i]))
        goal = (int(town.spawn_lane[j]), float(town.spawn_s[j]))
        try:
            route = plan_route(town, start, goal)
        except RouteNotFound:
            continue
        if min_length_m <= route.length_m <= max_length_m:
            return route
        if best is None or abs(route.length_m - min_length_m) < abs(best.length_m - min_length_m):
            best = route
    if best is None:
        raise RouteNotFound(f"no route found in {town.name}")
    return best


class GoalPlanner:
    """The next sparse goal point, advanced like CARLA's RoutePlanner.

    Goals are popped while a later goal (within ``max_distance_m`` of route
    distance) is within ``min_distance_m`` of the vehicle; the target is the goal
    after the last popped one.
    """

    def __init__(self, route: Route, min_distance_m: float = 3.5, max_distance_m: float = 50.0):
        self.goals = route.goals
        self.commands = route.command[route.goal_index]
        self.min_distance_m = min_distance_m
        self.max_distance_m = max_distance_m
        self.cursor = 0
        self._cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(self.goals, axis=0), axis=1))])

    def step(self, position_xy: np.ndarray) -> tuple[np.ndarray, int]:
        """Goal point (world) and its command for a vehicle at ``position_xy``."""
        g = self.goals
        if len(g) - self.cursor <= 1:
            return g[-1], int(self.commands[-1])
        to_pop = _goals_to_pop(g, self._cumulative, self.cursor, float(position_xy[0]), float(position_xy[1]),
                               self.min_distance_m, self.max_distance_m)
        self.cursor = min(self.cursor + to_pop, len(g) - 2)
        k = self.cursor + 1
        return g[k], int(self.commands[k])


class RouteTracker:
    """Progress of a vehicle along a dense route, searched in a window ahead.

    The index only moves forward, and only to points within ``max_jump_distance_m``,
    so a vehicle cutting across cannot skip route it did not drive.
    """

    def __init__(self, route: Route, window: int = 40, max_jump_distance_m: float = 8.0):
        self.route = route
        self.window = window
        self.max_jump_distance_m = max_jump_distance_m
        self.index = 0
        self.distance_m = 0.0
        self.lateral_m = 0.0
        self.heading_error_rad = 0.0

    def update(self, x: float, y: float, yaw: float) -> None:
        self.index, self.distance_m, self.lateral_m = _track(self.route.points, self.index, self.window, self.max_jump_distance_m, float(x), float(y))
        self.heading_error_rad = wrap_angle(float(yaw) - float(self.route.yaw[self.index]))

    @property
    def progress_m(self) -> float:
        return float(self.index * ROUTE_STEP_M)

    @property
    def distance_to_end_m(self) -> float:
        return float(self.route.length_m - self.progress_m)


def training_route(town: TownMap, index: int, min_length_m: float = 150.0, max_length_m: float = 400.0) -> Route:
    """The ``index``-th training route of a town: fixed by the town and the index alone."""
    town_number = int(town.name[-2:]) if town.name[-2:].isdigit() else 0
    rng = np.random.default_rng([2026, town_number, int(index)])
    return random_route(town, rng, min_length_m, max_length_m)


@numba.njit(cache=True)
def _track(points, index, window, max_jump_m, x, y):
    """Forward-only nearest route point in a window; returns (index, distance, lateral)."""
    n = points.shape[0]
    lo = max(index - 5, 0)
    hi = min(index + window, n)
    best_k, best_d = lo, np.inf
    for k in range(lo, hi):
        d = math.hypot(points[k, 0] - x, points[k, 1] - y)
        if d < best_d:
            best_k, best_d = k, d
    if best_k > index and best_d <= max_jump_m:
        index = best_k
    i = min(index, n - 2)
    sx, sy = points[i + 1, 0] - points[i, 0], points[i + 1, 1] - points[i, 1]
    seg = max(math.hypot(sx, sy), 1e-6)
    lateral = (sx * (y - points[i, 1]) - sy * (x - points[i, 0])) / seg
    return index, best_d, lateral


@numba.njit(cache=True)
def _goals_to_pop(goals, cumulative, cursor, x, y, min_distance_m, max_distance_m):
    """How many goals to pop (CARLA RoutePlanner rule): the farthest goal within
    ``min_distance_m`` among those up to ``max_distance_m`` of route distance ahead."""
    to_pop = 0
    farthest = -1.0
    for i in range(cursor + 1, goals.shape[0]):
        if cumulative[i - 1] - cumulative[cursor] > max_distance_m:
            break
        d = math.hypot(goals[i, 0] - x, goals[i, 1] - y)
        if d <= min_distance_m and d > farthest:
            farthest = d
            to_pop = i - cursor
    return to_pop
