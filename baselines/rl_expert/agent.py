"""``rl_expert``: the PPO policy driving from the teacher observation.

It reads the BEV at its preset's size and channels (``env_settings``, from the SB3 zip),
builds the state vector from the observed speed and its own previous action, and drives
the mode of its Beta distribution (the deterministic action). Of the shared driving
rules (DESIGN section 5) it has the one that applies to an agent that outputs controls
rather than waypoints: the speed cap of 35 km/h (no throttle above it). Nothing else
reads privileged state beyond the BEV that is its observation.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from baselines.rl_expert.env import state_vector

SHIPPED_CHECKPOINT = Path(__file__).resolve().parents[2] / "policies" / "checkpoints" / "rl_expert_cpu.zip"
MAX_SPEED_MPS = 35.0 / 3.6


def load_rl_expert(path: str | os.PathLike):
    """The PPO model of a ``cat-gym train rl`` zip (``PPO.load``) and its ``cat_gym`` metadata
    (``preset``, ``env_settings``, ``config``); ValueError for a zip that is not one."""
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no RL expert checkpoint at {path}")
    try:
        model = PPO.load(str(path), device="cpu")
    except Exception as error:  # SB3 raises several kinds for a zip that is not its own
        raise ValueError(f"{path} is not an SB3 PPO zip ({type(error).__name__}: {error})") from error
    meta = getattr(model, "cat_gym", None)
    if not isinstance(meta, dict) or "env_settings" not in meta:
        raise ValueError(f"{path} is a PPO zip but not one of `cat-gym train rl` (no cat_gym metadata)")
    return model, meta


class RLExpertAgent:
    """The RL expert of a ``cat-gym train rl`` run (``checkpoint``: its best.zip or last.zip;
    default the shipped one)."""

    name = "rl_expert"
    observation = "teacher"

    def __init__(self, checkpoint: str | os.PathLike | None = None, threads: int = 1, deterministic: bool = True, model=None):
        from cat_gym.training.common import set_threads

        set_threads(threads)
        if model is not None:  # an in-memory model of a run under way (its validation)
            self.checkpoint = None
            self.model, self.meta = model, model.cat_gym
        else:
            path = Path(checkpoint) if checkpoint is not None else SHIPPED_CHECKPOINT
            if checkpoint is None and not path.is_file():
                raise FileNotFoundError(f"the shipped RL expert {path} is not there yet: train one with `cat-gym train rl --out runs/rl_expert` "
                                        "and pass --checkpoint runs/rl_expert/best.zip")
            self.checkpoint = str(path)
            self.model, self.meta = load_rl_expert(path)
        self.env_settings: dict[str, Any] = dict(self.meta["env_settings"])
        self.deterministic = bool(deterministic)
        self.previous = (0.0, 0.0)
        self.info: dict[str, Any] = {}

    def reset(self, env) -> None:
        self.previous = (0.0, 0.0)
        self.info = {}

    def act(self, env, obs: Mapping[str, Any] | None = None) -> np.ndarray:
        if obs is None or "bev" not in obs:
            raise ValueError("the RL expert needs the teacher observation (bev, speed) of CatUrban-Teacher-v0")
        expected = self.model.observation_space["bev"].shape
        if tuple(obs["bev"].shape) != tuple(expected):
            raise ValueError(f"BEV of shape {tuple(obs['bev'].shape)} given; this RL expert reads {tuple(expected)} "
                             f"(env settings {self.env_settings})")
        speed = float(obs["speed"][0])
        action, _ = self.model.predict({"bev": obs["bev"][None], "state": state_vector(speed, self.previous)[None]},
                                       deterministic=self.deterministic)
        steer, accel = (float(v) for v in np.clip(action[0], -1.0, 1.0))
        self.previous = (steer, accel)
        if speed > MAX_SPEED_MPS:
            accel = min(accel, 0.0)
        return np.array([steer, accel], dtype=np.float32)
