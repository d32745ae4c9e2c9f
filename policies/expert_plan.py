"""The expert's decisions driven through the shared waypoint controller.

A diagnostic agent: what a waypoint-predicting agent scores when its plans are as good
as the expert's own, so that the controller's share of a learned agent's loss can be told
from the plans'. Every tick the privileged ``Expert`` decides its target speed and
whether it brakes (its hazard); the plan is 10 points on the dense route, 0.25 s apart,
at the distances a car starting at the ego's speed covers when it speeds up (or slows
down) towards that target; ``WaypointController`` turns them into the action, with the
expert's brake as the controller's ``brake``. The route points lie on the lane centre,
so the plan leads back to it from wherever the ego is.
"""

from __future__ import annotations

import numpy as np

from cat_gym.world.geometry import world_to_ego
from cat_gym.world.routes import ROUTE_STEP_M
from policies.controller import NUM_WAYPOINTS, WAYPOINT_SPACING_S, WaypointController
from policies.expert import Expert, _route_pose

ACCEL_MPS2 = 2.0
DECEL_MPS2 = 4.0


def plan_distances_m(speed_mps: float, target_mps: float, n: int = NUM_WAYPOINTS, step_s: float = WAYPOINT_SPACING_S,
                     accel_mps2: float = ACCEL_MPS2, decel_mps2: float = DECEL_MPS2) -> np.ndarray:
    """Distances (n,) travelled after each step by a car going from ``speed_mps`` towards
    ``target_mps`` at a constant acceleration (``accel_mps2`` up, ``decel_mps2`` down)."""
    out = np.empty(n)
    v, s = float(speed_mps), 0.0
    for k in range(n):
        rate = accel_mps2 if target_mps > v else -decel_mps2
        v_next = min(v + rate * step_s, target_mps) if rate > 0 else max(v + rate * step_s, target_mps)
        s += 0.5 * (v + v_next) * step_s
        v = v_next
        out[k] = s
    return out


class ExpertPlan:
    """``act(env) -> [steer, acceleration]``: the expert's target speed and brake as route waypoints."""

    name = "expert_plan"
    observation = "none"

    def __init__(self, controller: dict | None = None):
        self.expert = Expert()
        self.controller = WaypointController(**(controller or {}))
        self.info: dict = {}
        self.expert_action: np.ndarray | None = None

    def reset(self, env=None) -> None:
        self.expert.reset(env)
        self.controller.reset()
        self.info = {}

    def plan(self, env, obs=None) -> tuple[np.ndarray, bool]:
        """(waypoints (10, 2) in the ego frame, brake) of the expert's decision this tick
        (advances the expert's own state: call once per tick). The expert's own action for
        the tick is left in ``expert_action``."""
        u = env.unwrapped
        self.expert_action = self.expert.act(env, obs)
        target = float(self.expert.info["target_speed"])
        brake = target <= 0.0 and self.expert.info["hazard"] != "none"
        x, y, yaw, speed = (float(v) for v in u.world.ego[:4])
        route, index = u.route, u.tracker.index
        world = np.array([_route_pose(route.points, route.yaw, index, s / ROUTE_STEP_M)[:2] for s in plan_distances_m(speed, max(target, 0.0))])
        self.info = {"target_speed": target, "brake": float(brake)}
        return world_to_ego(world, x, y, yaw), brake

    def act(self, env, obs=None) -> np.ndarray:
        waypoints, brake = self.plan(env, obs)
        return self.controller.control(waypoints, float(env.unwrapped.world.ego[3]), brake=brake)
