"""Kinematic bicycle model with the equations of highway-env's ``Vehicle.step``.

highway-env integrates (``highway_env/vehicle/kinematics.py``)::

    beta     = arctan(tan(delta_f) / 2)
    position += speed * [cos(yaw + beta), sin(yaw + beta)] * dt
    yaw      += speed * sin(beta) / (length / 2) * dt
    speed    += acceleration * dt

with the slip angle ``beta`` at the centre of a vehicle whose axles sit at
+-length/2. cat-gym uses the same update, vectorised over any batch shape, for
the ego, for the forecasts of the BEV and for the expert's rollouts.
"""

from __future__ import annotations

import math

import numpy as np

from cat_gym.world.state import DT_S

EGO_LENGTH_M = 4.9
EGO_WIDTH_M = 2.1
MAX_STEER_RAD = np.deg2rad(60.0)
"""Front-wheel angle at steer = +-1: highway-env's ``ControlledVehicle.MAX_STEERING_ANGLE``
(pi / 3). With highway-env's equations (the whole length as wheelbase) this turns on
a 3.7 m radius; at 35 degrees it was 7.4 m, wider than many junction turns."""
MAX_THROTTLE_ACCEL_MPS2 = 4.0
"""Acceleration at full throttle from standstill."""
MAX_BRAKE_DECEL_MPS2 = 8.0
"""Deceleration at full brake."""
DRAG_PER_S = 0.02
"""Speed-proportional rolling and air drag (1/s), so a coasting car slows."""
MAX_SPEED_MPS = 25.0


def bicycle_step(x, y, yaw, speed, steer_rad, accel_mps2, length_m, dt_s: float = DT_S):
    """One step of highway-env's kinematic bicycle model (any broadcastable shapes).

    ``steer_rad`` is the front-wheel angle, positive counter-clockwise. Returns
    ``(x, y, yaw, speed)``; the speed is not clipped here.
    """
    if all(isinstance(v, float) for v in (x, y, yaw, speed, steer_rad, accel_mps2, length_m)):
        # scalar fast path (the ego): the same equations with math instead of numpy
        beta = math.atan(0.5 * math.tan(steer_rad))
        return (x + speed * math.cos(yaw + beta) * dt_s, y + speed * math.sin(yaw + beta) * dt_s,
                yaw + speed * math.sin(beta) / (0.5 * length_m) * dt_s, speed + accel_mps2 * dt_s)
    beta = np.arctan(0.5 * np.tan(steer_rad))
    x_new = x + speed * np.cos(yaw + beta) * dt_s
    y_new = y + speed * np.sin(yaw + beta) * dt_s
    yaw_new = yaw + speed * np.sin(beta) / (0.5 * length_m) * dt_s
    speed_new = speed + accel_mps2 * dt_s
    return x_new, y_new, yaw_new, speed_new


def yaw_rate_to_steer(yaw_rate: np.ndarray, speed: np.ndarray, length_m: np.ndarray) -> np.ndarray:
    """Front-wheel angle that produces ``yaw_rate`` at ``speed`` (inverse of the model)."""
    speed = np.maximum(np.asarray(speed, dtype=np.float64), 0.5)
    sin_beta = np.clip(yaw_rate * 0.5 * length_m / speed, -0.99, 0.99)
    beta = np.arcsin(sin_beta)
    return np.arctan(2.0 * np.tan(beta))


def rollout(x, y, yaw, speed, steer_rad, length_m, horizon_s: float, step_s: float, accel_mps2=0.0):
    """Roll the bicycle model forward at constant control.

    Inputs are arrays of one shape (N,); returns an array (T, N, 3) of
    ``[x, y, yaw]`` at ``step_s, 2 step_s, ..., horizon_s``. The model is
    integrated at the simulation tick and sampled every ``step_s``.
    """
    x = np.array(x, dtype=np.float64)
    y = np.array(y, dtype=np.float64)
    yaw = np.array(yaw, dtype=np.float64)
    speed = np.array(speed, dtype=np.float64)
    n_out = int(round(horizon_s / step_s))
    sub = max(1, int(round(step_s / DT_S)))
    dt = step_s / sub
    out = np.empty((n_out,) + x.shape + (3,))
    for k in range(n_out):
        for _ in range(sub):
            x, y, yaw, speed = bicycle_step(x, y, yaw, speed, steer_rad, accel_mps2, length_m, dt)
            speed = np.maximum(speed, 0.0)
        out[k, ..., 0], out[k, ..., 1], out[k, ..., 2] = x, y, yaw
    return out


def control_to_accel(throttle: float, brake: float, speed_mps: float) -> float:
    """Longitudinal acceleration (m/s^2) from throttle and brake in [0, 1].

    Throttle force fades linearly to zero at ``MAX_SPEED_MPS``; drag is
    proportional to speed. The caller keeps the speed non-negative.
    """
    traction = throttle * MAX_THROTTLE_ACCEL_MPS2 * max(0.0, 1.0 - speed_mps / MAX_SPEED_MPS)
    return traction - brake * MAX_BRAKE_DECEL_MPS2 - DRAG_PER_S * speed_mps
