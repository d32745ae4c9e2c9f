"""The RL expert's training env: ``CatUrban-Teacher-v0`` with Roach's endings, its
observation for the network, and training routes that leave the validation ones out.

* ``RoachObservation``: ``{"bev", "state"}``, the state vector being the speed (divided
  by ``SPEED_SCALE_MPS``) and the previous action (steer, acceleration), as the agent
  builds it when it drives (``state_vector``).
* ``RoachEndings``: besides the env's own endings (with ``terminate_on_infraction``:
  collisions and red lights), an episode ends when the ego is more than
  ``max_lateral_m`` from the route (Roach: 3.5 m) or has stood still (under 0.1 m/s)
  for ``blocked_s`` (Roach: 90 s); such an ending costs Roach's terminal -1.
* ``TrainingRoutes``: each reset drives a training route of a town drawn uniformly,
  its index drawn from ``0..VAL_ROUTE_START - 1``; the indices from ``VAL_ROUTE_START``
  on are the held-out validation routes (``val_positions``: their ``train``-suite
  positions).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from baselines.rl_expert.config import SPEED_SCALE_MPS, env_settings
from cat_gym.world.state import DT_S
from cat_gym.world.towns import TOWN_NAMES

TRAINING_ROUTES_PER_TOWN = 400
VAL_ROUTE_START = 390
"""Training routes ``VAL_ROUTE_START..399`` of every town are never driven in training."""
BLOCKED_SPEED_MPS = 0.1


def state_vector(speed_mps: float, previous_action) -> np.ndarray:
    """The network's state input: [speed / SPEED_SCALE_MPS, previous steer, previous acceleration]."""
    return np.array([float(speed_mps) / SPEED_SCALE_MPS, float(previous_action[0]), float(previous_action[1])], dtype=np.float32)


def val_positions(per_town: int) -> list[int]:
    """``train``-suite positions of the first ``per_town`` held-out routes of each town."""
    if not 1 <= per_town <= TRAINING_ROUTES_PER_TOWN - VAL_ROUTE_START:
        raise ValueError(f"per_town must be in 1..{TRAINING_ROUTES_PER_TOWN - VAL_ROUTE_START}, got {per_town!r}")
    return [t * TRAINING_ROUTES_PER_TOWN + VAL_ROUTE_START + i for t in range(len(TOWN_NAMES)) for i in range(per_town)]


class RoachObservation(gym.Wrapper):
    """Observation ``{"bev": uint8 (C, H, W), "state": float32 (3,)}`` (see ``state_vector``)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.observation_space = spaces.Dict({"bev": env.observation_space["bev"],
                                              "state": spaces.Box(-np.inf, np.inf, shape=(3,), dtype=np.float32)})
        self._previous = (0.0, 0.0)

    def _convert(self, obs: dict) -> dict:
        return {"bev": obs["bev"], "state": state_vector(obs["speed"][0], self._previous)}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._previous = (0.0, 0.0)
        return self._convert(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        self._previous = (float(a[0]), float(a[1]))
        return self._convert(obs), reward, terminated, truncated, info


class RoachEndings(gym.Wrapper):
    """End episodes off the route by more than ``max_lateral_m`` or still for ``blocked_s``;
    ``info["rl_ending"]`` names the ending (``lateral``, ``blocked``, or the env's: ``collision``
    for any counted collision or red light with ``terminate_on_infraction``, its status else)."""

    def __init__(self, env: gym.Env, max_lateral_m: float = 3.5, blocked_s: float = 90.0):
        super().__init__(env)
        if not max_lateral_m > 0 or not blocked_s > 0:
            raise ValueError(f"max_lateral_m and blocked_s must be > 0, got {max_lateral_m!r}, {blocked_s!r}")
        self.max_lateral_m, self.blocked_ticks = float(max_lateral_m), int(round(blocked_s / DT_S))
        self._still = 0

    def reset(self, **kwargs):
        self._still = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        base = self.env.unwrapped
        self._still = self._still + 1 if float(base.world.ego[3]) < BLOCKED_SPEED_MPS else 0
        if terminated:
            status = info.get("score", {}).get("status")
            info["rl_ending"] = "collision" if status == "failed" and base.scorer.status is None else (status or "ended")
        elif abs(float(base.tracker.lateral_m)) > self.max_lateral_m or self._still >= self.blocked_ticks:
            info["rl_ending"] = "lateral" if self._still < self.blocked_ticks else "blocked"
            info["score"] = base.score_record("failed")
            base._needs_reset = True
            reward -= 1.0
            terminated = True
        return obs, reward, terminated, truncated, info


class TrainingRoutes(gym.Wrapper):
    """Each reset drives training route ``i < VAL_ROUTE_START`` of a town, both drawn uniformly
    from this wrapper's generator (seeded by ``seed``)."""

    def __init__(self, env: gym.Env, seed: int, towns: tuple[str, ...] = TOWN_NAMES):
        super().__init__(env)
        unknown = sorted(set(towns) - set(TOWN_NAMES))
        if unknown or not towns:
            raise ValueError(f"towns must be some of {', '.join(TOWN_NAMES)}, got {towns!r}")
        self.towns = tuple(towns)
        self.rng = np.random.default_rng(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        options.setdefault("town", self.towns[int(self.rng.integers(len(self.towns)))])
        options.setdefault("route", int(self.rng.integers(VAL_ROUTE_START)))
        return self.env.reset(seed=seed, options=options)


def make_rl_env(preset: str = "cpu", traffic: str = "regular", seed: int = 0, max_lateral_m: float = 3.5, blocked_s: float = 90.0,
                towns: tuple[str, ...] = TOWN_NAMES) -> gym.Env:
    """One training env: ``CatUrban-Teacher-v0`` at the preset's BEV with RL endings, Roach's
    endings, the training routes and the network's observation."""
    import cat_gym  # noqa: F401  (registers the ids)

    env = gym.make("CatUrban-Teacher-v0", traffic=traffic, terminate_on_infraction=True, **env_settings(preset))
    env = TrainingRoutes(env, seed, towns)
    env = RoachEndings(env, max_lateral_m, blocked_s)
    return RoachObservation(env)
