"""The one place where cat-gym's environments are registered."""

from __future__ import annotations

import gymnasium as gym

MAX_EPISODE_STEPS = 20_000
"""A safety cap (2,000 s); routes end earlier by their own timeout rule."""

ENVIRONMENTS = {
    "CatUrban-Teacher-v0": "cat_gym.envs.teacher:CatUrbanTeacherEnv",
    "CatUrban-Student-v0": "cat_gym.envs.student:CatUrbanStudentEnv",
    "CatUrban-Both-v0": "cat_gym.envs.student:CatUrbanBothEnv",
}
MULTI_AGENT_ENVIRONMENTS = {"CatUrbanMulti-v0": "cat_gym.envs.multi:CatUrbanMultiEnv"}
"""PettingZoo ids (``pettingzoo.make("parallel", "CatUrbanMulti-v0", **settings)``)."""


def register_envs() -> None:
    """Register the gymnasium and PettingZoo ids (idempotent; entry points load lazily)."""
    for env_id, entry_point in ENVIRONMENTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=MAX_EPISODE_STEPS, kwargs={})
    import pettingzoo

    for env_id, entry_point in MULTI_AGENT_ENVIRONMENTS.items():
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, entry_point=entry_point, kwargs={})
    _preload_in_forkserver()


def make_env(env_id: str, **settings):
    """The env of any cat-gym id with keyword settings: ``gym.make`` (without its env checker)
    for the gymnasium ids, the PettingZoo ``ParallelEnv`` for the multi-agent ones."""
    import importlib

    register_envs()
    if env_id in MULTI_AGENT_ENVIRONMENTS:
        module, cls = MULTI_AGENT_ENVIRONMENTS[env_id].split(":")
        return getattr(importlib.import_module(module), cls)(**settings)
    return gym.make(env_id, disable_env_checker=True, **settings)


def _preload_in_forkserver() -> None:
    """Make worker processes started by a forkserver (SB3's ``SubprocVecEnv`` default on
    Linux) import cat_gym, so plain ids like ``"CatUrban-Student-v0"`` resolve there.

    Only possible before the forkserver starts; spawn-started workers import the
    main script instead (which registers the ids if it imports cat_gym)."""
    try:
        from multiprocessing import forkserver

        server = forkserver._forkserver  # noqa: SLF001 - no public getter for the preload list
        preload = list(getattr(server, "_preload_modules", ["__main__"]))
        if "cat_gym" not in preload and getattr(server, "_forkserver_pid", None) is None:
            forkserver.set_forkserver_preload(preload + ["cat_gym"])
    except (ImportError, AttributeError):  # pragma: no cover - platforms without forkserver
        pass
