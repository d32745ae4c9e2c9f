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

The entries go to ``trace.jsonl`` in the evaluation folder, one JSON line each, with
the route and repetition. Tracing reads the env and the agent and changes nothing:
the scores are the same with and without it.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from cat_gym.world.geometry import world_to_ego, wrap_angle
from cat_gym.world.vehicles import WHY_NAMES
from policies.controller import plan_speed_mps

TRACE = "trace.jsonl"
TRACED_KINDS = ("pedestrian", "vehicle", "layout", "red_light", "route_deviation", "timeout", "blocked")
"""Every infraction kind but ``outside_lane`` (reported per stretch of road, many times a route)."""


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
    each ``env.step``; it returns the entries of the infractions that step added.
    """

    def __init__(self, seconds: float = 3.0, dt_s: float = 0.1):
        if not seconds > 0:
            raise ValueError(f"seconds={seconds!r} is invalid: expected a number > 0")
        self.history: deque[dict[str, float]] = deque(maxlen=max(1, int(round(seconds / dt_s))))
        self._seen = 0

    def reset(self) -> None:
        self.history.clear()
        self._seen = 0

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
        return entries


def _actor(world, actor_id: int) -> dict[str, Any] | None:
    """The actor ``actor_id`` in the ego frame, or None when it is not found."""
    x, y, yaw = (float(v) for v in world.ego[:3])
    for kind, group in (("vehicle", world.traffic), ("pedestrian", world.pedestrians)):
        where = np.flatnonzero(group.id == actor_id)
        if where.size:
            i = int(where[0])
            ex, ey = world_to_ego(group.pose[i, :2], x, y, yaw)
            speed = group.speed[i] if kind == "vehicle" else group.current_speed()[i]
            entry = {"kind": kind, "id": actor_id, "x_m": round(float(ex), 2), "y_m": round(float(ey), 2),
                     "heading_deg": round(math.degrees(wrap_angle(float(group.pose[i, 2]) - yaw)), 1), "speed": round(float(speed), 3)}
            if kind == "vehicle":  # a bicycle (1.8 x 0.7 m) is a few pixels of the cpu BEV
                entry["length_m"], entry["width_m"] = round(float(group.length[i]), 2), round(float(group.width[i]), 2)
                entry["why"] = WHY_NAMES[int(group.why[i])]  # "obstacle": it stands for the ego
            return entry
    return None
