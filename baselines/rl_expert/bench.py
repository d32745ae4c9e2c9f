"""``cat-gym bench --train rl``: learning throughput of the RL expert's PPO on this machine.

Measured in one run, from a fresh policy (so the envs see the short, crash-ended episodes
of early training, the most resets per step):

* ``samples_per_s``: environment steps per second through ``PPO.learn`` over ``updates``
  rollouts and updates (after one untimed), collection and updates included;
* ``data_fraction``: the share of that wall time spent collecting (envs and the policy's
  forward passes), the rest being PPO's epochs;
* ``model_samples_per_s``: samples per second through PPO's epochs alone (forward,
  backward and Adam over the filled rollout buffer, ``epochs`` passes per sample);
* ``gflop_per_sample``: the policy's forward pass (features, policy and value MLPs);
* ``reference``: the same end-to-end figure of SB3's default ``MultiInputPolicy``
  (NatureCNN) on the ``cpu`` teacher observation (21 x 96 x 96 BEV), 2 ``SubprocVecEnv``
  workers, 512 steps per update, batch 256, 4 epochs: what a new user gets first.
"""

from __future__ import annotations

import time
from typing import Any

from baselines.rl_expert.config import RLTrainConfig


def _policy_gflop(model) -> float:
    import torch
    from stable_baselines3.common.utils import obs_as_tensor
    from torch.utils.flop_counter import FlopCounterMode

    obs = {k: v[:1] for k, v in model._last_obs.items()}
    counter = FlopCounterMode(display=False)
    with torch.no_grad(), counter:
        model.policy(obs_as_tensor(obs, model.device))
    return counter.get_total_flops() / 1e9


def _timed_learn(model, steps_per_update: int, updates: int) -> tuple[float, float]:
    """(wall seconds, seconds in PPO's epochs) of ``updates`` rollouts and updates."""
    spent = {"train": 0.0}
    train = model.train

    def timed_train():
        t0 = time.perf_counter()
        train()
        spent["train"] += time.perf_counter() - t0

    model.train = timed_train
    try:
        t0 = time.perf_counter()
        model.learn(steps_per_update * updates, reset_num_timesteps=False)
        wall = time.perf_counter() - t0
    finally:
        model.train = train
    return wall, spent["train"]


def _reference(updates: int, seed: int) -> dict[str, Any]:
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import SubprocVecEnv, VecMonitor

    def make(rank):
        def fn():
            import cat_gym  # noqa: F401

            return gym.make("CatUrban-Teacher-v0", preset="cpu", terminate_on_infraction=True)
        return fn

    env = VecMonitor(SubprocVecEnv([make(i) for i in range(2)]))
    env.seed(seed)
    try:
        model = PPO("MultiInputPolicy", env, n_steps=256, batch_size=256, n_epochs=4, seed=seed, device="cpu", verbose=0)
        model.learn(512)
        wall, train_s = _timed_learn(model, 512, updates)
        steps = 512 * updates
        return {"policy": "MultiInputPolicy (NatureCNN), 21x96x96 BEV, 2 SubprocVecEnv, 512 steps/update, batch 256, 4 epochs",
                "samples_per_s": round(steps / wall, 1), "data_fraction": round(1.0 - train_s / wall, 3),
                "gflop_per_sample": round(_policy_gflop(model), 5), "parameters": sum(p.numel() for p in model.policy.parameters())}
    finally:
        env.close()


def bench_rl(preset: str = "cpu", updates: int = 8, threads: int | None = None, workers: int | None = None, batch_size: int | None = None,
             reference_updates: int = 2, seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """Measure (see the module docstring) and return the figures."""
    import torch

    from baselines.rl_expert.train import make_vec_env, new_model

    overrides = {k: v for k, v in (("threads", threads), ("workers", workers), ("batch_size", batch_size)) if v is not None}
    cfg = RLTrainConfig(preset=preset, seed=seed, steps=10**9, **overrides).resolved()
    torch.set_num_threads(cfg.threads)
    per_update = cfg.envs * cfg.n_steps
    env = make_vec_env(cfg)
    try:
        model = new_model(cfg, env)
        model.learn(per_update)  # untimed: towns load, buffers fill
        wall, train_s = _timed_learn(model, per_update, updates)
        t0 = time.perf_counter()
        model.train()
        epochs_s = time.perf_counter() - t0
        result: dict[str, Any] = {
            "kind": "rl", "preset": preset, "threads": torch.get_num_threads(), "envs": cfg.envs, "workers": cfg.workers,
            "steps_per_update": per_update, "batch_size": cfg.batch_size, "epochs": cfg.epochs, "updates": updates,
            "samples_per_s": round(per_update * updates / wall, 1), "data_fraction": round(1.0 - train_s / wall, 3),
            "model_samples_per_s": round(per_update * cfg.epochs / epochs_s, 1), "gflop_per_sample": round(_policy_gflop(model), 5),
            "parameters": sum(p.numel() for p in model.policy.parameters()),
        }
    finally:
        env.close()
    if reference_updates:
        result["reference"] = _reference(reference_updates, seed)
        result["speedup"] = round(result["samples_per_s"] / result["reference"]["samples_per_s"], 2)
    if progress:
        ref = result.get("reference")
        print(f"cat-gym bench --train rl ({preset}, {result['threads']} thread(s), {cfg.envs} envs over {cfg.workers} worker(s), "
              f"{per_update} steps/update, batch {cfg.batch_size}, {cfg.epochs} epochs): {result['samples_per_s']:.0f} env steps/s end to end "
              f"(collection {100 * result['data_fraction']:.0f} % of the time), PPO epochs alone {result['model_samples_per_s']:.0f} samples/s, "
              f"{result['gflop_per_sample'] * 1e3:.2f} MFLOP/sample forward"
              + (f"; reference {ref['samples_per_s']:.0f} env steps/s ({result['speedup']:.1f}x)" if ref else ""))
    return result
