"""``GroupedSubprocVecEnv``: SB3's vectorised env with several envs per worker process.

SB3's ``SubprocVecEnv`` runs one process per env. On two cores the RL expert wants 16
envs (the policy's forward pass costs about the same at batch 16 as at batch 4), and 16
processes spend their time switching; one process (``DummyVecEnv``) leaves a core idle
while the envs step. Here ``workers`` processes each step their share of the envs in
turn and answer with the stacked results, with SB3's semantics: an env that ends is
reset at once, its last observation in ``info["terminal_observation"]`` and
``info["TimeLimit.truncated"]`` set when a time limit ended it. A worker also ends when
its parent dies (``cat_gym.processes.exit_with_parent``).
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnv


def _stack(observations: list[dict]) -> dict[str, np.ndarray]:
    return {key: np.stack([o[key] for o in observations]) for key in observations[0]}


def _worker(remote, parent_remote, fns: CloudpickleWrapper) -> None:
    from cat_gym.processes import exit_with_parent

    exit_with_parent()
    parent_remote.close()
    envs = [fn() for fn in fns.var]
    try:
        while True:
            try:
                cmd, data = remote.recv()
            except EOFError:
                break
            if cmd == "step":
                observations, rewards, dones, infos = [], [], [], []
                for env, action in zip(envs, data):
                    obs, reward, terminated, truncated, info = env.step(action)
                    done = terminated or truncated
                    info["TimeLimit.truncated"] = truncated and not terminated
                    if done:
                        info["terminal_observation"] = obs
                        obs, reset_info = env.reset()
                        info["reset_info"] = reset_info
                    observations.append(obs)
                    rewards.append(reward)
                    dones.append(done)
                    infos.append(info)
                remote.send((_stack(observations), np.array(rewards, dtype=np.float32), np.array(dones, dtype=bool), infos))
            elif cmd == "reset":
                seeds, options = data
                results = [env.reset(seed=seed, options=option) for env, seed, option in zip(envs, seeds, options)]
                remote.send((_stack([r[0] for r in results]), [r[1] for r in results]))
            elif cmd == "spaces":
                remote.send((envs[0].observation_space, envs[0].action_space))
            elif cmd == "get_attr":
                remote.send([envs[i].get_wrapper_attr(data[1]) for i in data[0]])
            elif cmd == "set_attr":
                for i in data[0]:
                    envs[i].set_wrapper_attr(data[1], data[2])
                remote.send(None)
            elif cmd == "env_method":
                indices, name, args, kwargs = data
                remote.send([envs[i].get_wrapper_attr(name)(*args, **kwargs) for i in indices])
            elif cmd == "is_wrapped":
                from stable_baselines3.common.env_util import is_wrapped

                remote.send([is_wrapped(envs[i], data[1]) for i in data[0]])
            elif cmd == "close":
                break
            else:
                raise ValueError(f"unknown command {cmd!r}")
    finally:
        for env in envs:
            env.close()
        remote.close()


class GroupedSubprocVecEnv(VecEnv):
    """``len(env_fns)`` envs over ``workers`` processes (env ``i`` lives in worker ``i % workers``'s
    share, the shares contiguous: worker 0 has envs 0..k-1)."""

    def __init__(self, env_fns: Sequence[Callable[[], gym.Env]], workers: int = 2, start_method: str | None = None):
        if not env_fns:
            raise ValueError("env_fns must not be empty")
        workers = max(1, min(int(workers), len(env_fns)))
        bounds = np.linspace(0, len(env_fns), workers + 1).round().astype(int)
        self.shares = [list(range(bounds[w], bounds[w + 1])) for w in range(workers)]
        ctx = multiprocessing.get_context(start_method or "spawn")
        self.remotes, self.processes = [], []
        for share in self.shares:
            remote, work_remote = ctx.Pipe()
            process = ctx.Process(target=_worker, args=(work_remote, remote, CloudpickleWrapper([env_fns[i] for i in share])), daemon=True)
            process.start()
            work_remote.close()
            self.remotes.append(remote)
            self.processes.append(process)
        self.remotes[0].send(("spaces", None))
        observation_space, action_space = self.remotes[0].recv()
        super().__init__(len(env_fns), observation_space, action_space)
        self.closed = False

    def _split(self, values) -> list:
        return [[values[i] for i in share] for share in self.shares]

    def reset(self):
        for remote, seeds, options in zip(self.remotes, self._split(self._seeds), self._split(self._options)):
            remote.send(("reset", (seeds, options)))
        results = [remote.recv() for remote in self.remotes]
        self.reset_infos = [info for _, infos in results for info in infos]
        self._reset_seeds()
        self._reset_options()
        return _stack_groups([obs for obs, _ in results])

    def step_async(self, actions: np.ndarray) -> None:
        for remote, share in zip(self.remotes, self.shares):
            remote.send(("step", actions[share[0]: share[-1] + 1]))

    def step_wait(self):
        results = [remote.recv() for remote in self.remotes]
        obs = _stack_groups([r[0] for r in results])
        return obs, np.concatenate([r[1] for r in results]), np.concatenate([r[2] for r in results]), [i for r in results for i in r[3]]

    def _by_worker(self, indices) -> list[tuple[Any, list[int]]]:
        wanted = list(self._get_indices(indices))
        out = []
        for remote, share in zip(self.remotes, self.shares):
            local = [share.index(i) for i in wanted if i in share]
            if local:
                out.append((remote, local))
        return out

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("get_attr", (local, attr_name)))
        return [value for remote, _ in targets for value in remote.recv()]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("set_attr", (local, attr_name, value)))
        for remote, _ in targets:
            remote.recv()

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("env_method", (local, method_name, method_args, method_kwargs)))
        return [value for remote, _ in targets for value in remote.recv()]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        targets = self._by_worker(indices)
        for remote, local in targets:
            remote.send(("is_wrapped", (local, wrapper_class)))
        return [value for remote, _ in targets for value in remote.recv()]

    def close(self) -> None:
        if self.closed:
            return
        for remote in self.remotes:
            try:
                remote.send(("close", None))
            except (BrokenPipeError, EOFError):
                pass
        for process in self.processes:
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
        self.closed = True


def _stack_groups(groups: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {key: np.concatenate([g[key] for g in groups]) for key in groups[0]}
