"""``cat-gym evaluate --trace``: the context of every counted infraction, for diagnosis.

A route's score says how often an agent collided; a trace says in what situation. For
each new infraction of a ``TRACED_KINDS`` kind, ``InfractionTrace`` writes one entry:

* ``infraction``: the record as in ``results.json`` (kind, t, x, y, actor_id);
* ``ego``: speed (m/s), lateral offset from the route (m, left > 0) and heading error
  against the route (degrees, left > 0) at that tick;
* ``actor`` (collisions with a vehicle, another ego or a pedestrian): its position in
  the ego frame (metres, x forward, y left), its heading relative to the ego's
  (degrees) and its speed, and a vehicle's ``length_m``, ``width_m`` and ``why``: the
  reason the background traffic gave it on that tick (``WHY_NAMES``: ``free``,
  ``leader``, ``light``, ``yield``, ``obstacle`` (an ego or a pedestrian on its way),
  ...);
* ``history``: the last ``seconds`` of ticks, oldest first: ``t``, ``speed``,
  ``steer`` and ``accel`` (the action), ``lateral_m``, ``heading_deg`` and every
  scalar and string of the agent's ``info`` (the teacher: ``brake_prob``, and its
  guard's reason to stop, ``guard``, while it has one), plus ``plan_mps`` (the
  speed its ``waypoints`` ask for: mean step / 0.25 s) when the agent reports waypoints.

A score also hides where a drive's time went (a timeout says only that it ran out). So
each standstill (under ``STOP_MPS``) of ``min_stop_s`` or more gets an entry too, with
``stop`` in place of ``infraction``: its start ``t``, ``duration_s``, ``x``, ``y``,
``lateral_m`` and ``heading_deg`` where it began; ``guard_s``, the seconds stood under each
of the agent's ``guard`` reasons (``none`` without one); ``plan_mps``, the median speed
the agent's waypoints asked for while it stood; ``ended``, ``moved`` or ``route_end``; and
the vehicles and pedestrians (up to ``NEARBY``, nearest first, within ``NEARBY_M``) in
the ego frame as it ended, like ``actor`` above (vehicles with their ``why``).

The entries go to ``trace.jsonl`` in the evaluation folder, one JSON line each, with
the route and repetition. Tracing reads the env and the agent and changes nothing:
the scores are the same with and without it.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from typing import Any

import numpy as np

from cat_gym.world.geometry import world_to_ego, wrap_angle
from cat_gym.world.traffic_kernels import WHY_NAMES
from policies.controller import plan_speed_mps

TRACE = "trace.jsonl"
TRACED_KINDS = ("pedestrian", "vehicle", "layout", "red_light", "route_deviation", "timeout", "blocked")
"""Every infraction kind but ``outside_lane`` (reported per stretch of road, many times a route)."""
STOP_MPS = 0.1
"""Under this speed the ego stands (the blocked criterion's threshold, too)."""
MIN_STOP_S = 10.0
NEARBY, NEARBY_M = 3, 15.0


def _agent_scalars(info: Any) -> dict[str, float | str]:
    out: dict[str, float | str] = {}
    if not isinstance(info, dict):
        return out
    for key, value in info.items():
        if isinstance(value, (bool, np.bool_)):
            continue
        if isinstance(value, (int, float, np.integer, np.floating)):
            out[key] = round(float(value), 4)
        elif isinstance(value, str):
            out[key] = value
    waypoints = info.get("waypoints")
    if waypoints is not None:
        out["plan_mps"] = round(plan_speed_mps(waypoints), 3)
    return out


class InfractionTrace:
    """Collects the context of each new infraction along one route (see the module docstring).

    ``reset()`` at the start of a route, ``after_step(env, action, agent_info)`` after
    each ``env.step``; it returns the entries of the infractions that step added (and of
    a long standstill that step ended). ``finish(env)`` after the route's last step
    returns the entry of a long standstill the route ended in.
    """

    def __init__(self, seconds: float = 3.0, dt_s: float = 0.1, min_stop_s: float = MIN_STOP_S):
        if not seconds > 0:
            raise ValueError(f"seconds={seconds!r} is invalid: expected a number > 0")
        if not min_stop_s > 0:
            raise ValueError(f"min_stop_s={min_stop_s!r} is invalid: expected a number > 0")
        self.history: deque[dict[str, float]] = deque(maxlen=max(1, int(round(seconds / dt_s))))
        self.dt_s, self.min_stop_s = dt_s, min_stop_s
        self._seen = 0
        self._stop: dict[str, Any] | None = None

    def reset(self) -> None:
        self.history.clear()
        self._seen = 0
        self._stop = None

    def finish(self, env) -> list[dict[str, Any]]:
        """The entry of the standstill the route ended in, if it lasted ``min_stop_s``."""
        return self._end_stop(env.unwrapped.world, "route_end")

    def _track_stop(self, world, tick: dict[str, Any]) -> list[dict[str, Any]]:
        if tick["speed"] >= STOP_MPS:
            return self._end_stop(world, "moved")
        if self._stop is None:
            self._stop = {"t": tick["t"], "x": round(float(world.ego[0]), 2), "y": round(float(world.ego[1]), 2),
                          "lateral_m": tick["lateral_m"], "heading_deg": tick["heading_deg"], "ticks": 0,
                          "guard_s": Counter(), "plan": []}
        stop = self._stop
        stop["ticks"] += 1
        stop["guard_s"][str(tick.get("guard", "none"))] += 1
        if "plan_mps" in tick:
            stop["plan"].append(tick["plan_mps"])
        return []

    def _end_stop(self, world, how: str) -> list[dict[str, Any]]:
        stop, self._stop = self._stop, None
        if stop is None or stop["ticks"] * self.dt_s < self.min_stop_s - 1e-9:
            return []
        out = {k: stop[k] for k in ("t", "x", "y", "lateral_m", "heading_deg")}
        out["duration_s"] = round(stop["ticks"] * self.dt_s, 1)
        out["guard_s"] = {k: round(n * self.dt_s, 1) for k, n in stop["guard_s"].most_common()}
        if stop["plan"]:
            out["plan_mps"] = round(float(np.median(stop["plan"])), 3)
        out["ended"] = how
        out.update(_nearby(world))
        return [{"stop": out}]

    def after_step(self, env, action: np.ndarray, agent_info: Any) -> list[dict[str, Any]]:
        env = env.unwrapped
        world, tracker = env.world, env.tracker
        ego = world.ego
        tick = {"t": round(float(world.t), 2), "speed": round(float(ego[3]), 3), "steer": round(float(action[0]), 3),
                "accel": round(float(action[1]), 3), "lateral_m": round(float(tracker.lateral_m), 3),
                "heading_deg": round(math.degrees(tracker.heading_error_rad), 2), **_agent_scalars(agent_info)}
        self.history.append(tick)
        infractions = env.scorer.infractions
        entries = []
        for record in infractions[self._seen:]:
            if record["kind"] not in TRACED_KINDS:
                continue
            entry = {"infraction": dict(record), "ego": {k: tick[k] for k in ("speed", "lateral_m", "heading_deg")},
                     "history": list(self.history)}
            actor = _actor(world, int(record["actor_id"])) if record["kind"] in ("vehicle", "pedestrian") else None
            if actor is not None:
                entry["actor"] = actor
            entries.append(entry)
        self._seen = len(infractions)
        return entries + self._track_stop(world, tick)


def _nearby(world, n: int = NEARBY, radius_m: float = NEARBY_M) -> dict[str, list[dict[str, Any]]]:
    """The ``n`` nearest vehicles and pedestrians within ``radius_m`` of the ego, in its frame."""
    x, y, yaw = (float(v) for v in world.ego[:3])
    out: dict[str, list[dict[str, Any]]] = {}
    for kind, group in (("vehicle", world.traffic), ("pedestrian", world.pedestrians)):
        pose = np.asarray(group.pose, dtype=float).reshape(-1, 3)
        dist = np.hypot(pose[:, 0] - x, pose[:, 1] - y)
        out[kind + "s"] = [_describe(kind, group, int(i), x, y, yaw) for i in np.argsort(dist)[:n] if dist[i] <= radius_m]
    return out


def _describe(kind: str, group, i: int, x: float, y: float, yaw: float) -> dict[str, Any]:
    """Actor ``i`` of ``group`` (``world.traffic`` or ``world.pedestrians``) in the frame of an ego at (x, y, yaw)."""
    ex, ey = world_to_ego(group.pose[i, :2], x, y, yaw)
    speed = group.speed[i] if kind == "vehicle" else group.current_speed()[i]
    entry = {"id": int(group.id[i]), "x_m": round(float(ex), 2), "y_m": round(float(ey), 2),
             "heading_deg": round(math.degrees(wrap_angle(float(group.pose[i, 2]) - yaw)), 1), "speed": round(float(speed), 3)}
    if kind == "vehicle":  # a bicycle (1.8 x 0.7 m) is a few pixels of the cpu BEV
        entry["length_m"], entry["width_m"] = round(float(group.length[i]), 2), round(float(group.width[i]), 2)
        entry["why"] = WHY_NAMES[int(group.why[i])]  # "obstacle": it stands for the ego
    return entry


def _actor(world, actor_id: int) -> dict[str, Any] | None:
    """The actor ``actor_id`` in the ego frame, or None when it is not found."""
    x, y, yaw = (float(v) for v in world.ego[:3])
    for kind, group in (("vehicle", world.traffic), ("pedestrian", world.pedestrians)):
        where = np.flatnonzero(group.id == actor_id)
        if where.size:
            return {"kind": kind, **_describe(kind, group, int(where[0]), x, y, yaw)}
    return None
