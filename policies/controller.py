"""PID control, and the waypoint controller shared by every waypoint-predicting agent.

``WaypointController`` turns 10 ego-frame waypoints (x forward, y left, metres,
0.25 s apart) into the env action ``[steer, acceleration]`` (steer > 0 turns right,
acceleration > 0 throttle, < 0 brake). Gains and rules follow the LAV / CaT agents
(REFERENCE.md) except the turn PID, which is TCP's 1.25 / 0.75 / 0.3 on the angle to an
aim waypoint (degrees / 90): with LAV's 1.0 / 0.5 / 0.2 the shipped teacher swung wide
out of right turns into the oncoming lane (longest6 routes 0, 6, 12, 18, 24, 30, one
repetition: RC 86.9, vehicle collisions 5.99 / km, lane changes 3.84 / km; with TCP's
gains RC 100, 3.17 / km, 0.20 / km). The turn PID's integral restarts whenever the
angle error changes sign (``turn_anti_windup``, on by default): with the plain windowed
integral the memory of a turn kept steering after the turn had ended, and the teacher
came out of right turns onto the kerb side, into the parked cars (33 of the 173
collisions of ``results/teacher_windup/longest6.json`` were with the layout), and out of
left turns into the oncoming lane. Chosen on every other route of ``town0205`` (20
routes, the third teacher; ``results/controller_town0205.md``): DS 55.6 -> 63.1,
layout collisions 6 -> 0. On ``longest6`` it cut the layout collisions from 33 to 10
but did not raise DS (13.8 against 19.7, ``results/teacher_v3/README.md``). Speed PID 5.0 / 0.5 / 1.0 with a 40-step integral window, throttle at most
0.8, speed at most 35 km/h, desired speed = mean waypoint step / 0.25 s, brake when
the mean step is under 0.2 m, and a creep rule after a long stop. The aim waypoint is
the fourth; when it is closer than ``min_aim_m`` (1 m) the last one is aimed at instead
(3 m made the teacher worse on ``town0205``).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from cat_gym.world.kinematics import EGO_LENGTH_M, MAX_STEER_RAD

WAYPOINT_SPACING_S = 0.25
LATERAL_MODES = ("pid", "pursuit")
"""``pid``: the turn PID on the angle to the aim waypoint; ``pursuit``: pure pursuit of it
(curvature 2 y / d^2, front-wheel angle atan(wheelbase x curvature))."""
NUM_WAYPOINTS = 10


def pursuit_steer_left(target_x: float, target_y: float, wheelbase_m: float, min_distance_m: float) -> float:
    """Pure pursuit of an ego-frame point: curvature 2 y / d^2 (d at least ``min_distance_m``),
    bicycle front-wheel angle atan(wheelbase x curvature), as a normalised steer in [-1, 1],
    positive turning left (the env's action steer is its negative)."""
    distance_sq = max(target_x * target_x + target_y * target_y, min_distance_m * min_distance_m)
    return float(np.clip(math.atan(wheelbase_m * 2.0 * target_y / distance_sq) / MAX_STEER_RAD, -1.0, 1.0))


class PID:
    """PID with a windowed integral (the mean of the last ``window`` errors).

    ``reset_on_sign_change``: when the error changes sign, the integral restarts from
    that error (anti-windup: the memory of a long turn does not push on past its end).
    """

    def __init__(self, kp: float, ki: float, kd: float, window: int = 40, reset_on_sign_change: bool = False):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.reset_on_sign_change = bool(reset_on_sign_change)
        self._errors: deque[float] = deque([0.0] * window, maxlen=window)

    def reset(self) -> None:
        for i in range(len(self._errors)):
            self._errors[i] = 0.0

    def step(self, error: float) -> float:
        error, previous = float(error), self._errors[-1]
        if self.reset_on_sign_change and error * previous < 0.0:
            self.reset()
        self._errors.append(error)
        integral = sum(self._errors) / len(self._errors)
        return self.kp * error + self.ki * integral + self.kd * (error - previous)


def plan_speed_mps(waypoints: np.ndarray) -> float:
    """The speed a plan asks for: the mean distance between consecutive waypoints (the first
    from the ego at the origin) over their 0.25 s spacing."""
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    steps = np.linalg.norm(np.diff(np.vstack([np.zeros((1, 2)), wp]), axis=0), axis=1)
    return float(steps.mean()) / WAYPOINT_SPACING_S


class WaypointController:
    """Waypoints (10, 2) in the ego frame and the ego speed -> ``[steer, acceleration]``."""

    def __init__(self, turn_gains=(1.25, 0.75, 0.3), speed_gains=(5.0, 0.5, 1.0), window: int = 40, max_throttle: float = 0.8,
                 max_speed_mps: float = 35.0 / 3.6, aim_index: int = 3, brake_step_m: float = 0.2, creep_after_s: float = 20.0,
                 creep_speed_mps: float = 1.0, creep_for_s: float = 1.5, dt_s: float = 0.1, lateral: str = "pid",
                 wheelbase_m: float = EGO_LENGTH_M, turn_anti_windup: bool = True,
                 min_aim_m: float = 1.0):
        if lateral not in LATERAL_MODES:
            raise ValueError(f"lateral={lateral!r} is invalid: expected one of {LATERAL_MODES}")
        self.lateral, self.wheelbase_m = lateral, float(wheelbase_m)
        self.turn = PID(*turn_gains, window=window, reset_on_sign_change=turn_anti_windup)
        self.speed = PID(*speed_gains, window=window)
        self.max_throttle = max_throttle
        self.max_speed_mps = max_speed_mps
        self.aim_index = aim_index
        self.min_aim_m = float(min_aim_m)
        self.brake_step_m = brake_step_m
        self.creep_after_s, self.creep_speed_mps, self.creep_for_s = creep_after_s, creep_speed_mps, creep_for_s
        self.dt_s = dt_s
        self._stopped_s = 0.0
        self._creep_left_s = 0.0

    def reset(self) -> None:
        self.turn.reset()
        self.speed.reset()
        self._stopped_s = 0.0
        self._creep_left_s = 0.0

    def creeping(self, speed_mps: float) -> bool:
        """Whether the creep rule drives the next ``control`` call at this speed (unless it
        holds): a creep under way, or the wait after a long stop about to run out."""
        stopped = self._stopped_s + self.dt_s if speed_mps < 0.1 else 0.0
        return self._creep_left_s > 0.0 or stopped > self.creep_after_s

    def aim_point_index(self, waypoints: np.ndarray) -> int:
        """The index of the waypoint that ``control`` steers at: ``aim_index``, or the last
        one when that lies closer than ``min_aim_m`` (a short plan)."""
        wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        index = min(self.aim_index, len(wp) - 1)
        return index if np.hypot(*wp[index]) >= self.min_aim_m else len(wp) - 1

    def plan_stops(self, desired_mps: float) -> bool:
        """Whether a plan asking for ``desired_mps`` (``plan_speed_mps``) is a stop: its mean step is under ``brake_step_m``
        (``control`` brakes outside a creep)."""
        return desired_mps < self.brake_step_m / WAYPOINT_SPACING_S

    def control(self, waypoints: np.ndarray, speed_mps: float, brake: bool = False, hold: bool = False,
                pause: bool = False) -> np.ndarray:
        """``brake``: the agent's own wish to stop (a brake classifier): full brake whatever the
        waypoints say, except while creeping (the creep rule still frees a car that stands too long).
        ``hold``: a stop that not even the creep rule overrides (it ends a creep and restarts its wait).
        ``pause``: a stop that the creep rule does not override either, but the time stood
        keeps counting through it: once it ends, a car that has stood long enough creeps
        at once (a red stop line: traffic lights are green for 10 s, less than the wait,
        so a wait restarted on every red would never let a car creep out of a deadlock at
        a signalised junction)."""
        wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
        if wp.shape[0] < 2 or not np.isfinite(wp).all():
            raise ValueError(f"waypoints must be a finite (N >= 2, 2) array, got shape {np.shape(waypoints)}")
        desired = min(plan_speed_mps(wp), self.max_speed_mps)
        # creep: after a long stop with waypoints that barely move, roll forward a little
        if speed_mps < 0.1:
            self._stopped_s += self.dt_s
        else:
            self._stopped_s = 0.0
        if hold:
            self._creep_left_s, self._stopped_s = 0.0, 0.0
        elif pause:
            self._creep_left_s = 0.0
        elif self._stopped_s > self.creep_after_s:
            self._creep_left_s, self._stopped_s = self.creep_for_s, 0.0
        if self._creep_left_s > 0.0:
            self._creep_left_s -= self.dt_s
            desired = max(desired, self.creep_speed_mps)
        brake = bool(hold) or bool(pause) or ((bool(brake) or self.plan_stops(desired)) and self._creep_left_s <= 0.0)
        aim = wp[self.aim_point_index(wp)]
        if self.lateral == "pursuit":
            steer_left = pursuit_steer_left(float(aim[0]), float(aim[1]), self.wheelbase_m, min_distance_m=0.5)
        else:
            angle = math.degrees(math.atan2(aim[1], aim[0])) / 90.0 if np.hypot(*aim) > 0.5 else 0.0
            steer_left = float(np.clip(self.turn.step(angle), -1.0, 1.0))
        if brake:
            self.speed.step(desired - speed_mps)
            return np.array([-steer_left, -1.0], dtype=np.float32)
        throttle = float(np.clip(self.speed.step(desired - speed_mps), -1.0, self.max_throttle))
        return np.array([-steer_left, throttle], dtype=np.float32)
