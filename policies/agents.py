"""The one interface every benchmark agent implements, and loading agents by name.

An agent has ``name``, ``observation`` (which env observation it needs: ``none``
for privileged agents that read ``env.unwrapped`` themselves, ``teacher``,
``student`` or ``both``), ``reset(env)`` at the start of each route and
``act(env, obs) -> [steer, acceleration]`` every tick. Learned agents add
themselves to ``AGENTS`` (``name -> "module:factory"``); the factory takes the
keyword arguments of ``load_agent`` (``checkpoint`` for trained ones).
"""

from __future__ import annotations

import importlib
from typing import Any, Protocol

import numpy as np

OBSERVATIONS = ("none", "teacher", "student", "both")


class Agent(Protocol):
    name: str
    observation: str

    def reset(self, env) -> None: ...

    def act(self, env, obs: Any = None) -> np.ndarray: ...


AGENTS: dict[str, str] = {
    "expert": "policies.expert:Expert",
    "expert_plan": "policies.expert_plan:ExpertPlan",
    "route_follower": "policies.route_follower:RouteFollower",
    "corner_cutter": "policies.route_follower:corner_cutter",
    "lane_keeper": "policies.route_follower:LaneKeeper",
    "teacher": "policies.teacher_agent:TeacherAgent",
    "teacher_rules": "policies.teacher_agent:TeacherRulesAgent",
    "cat": "policies.student.agent:StudentAgent",
    "rl_expert": "baselines.rl_expert.agent:RLExpertAgent",
    "lbc": "baselines.lbc.agent:LbcAgent",
    "bc": "baselines.bc.agent:BcAgent",
    "tcp": "baselines.tcp.agent:TcpAgent",
}
"""Agents by name; ``expert_plan`` the expert's decisions turned into route waypoints and
driven through the shared ``WaypointController`` (what a waypoint agent with the expert's
plans scores); ``route_follower`` is the naive constant-speed lane follower,
``corner_cutter`` a sloppier one that also leaves its lanes in turns, ``lane_keeper`` one
that follows its lane instead of the route (and so deviates from it), ``teacher``
the trained privileged teacher's model alone (``checkpoint``: its ``best.pt``; default the
shipped one), ``teacher_rules`` the same model inside rules that read its BEV (a separate row), ``cat`` the CaT student
(``checkpoint``: its ``best.pt``, one per ablation row; default the shipped one), ``rl_expert`` the Roach-like
PPO policy of ``cat-gym train rl`` (``checkpoint``: its zip; default the shipped one), ``lbc`` the LBC-like
student of ``cat-gym train lbc`` and ``bc`` the behaviour-cloning camera model of ``cat-gym train bc``
(``checkpoint``: the run's ``best.pt``), ``tcp`` the TCP-like model of ``cat-gym train tcp`` (its ``best.pt``)."""


def load_agent(name: str, **kwargs) -> Agent:
    """An agent by name of ``AGENTS`` or as ``"module:factory"`` (ValueError lists the names);
    ``kwargs`` go to its factory."""
    if name in AGENTS:
        module, factory = AGENTS[name].split(":")
    elif ":" in name:
        module, factory = name.split(":", 1)
    else:
        raise ValueError(f"unknown agent {name!r}; valid agents: {', '.join(sorted(AGENTS))} (or module:factory)")
    agent = getattr(importlib.import_module(module), factory)(**kwargs)
    if getattr(agent, "observation", None) not in OBSERVATIONS:
        raise ValueError(f"agent {name!r} declares observation {getattr(agent, 'observation', None)!r}; expected one of {OBSERVATIONS}")
    return agent


def make_agent(name: str, checkpoint: str | None = None, kwargs: dict | None = None) -> Agent:
    """``load_agent(name, **kwargs)``, with ``checkpoint`` added to the keyword arguments when given."""
    kw = dict(kwargs or {})
    if checkpoint is not None:
        kw["checkpoint"] = checkpoint
    return load_agent(name, **kw)
