"""Compare a teacher's plans with the route plans of ``expert_plan`` on the ticks it drives.

The teacher drives (as ``cat-gym evaluate`` would, seed 0, repetition 0); on every tick
``ExpertPlan.plan`` computes, without acting, the plan the expert's decisions would give
from the same state. Printed: where the teacher's aim waypoint (the controller's, the
4th) lies sideways of the route plan's in left bends, right bends and on straight road,
and, on straight road, how far its plans lead back from beside the lane centre.

    python scripts/shadow_plans.py --checkpoint runs/teacher_v6/best.pt --suite town0205 --routes 0,8,14,20,24,28,32,36
"""

from __future__ import annotations

import argparse
import json
import math

import gymnasium as gym
import numpy as np

import cat_gym  # noqa: F401  (registers the envs)
from cat_gym.benchmark.evaluate import task_seed
from cat_gym.benchmark.suites import get_suite, parse_routes
from cat_gym.world.geometry import wrap_angle
from policies.controller import WaypointController
from policies.expert_plan import ExpertPlan
from policies.teacher_agent import TeacherAgent

AIM = WaypointController().aim_index
BEND_RAD = 0.15
"""A tick is in a bend when the route turns more than this over the next 10 m."""


def drive(agent: TeacherAgent, spec) -> list[tuple]:
    env = gym.make("CatUrban-Teacher-v0", traffic=spec.traffic, **agent.env_settings).unwrapped
    route = spec.build_route()
    obs, _ = env.reset(seed=task_seed(0, spec.index, 0), options={"route": route, "weather": spec.weather, "scenarios": spec.scenarios})
    agent.reset(env)
    shadow = ExpertPlan()
    shadow.reset(env)
    rows = []
    while True:
        plan, _ = shadow.plan(env, obs)
        action = agent.act(env, obs)
        i = env.tracker.index
        turn = wrap_angle(float(route.yaw[min(i + 10, len(route.yaw) - 1)] - route.yaw[i]))
        rows.append((float(env.world.ego[3]), env.tracker.lateral_m, math.degrees(env.tracker.heading_error_rad), turn, int(obs["command"]),
                     float(agent.info["waypoints"][AIM, 1]), float(plan[AIM, 1])))
        obs, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--checkpoint", default=None, help="teacher checkpoint (default: the shipped one)")
    parser.add_argument("--suite", default="town0205")
    parser.add_argument("--routes", default="0,8,14,20,24,28,32,36")
    parser.add_argument("--agent-kwargs", default=None,
                        help='JSON object of TeacherAgent keyword arguments, e.g. \'{"guard": false}\' (the runs recorded before 2026-12-16)')
    args = parser.parse_args()
    kwargs = json.loads(args.agent_kwargs) if args.agent_kwargs else {}
    if not isinstance(kwargs, dict):
        parser.error(f"--agent-kwargs must be a JSON object, got {args.agent_kwargs!r}")
    agent = TeacherAgent(checkpoint=args.checkpoint, **kwargs)
    suite = get_suite(args.suite)
    rows = []
    for index in parse_routes(args.routes):
        rows += drive(agent, suite[index])
        print(f"{suite[index].name}: {len(rows)} ticks so far", flush=True)
    speed, lateral, heading, turn, command, teacher_y, plan_y = (np.array(c) for c in zip(*rows))
    moving = speed > 1.0
    print(f"\naim waypoint (number {AIM + 1}) sideways, metres (left +), ticks at more than 1 m/s:")
    for name, where in (("left bend", turn > BEND_RAD), ("right bend", turn < -BEND_RAD), ("straight", abs(turn) < 0.05)):
        k = moving & where
        print(f"  {name:10s} {k.sum():6d} ticks: lane offset {lateral[k].mean():+.2f}, teacher minus route plan {(teacher_y - plan_y)[k].mean():+.2f}")
    straight = (speed > 3.0) & (abs(turn) < 0.05) & (abs(heading) < 2.0) & (command == 3)
    print("straight road (LANEFOLLOW, heading within 2 degrees, above 3 m/s), by lane offset:")
    for lo, hi in ((-1.0, -0.5), (-0.5, -0.2), (-0.2, 0.2), (0.2, 0.5), (0.5, 1.0)):
        k = straight & (lateral >= lo) & (lateral < hi)
        if k.any():
            print(f"  offset [{lo:+.1f}, {hi:+.1f}) {k.sum():5d} ticks: aim waypoint teacher {teacher_y[k].mean():+.2f}, route plan {plan_y[k].mean():+.2f}")


if __name__ == "__main__":
    main()
