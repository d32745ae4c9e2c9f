"""The privileged rule-based expert: the teacher of the teachers (DESIGN section 5).

It reads the true world state (``env.unwrapped.world`` and the route), in the
spirit of TransFuser's and carla_garage's autopilots (REFERENCE.md):

* lateral: PID on the angle to an aim point on the dense route, 4-10 m ahead;
* longitudinal: PID towards a target speed: the lane's speed limit capped at
  8 m/s, 5 m/s in and just before junctions, 4 m/s through turns, 3 m/s near
  pedestrians close to the route;
* lights: stops before a red stop line on its route, and before a yellow one it
  can still stop for comfortably;
* hazards: rolls itself forward along the route at its target speed, and every
  vehicle (constant speed and yaw rate: the kinematic bicycle model at its current
  steer) and pedestrian (constant velocity) within 40 m forward, every 0.25 s, for
  1.5 s (4 s in and before junctions, longer when fast); any box overlap with an
  actor not behind it means brake;
* deadlocks: stopped for a vehicle for 12 s, it creeps at 1.5 m/s for 2 s, still
  braking for anything it would meet within 0.75 s.

The expert's labels (waypoints from its own future trajectory) are computed from
the logged drive (``cat_gym.data``); ``act`` also leaves ``self.info`` with its
target speed and the reason it brakes.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from cat_gym.world.queries import rects_overlap
from cat_gym.world.state import DT_S, LIGHT_RED, LIGHT_YELLOW, PEDESTRIAN_RADIUS_M
from cat_gym.world.traffic_kernels import WHY_OBSTACLE, travel_time
from cat_gym.world.vehicles import conflict_zones
from policies.controller import PID

CRUISE_MPS = 8.0
JUNCTION_MPS = 5.0
TURN_MPS = 4.0
PEDESTRIAN_MPS = 3.0
CREEP_MPS = 1.5
STEP_S = 0.25
"""Time step of the hazard rollouts."""
CREEP_LOOK_STEPS = 3
"""Creeping, it brakes only for vehicles it would meet within this many steps (with
tighter box margins)."""

GATE_LOOKAHEAD_M = 20.0
"""The expert checks the junction connector it takes next from this far before it."""
GATE_ACCEL_MPS2 = 1.5
"""The acceleration the junction check assumes for the expert (it pulls away gently)."""
FOE_COMFORT_DECEL_MPS2 = 4.5
"""Background vehicles' comfortable deceleration (``TrafficParams``): one nearer to its
stop line than it can stop with it is committed to its connector."""
GATE_GIVE_UP_S = 20.0
"""After waiting this long at a junction for a vehicle that does not move, the expert
leaves it to the hazard rollout."""
GATE_MARGIN_S = 1.0
"""The expert enters a junction connector only if it would leave each conflict zone this
long before a crossing vehicle gets there (the margin of the background traffic)."""

_WAITING = np.zeros(8, dtype=np.bool_)
_WAITING[WHY_OBSTACLE] = True
"""Why-codes of background vehicles on a connector that, stopped, wait for the ego: the
junction check does not wait for them in turn (the hazard rollout still sees them)."""

# reasons to brake (self.info["hazard"])
NONE, VEHICLE, PEDESTRIAN, LIGHT, JUNCTION = 0, 1, 2, 3, 4
HAZARD_NAMES = ("none", "vehicle", "pedestrian", "light", "junction")


@numba.njit(cache=True, nogil=True)
def _scan_route(points, lanes, commands, index, lane_light, lane_junction, lane_limit, light_state, ex, ey, eyaw, speed, aim_m):
    """One pass over the route ahead of ``index``.

    Returns (aim_x, aim_y in the ego frame, distance to the next red/yellow stop line on
    the route (inf if none within 60 m), its state, metres to the next junction (inf if
    none within 30 m), a turn ahead within 15 m (bool), the lane's speed limit)."""
    n = points.shape[0]
    c, s = math.cos(eyaw), math.sin(eyaw)
    ai = min(index + int(aim_m), n - 1)
    dx, dy = points[ai, 0] - ex, points[ai, 1] - ey
    aim_x, aim_y = c * dx + s * dy, -s * dx + c * dy
    stop_m, stop_state = np.inf, 0
    junction_m = np.inf
    turn = False
    for k in range(index, min(index + 60, n - 1)):
        lane, nxt = lanes[k], lanes[k + 1]
        d = float(k - index)
        if junction_m == np.inf and lane_junction[lane] >= 0 and d < 30.0:
            junction_m = d
        if d < 15.0 and (commands[k] == 0 or commands[k] == 1):
            turn = True
        if stop_m == np.inf and nxt != lane and lane_light[lane] >= 0:
            state = light_state[lane_light[lane]]
            if state == 2 or state == 1:
                stop_m, stop_state = d, state
            else:
                # green: later lights on the route are too far to matter now
                break
    limit = lane_limit[lanes[min(index, n - 1)]]
    return aim_x, aim_y, stop_m, stop_state, junction_m, turn, limit


@numba.njit(cache=True, nogil=True)
def _route_pose(points, yaw, index, s_m):
    """Pose on the route ``s_m`` metres after point ``index`` (1 m spacing)."""
    n = points.shape[0]
    f = index + s_m
    i = min(int(f), n - 2)
    if i < 0:
        i = 0
    t = min(max(f - i, 0.0), 1.0)
    return (points[i, 0] + t * (points[i + 1, 0] - points[i, 0]), points[i, 1] + t * (points[i + 1, 1] - points[i, 1]), yaw[i])


@numba.njit(cache=True, nogil=True)
def _first_conflict(points, yaw, index, lateral_x, lateral_y, plan_speed, steps, step_s, ego_hl, ego_hw, ex, ey, eyaw,
                    v_pose, v_speed, v_yaw_rate, v_size, p_pose, p_speed, ped_r, reach_m, imminent_steps):
    """Earliest rollout step (1..steps) at which the ego's box along the route meets an
    actor's forecast box; returns (step, kind, actor index) or (-1, 0, -1).

    Actors behind the ego (more than half its length back) are ignored: braking does
    not help against them. ``imminent_steps`` > 0 limits vehicles to conflicts within
    that many steps (creeping)."""
    c, s = math.cos(eyaw), math.sin(eyaw)
    best, kind, who = -1, 0, -1
    # the ego's path: route poses ahead, shifted by its current offset from the route
    path = np.empty((steps + 1, 3))
    for k in range(steps + 1):
        px, py, pyaw = _route_pose(points, yaw, index, plan_speed * k * step_s)
        path[k, 0], path[k, 1], path[k, 2] = px + lateral_x, py + lateral_y, pyaw
    path[0, 0], path[0, 1], path[0, 2] = ex, ey, eyaw
    for i in range(v_pose.shape[0]):
        dx, dy = v_pose[i, 0] - ex, v_pose[i, 1] - ey
        fwd = c * dx + s * dy
        if fwd < -ego_hl or dx * dx + dy * dy > reach_m * reach_m:
            continue
        x, y, h = v_pose[i, 0], v_pose[i, 1], v_pose[i, 2]
        hl, hw = 0.5 * v_size[i, 0], 0.5 * v_size[i, 1]
        last = steps if imminent_steps <= 0 else min(steps, imminent_steps)
        for k in range(0, last + 1):
            if best >= 0 and k >= best:
                break
            if k > 0:
                x += v_speed[i] * step_s * math.cos(h + 0.5 * v_yaw_rate[i] * step_s)
                y += v_speed[i] * step_s * math.sin(h + 0.5 * v_yaw_rate[i] * step_s)
                h += v_yaw_rate[i] * step_s
            e = path[k]
            if rects_overlap(e[0], e[1], math.cos(e[2]), math.sin(e[2]), ego_hl, ego_hw, x, y, math.cos(h), math.sin(h), hl, hw):
                best, kind, who = k, 1, i
                break
    for i in range(p_pose.shape[0]):
        dx, dy = p_pose[i, 0] - ex, p_pose[i, 1] - ey
        fwd = c * dx + s * dy
        if fwd < -ego_hl or dx * dx + dy * dy > reach_m * reach_m:
            continue
        h = p_pose[i, 2]
        vx, vy = p_speed[i] * math.cos(h), p_speed[i] * math.sin(h)
        ch, sh = math.cos(h), math.sin(h)
        for k in range(0, steps + 1):
            if best >= 0 and k >= best:
                break
            e = path[k]
            x, y = p_pose[i, 0] + vx * k * step_s, p_pose[i, 1] + vy * k * step_s
            if rects_overlap(e[0], e[1], math.cos(e[2]), math.sin(e[2]), ego_hl, ego_hw, x, y, ch, sh, ped_r, ped_r):
                best, kind, who = k, 2, i
                break
    return best, kind, who


@numba.njit(cache=True, nogil=True)
def _junction_gate(route_lanes, index, speed, ego_len, plan_mps, lane_junction, lane_len, lane_vmax, lane_light, conflicts,
                   zones, light_state, v_lane, v_s, v_speed, v_len, v_next, v_why, why_waiting, lookahead):
    """Whether the expert must wait before the junction connector its route takes next.

    Returns (metres from the ego's centre to the connector's start, or inf if there is no
    connector within ``lookahead`` or the ego is already on it; the index of a vehicle it
    yields to, or -1). Like the background traffic it enters only if it would clear each
    conflict zone of that connector ``GATE_MARGIN_S`` before a vehicle on, or heading
    for (committed to: too near its line to stop comfortably), a conflicting connector
    can be there; the others yield to it once it is on its connector."""
    n = route_lanes.shape[0]
    if lane_junction[route_lanes[index]] >= 0:
        return np.inf, -1
    d_in, a = np.inf, -1
    for k in range(index + 1, min(index + int(lookahead) + 1, n)):
        if lane_junction[route_lanes[k]] >= 0:
            d_in, a = float(k - index), route_lanes[k]
            break
    if a < 0:
        return np.inf, -1
    front_in = d_in - 0.5 * ego_len
    for m in range(conflicts.shape[1]):
        c = conflicts[a, m]
        if c < 0:
            break
        fa, ta, fc, tc = zones[a, m, 0], zones[a, m, 1], zones[a, m, 2], zones[a, m, 3]
        t_enter = travel_time(front_in + fa, speed, GATE_ACCEL_MPS2, plan_mps)
        t_clear = travel_time(front_in + ta + ego_len, speed, GATE_ACCEL_MPS2, plan_mps) + GATE_MARGIN_S
        for i in range(v_lane.shape[0]):
            li = v_lane[i]
            if li == c:
                to_zone = fc - (v_s[i] + 0.5 * v_len[i])
                if v_s[i] - 0.5 * v_len[i] >= tc:
                    continue  # past the zone
                if v_speed[i] < 0.5 and why_waiting[v_why[i]]:
                    continue  # it stands, waiting for an ego (this one) or a pedestrian: the rollout sees it
            elif v_next[i] == c:
                to_line = lane_len[li] - v_s[i] - 0.5 * v_len[i]
                if to_line > 40.0:
                    continue
                if not (v_speed[i] > 1.0 and to_line < v_speed[i] * v_speed[i] / (2.0 * FOE_COMFORT_DECEL_MPS2) + 1.0):
                    continue  # it can still stop: it yields to the ego once the ego is on its connector
                to_zone = to_line + fc
            else:
                continue
            v = v_speed[i]
            t_foe = 0.0 if to_zone <= 0.0 else travel_time(to_zone, v, 1.5, max(lane_vmax[c], 1.0))
            if t_foe >= t_clear:
                continue
            # it is there before the ego has left: fine only if it has left before the ego gets there
            t_gone = travel_time(to_zone + (tc - fc) + v_len[i], v, 1.5, max(lane_vmax[c], 1.0)) + GATE_MARGIN_S
            if t_gone > t_enter:
                return d_in, i
    return d_in, -1


def _leader_like(pose, x: float, y: float, yaw: float) -> bool:
    """Whether a vehicle at ``pose`` is ahead of the ego in its lane, heading the same way."""
    dx, dy = float(pose[0]) - x, float(pose[1]) - y
    fwd = math.cos(yaw) * dx + math.sin(yaw) * dy
    side = -math.sin(yaw) * dx + math.cos(yaw) * dy
    dyaw = abs((float(pose[2]) - yaw + math.pi) % (2.0 * math.pi) - math.pi)
    return fwd > 0.0 and abs(side) < 1.5 and dyaw < math.radians(30.0)


class Expert:
    """Privileged rule-based driver: ``act(env) -> [steer, acceleration]``."""

    name = "expert"
    observation = "none"
    """Reads the world itself; needs no rendered observation."""

    def __init__(self, cruise_mps: float = CRUISE_MPS, steer_gains=(1.45, 0.85, 0.35), speed_gains=(5.0, 0.5, 1.0), max_throttle: float = 0.75):
        self.cruise_mps = cruise_mps
        # gains of TransFuser's autopilot (1.25 / 0.75 / 0.3 on angle / 90 deg) x 70 / 60:
        # its unit steer turns the wheels about 70 degrees, ours 60
        self.turn = PID(*steer_gains, window=20)
        self.speed = PID(*speed_gains, window=40)
        self.max_throttle = max_throttle
        self.info: dict = {}
        self._blocked_s = 0.0
        self._creep_s = 0.0
        self._stopping = False
        self._gate_wait_s = 0.0

    def reset(self, env=None) -> None:
        self.turn.reset()
        self.speed.reset()
        self.info = {}
        self._blocked_s = 0.0
        self._creep_s = 0.0
        self._stopping = False
        self._gate_wait_s = 0.0

    def act(self, env, obs=None) -> np.ndarray:
        u = env.unwrapped
        world, route, tracker = u.world, u.route, u.tracker
        town = world.town
        x, y, yaw, speed, _, length, width = (float(v) for v in world.ego)
        aim_m = min(max(4.0 + 0.6 * speed, 4.0), 10.0)
        aim_x, aim_y, stop_m, stop_state, junction_m, turn, limit = _scan_route(
            route.points, route.lane, route.command, tracker.index, town.lane_light, town.lane_junction, town.lane_speed_limit_mps,
            world.lights.state, x, y, yaw, speed, aim_m)
        # target speed
        target = min(self.cruise_mps, float(limit))
        if junction_m < 12.0:
            target = min(target, JUNCTION_MPS)
        if turn:
            target = min(target, TURN_MPS)
        ped = world.pedestrians
        near_ped = False
        if ped.count:
            d = ped.xy - route.points[min(tracker.index + 6, len(route.points) - 1)]
            near_ped = bool(np.any((d[:, 0] ** 2 + d[:, 1] ** 2) < 100.0))
            if near_ped:
                target = min(target, PEDESTRIAN_MPS)
        hazard = NONE
        # lights: stop with the front bumper 1.5 m before the line
        if stop_m == np.inf:
            self._stopping = False
        else:
            gap = stop_m - 0.5 * length - 1.5
            can_stop = gap > speed * speed / (2.0 * 3.5) - 0.5
            # once it decided to stop for a yellow it keeps to it (until no red or yellow line is ahead)
            self._stopping = self._stopping or stop_state == LIGHT_RED or (stop_state == LIGHT_YELLOW and can_stop)
            if self._stopping:
                if gap < 0.5 and gap > -2.0:
                    target, hazard = 0.0, LIGHT
                elif gap >= 0.5:
                    target = min(target, math.sqrt(2.0 * 2.0 * gap))
                    if target < 0.5:
                        target, hazard = 0.0, LIGHT
        # the junction ahead: wait at its edge for crossing traffic (its turn to go)
        tr = world.traffic
        gate_m, gate_who = _junction_gate(route.lane, tracker.index, speed, length, TURN_MPS if turn else JUNCTION_MPS,
                                          town.lane_junction, town.lane_length_m, tr.lane_max_speed, town.lane_light, town.lane_conflicts,
                                          conflict_zones(town), world.lights.state, tr.lane, tr.s, tr.speed, tr.length, tr.next_lane,
                                          tr.why, _WAITING, GATE_LOOKAHEAD_M)
        if gate_who >= 0 and self._gate_wait_s > GATE_GIVE_UP_S and tr.speed[gate_who] < 0.1:
            gate_who = -1  # it waits for something else: after so long, the rollout below decides
        if gate_who >= 0:
            gap = gate_m - 0.5 * length - 0.5
            if gap > speed * speed / (2.0 * 4.0) - 0.5:  # it can still stop before the junction
                if gap < 0.5:
                    target, hazard = 0.0, max(hazard, JUNCTION)
                else:
                    target = min(target, math.sqrt(2.0 * 2.0 * gap))
                    if target < 0.5:
                        target, hazard = 0.0, max(hazard, JUNCTION)
        # (red phases in between count: it may wait through several cycles)
        self._gate_wait_s = self._gate_wait_s + DT_S if hazard in (JUNCTION, LIGHT) and speed < 0.5 else 0.0
        # vehicles and pedestrians
        in_junction = junction_m < 15.0
        creeping = self._creep_s > 0.0
        plan = CREEP_MPS if creeping else (max(target, 3.0) if hazard == NONE else 3.0)
        horizon_s = 4.0 if in_junction else max(1.5, speed / 4.0 + 1.0)
        steps = int(round(horizon_s / STEP_S))
        lat_x = x - route.points[tracker.index, 0]
        lat_y = y - route.points[tracker.index, 1]
        margin_l, margin_w = (0.2, 0.1) if creeping else (0.5, 0.25)
        k, kind, who = _first_conflict(route.points, route.yaw, tracker.index, lat_x, lat_y, plan, steps, STEP_S, 0.5 * length + margin_l,
                                       0.5 * width + margin_w, x, y, yaw, world.traffic.pose, world.traffic.speed, world.traffic.yaw_rate,
                                       world.traffic.size, ped.pose, ped.current_speed(), PEDESTRIAN_RADIUS_M + 0.3, 40.0,
                                       CREEP_LOOK_STEPS if creeping else 0)
        if k >= 0:
            hazard = max(hazard, VEHICLE if kind == 1 else PEDESTRIAN) if hazard != LIGHT else hazard
            target = 0.0
        # deadlock: waiting for a vehicle that does not move either (and that is not just
        # the one ahead of it in its lane: creeping up to that helps nobody)
        if hazard == VEHICLE and speed < 0.2 and not _leader_like(world.traffic.pose[who], x, y, yaw):
            self._blocked_s += DT_S
        elif hazard != VEHICLE:
            self._blocked_s = 0.0
        if self._blocked_s > 12.0:
            self._creep_s, self._blocked_s = 2.0, 0.0
        if creeping:
            self._creep_s -= DT_S
            if hazard == NONE or (hazard == VEHICLE and k < 0):
                target = CREEP_MPS  # slowly: it looks only CREEP_LOOK_STEPS ahead
        # controls
        angle = math.degrees(math.atan2(aim_y, aim_x)) / 90.0 if aim_x * aim_x + aim_y * aim_y > 0.25 else 0.0
        steer_left = float(np.clip(self.turn.step(angle), -1.0, 1.0))
        if target <= 0.0 and hazard != NONE:
            accel = -1.0
            self.speed.step(0.0 - speed)
        else:
            accel = float(np.clip(self.speed.step(target - speed), -1.0, self.max_throttle))
            if target < 0.3 and speed < 0.3:
                accel = -1.0
        if accel < 0.0:
            steer_left *= 0.5 if speed > 1.0 else 1.0
        self.info = {"target_speed": target, "hazard": HAZARD_NAMES[hazard], "hazard_actor": int(gate_who if hazard == JUNCTION else who)}
        return np.array([-steer_left, accel], dtype=np.float32)

