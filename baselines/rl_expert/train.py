"""``cat-gym train rl``: SB3 PPO of the Roach-like RL expert on ``CatUrban-Teacher-v0``.

* Envs: ``cfg.envs`` envs over ``cfg.workers`` processes (``GroupedSubprocVecEnv``), each a
  ``make_rl_env`` of the preset with the traffic levels of ``cfg.traffic`` in turn, its own
  route generator and seed.
* Policy: ``BetaPolicy`` with the ``RoachCNN`` features extractor of the preset; with
  ``exploration_coef`` > 0 the algorithm is ``exploration.RoachPPO`` (Roach's exploration term).
* Run folder ``cfg.out``: ``last.zip`` (written atomically at least every minute and at
  every validation), ``best.zip`` (the best validation DS so far), ``curve.json`` and
  ``curve.png`` (DS, RC and IS of each validation against environment steps),
  ``val/STEPS/`` (each validation's ``cat-gym evaluate`` results), ``tensorboard/``
  (SB3's ``rollout/``, ``train/`` and ``time/`` scalars, ``rollout/ended_ENDING``: the share of
  a rollout's episodes that ended so, ``val/ds``, ``val/rc``, ``val/is``, ``perf/steps_per_s``), ``run.json`` (the config) and ``summary.json``.
* Resume: rerunning the same command continues from ``last.zip`` (PPO's step count, weights
  and optimiser; the rollout in progress is collected again), to ``cfg.steps`` in total.
* Init: a new run with ``cfg.init`` starts from that zip's weights and step count (Adam
  afresh); its settings must be the zip's but for ``INIT_TUNABLE`` (the update's step
  sizes), and its curve starts with a validation of the zip's weights when their step
  count falls on ``cfg.val_every``.
* Validation: every ``cfg.val_every`` steps ``cat-gym evaluate --agent rl_expert`` drives the
  held-out train routes (``val_positions``) with the leaderboard's rules (no RL endings).
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from baselines.rl_expert.config import RLTrainConfig, env_settings
from cat_gym.files import atomic_path, atomic_write_json

__all__ = ["RLTrainConfig", "train_rl"]

SAVE_EVERY_S = 60.0
KIND = "rl"


def _env_fn(preset: str, traffic: str, seed: int, max_lateral_m: float, blocked_s: float):
    def make():
        from baselines.rl_expert.env import make_rl_env

        return make_rl_env(preset, traffic, seed, max_lateral_m, blocked_s)

    return make


def make_vec_env(cfg: RLTrainConfig):
    """The training envs of a resolved config over ``cfg.workers`` processes (0: in this process), monitored."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from baselines.rl_expert.vec_env import GroupedSubprocVecEnv

    levels = cfg.traffic_levels()
    fns = [_env_fn(cfg.preset, levels[i % len(levels)], cfg.seed * 1000 + i, cfg.max_lateral_m, cfg.blocked_s) for i in range(cfg.envs)]
    vec = GroupedSubprocVecEnv(fns, cfg.workers) if cfg.workers > 0 else DummyVecEnv(fns)
    vec.seed(cfg.seed)
    return VecMonitor(vec)


def ppo_kwargs(cfg: RLTrainConfig) -> dict[str, Any]:
    """``PPO`` keyword arguments of a resolved config (policy and env aside)."""
    from baselines.rl_expert.model import policy_kwargs

    return {"learning_rate": cfg.lr, "n_steps": cfg.n_steps, "batch_size": cfg.batch_size, "n_epochs": cfg.epochs, "gamma": cfg.gamma,
            "gae_lambda": cfg.gae_lambda, "clip_range": cfg.clip_range, "ent_coef": cfg.ent_coef, "vf_coef": cfg.vf_coef,
            "max_grad_norm": cfg.max_grad_norm, "target_kl": cfg.target_kl, "policy_kwargs": policy_kwargs(cfg.preset, cfg.beta_offset),
            "seed": cfg.seed, "device": "cpu"}


def new_model(cfg: RLTrainConfig, env, tensorboard_log: str | None = None):
    """A fresh PPO with the Beta policy of a resolved config, carrying its ``cat_gym`` metadata."""
    from baselines.rl_expert.distribution import BetaPolicy

    kwargs = ppo_kwargs(cfg)
    if cfg.exploration_coef > 0:
        from baselines.rl_expert.exploration import RoachPPO

        model = RoachPPO(BetaPolicy, env, tensorboard_log=tensorboard_log, verbose=0, exploration_coef=cfg.exploration_coef, **kwargs)
    else:
        from stable_baselines3 import PPO

        model = PPO(BetaPolicy, env, tensorboard_log=tensorboard_log, verbose=0, **kwargs)
    model.cat_gym = {"kind": KIND, "preset": cfg.preset, "env_settings": env_settings(cfg.preset), "config": asdict(cfg)}
    return model


def atomic_save(model, path: Path, exclude: list[str] | None = None) -> None:
    """``model.save`` to ``path`` through a temporary file (a crash leaves the old file whole)."""
    with atomic_path(path, ".zip") as tmp:  # SB3 adds .zip to a name without it
        model.save(str(tmp), exclude=exclude)


def validate(cfg: RLTrainConfig, checkpoint: Path, out: Path) -> dict:
    """``cat-gym evaluate --agent rl_expert`` of ``checkpoint`` on the held-out train routes
    (resumable in ``out``); returns the suite summary with ``steps`` and ``wall_s``."""
    import torch

    from cat_gym.benchmark.evaluate import EvalConfig, evaluate

    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    try:
        results = evaluate(EvalConfig(agent="rl_expert", suite="train", routes=_positions(cfg), checkpoint=str(checkpoint),
                                      out=str(out), workers=1, seed=cfg.seed), progress=False)
    finally:
        torch.set_num_threads(threads)
    s = results["summary"]
    return {"ds": s["ds_mean"], "ds_std": s["ds_std"], "rc": s["rc_mean"], "is": s["is_mean"], "routes": len(results["routes"]),
            "wall_s": round(time.perf_counter() - t0, 1)}


def plot_curve(curve: list[dict], path: Path, selection: list[dict] | None = None) -> None:
    """DS, RC and IS of the validations against environment steps, as a PNG; with ``selection``
    (``{"steps", "ds"}`` per checkpoint evaluated on ``town0205``, as ``results/rl_expert/curve.json``
    holds them) their DS too."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    steps = [c["steps"] / 1e6 for c in curve]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(steps, [c["ds"] for c in curve], "o-", label="DS")
    ax.plot(steps, [c["rc"] for c in curve], "s--", label="RC", alpha=0.6)
    ax.plot(steps, [100 * c["is"] for c in curve], "^:", label="IS x 100", alpha=0.6)
    if selection:
        ax.plot([c["steps"] / 1e6 for c in selection], [c["ds"] for c in selection], "D-", color="black", label="DS on town0205")
    ax.set_xlabel("environment steps (millions)")
    ax.set_ylabel("held-out train routes" + (" / town0205" if selection else ""))
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    ax.set_title("rl_expert learning curve")
    fig.tight_layout()
    with atomic_path(path, ".png") as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def _callback(cfg: RLTrainConfig, out: Path, curve: list[dict], progress: bool):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class RunCallback(BaseCallback):
        """Progress, periodic ``last.zip``, validations with ``best.zip`` and the curve."""

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=cfg.steps, initial=self.model.num_timesteps, desc="rl_expert PPO", unit="step", disable=not progress,
                            smoothing=0.05)
            self.saved_at = time.perf_counter()
            self.t0, self.steps0 = time.perf_counter(), self.model.num_timesteps
            done = {c["steps"] for c in curve}
            self.next_val = (self.model.num_timesteps // cfg.val_every + 1) * cfg.val_every
            if self.model.num_timesteps and self.model.num_timesteps % cfg.val_every == 0 and self.model.num_timesteps not in done:
                self.next_val = self.model.num_timesteps  # a validation interrupted before it was recorded

        def _on_step(self) -> bool:
            self.bar.update(self.model.num_timesteps - self.bar.n)
            for info, done in zip(self.locals.get("infos", ()), self.locals.get("dones", ())):
                if done:
                    ending = info.get("rl_ending", "truncated")
                    self.endings[ending] = self.endings.get(ending, 0) + 1
            if self.model.num_timesteps >= self.next_val:
                self.run_validation()
            return True

        def _on_rollout_start(self) -> None:
            self.endings: dict[str, int] = {}

        def _on_rollout_end(self) -> None:
            total = sum(self.endings.values())
            for ending, count in self.endings.items():  # how this rollout's episodes ended
                self.logger.record(f"rollout/ended_{ending}", count / total)
            elapsed = time.perf_counter() - self.t0
            if elapsed > 0:
                self.logger.record("perf/steps_per_s", (self.model.num_timesteps - self.steps0) / elapsed)
            if time.perf_counter() - self.saved_at > SAVE_EVERY_S:
                atomic_save(self.model, out / "last.zip")
                self.saved_at = time.perf_counter()
            buffer = self.model.ep_info_buffer
            if buffer:
                self.bar.set_postfix_str(f"ep reward {sum(e['r'] for e in buffer) / len(buffer):.1f}"
                                         + (f" val DS {curve[-1]['ds']:.1f}" if curve else ""))

        def run_validation(self) -> None:
            steps = int(self.model.num_timesteps)
            self.next_val = (steps // cfg.val_every + 1) * cfg.val_every
            atomic_save(self.model, out / "last.zip")
            self.saved_at = time.perf_counter()
            folder = out / "val" / f"{steps:09d}"
            folder.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(out / "last.zip", folder / "model.zip")
            entry = {"steps": steps, **validate(cfg, folder / "model.zip", folder)}
            best = max((c["ds"] for c in curve), default=-1.0)
            curve.append(entry)
            atomic_write_json(out / "curve.json", {"command": train_command(cfg), "val_positions": _positions(cfg), "curve": curve})
            plot_curve(curve, out / "curve.png")
            if entry["ds"] > best:
                with atomic_path(out / "best.zip") as tmp:
                    shutil.copyfile(folder / "model.zip", tmp)
            for key in ("ds", "rc", "is"):
                self.logger.record(f"val/{key}", entry[key])
            self.logger.dump(steps)
            self.bar.write(f"validation at {steps:,} steps: DS {entry['ds']:.1f} RC {entry['rc']:.1f} IS {entry['is']:.2f} "
                           f"({entry['wall_s']:.0f} s)")

        def _on_training_end(self) -> None:
            self.bar.close()

    return RunCallback()


def _positions(cfg: RLTrainConfig) -> list[int]:
    from baselines.rl_expert.env import val_positions

    return val_positions(cfg.val_routes_per_town)


def check_init(cfg: RLTrainConfig) -> None:
    """Raise ValueError unless ``cfg.init`` is a ``cat-gym train rl`` zip trained with ``cfg``'s settings (run-only
    fields and ``INIT_TUNABLE`` aside): a run continues a network, its envs and its returns, it does not change them."""
    from baselines.rl_expert.agent import load_rl_expert

    model, meta = load_rl_expert(cfg.init)
    if model.num_timesteps >= cfg.steps:
        raise ValueError(f"--init {cfg.init} has trained {model.num_timesteps:,} steps already: give --steps above that")
    known = {f.name for f in fields(RLTrainConfig)}
    previous = RLTrainConfig(**{k: v for k, v in meta.get("config", {}).items() if k in known}).resolved()
    ours, theirs = cfg.identity(), previous.identity()
    differ = sorted(k for k in ours if k not in RLTrainConfig.INIT_TUNABLE and json.dumps(ours[k]) != json.dumps(theirs[k]))
    if differ:
        raise ValueError(f"--init {cfg.init} was trained with other settings: "
                         + ", ".join(f"{k} {theirs[k]!r} (here {ours[k]!r})" for k in differ))


_PPO_NAMES = {"lr": "learning_rate", "epochs": "n_epochs"}
"""``ppo_kwargs`` names of the ``INIT_TUNABLE`` fields that PPO calls otherwise."""


def step_size_kwargs(cfg: RLTrainConfig) -> dict[str, Any]:
    """The ``ppo_kwargs`` of a resolved config's ``INIT_TUNABLE`` fields: given to ``PPO.load``, which sets them
    before it builds its schedules and optimiser (SB3 keeps the zip's otherwise)."""
    kwargs = ppo_kwargs(cfg)
    return {name: kwargs[name] for name in (_PPO_NAMES.get(f, f) for f in RLTrainConfig.INIT_TUNABLE)}


def train_command(cfg: RLTrainConfig) -> str:
    from cat_gym.training.config import command_line

    return command_line("cat-gym train rl", cfg, RLTrainConfig(), always=("out", "preset", "steps"))


def train_rl(cfg: RLTrainConfig, progress: bool = True) -> dict:
    """Train (or resume) the RL expert; returns the summary (also ``out/summary.json``)."""
    import torch
    from stable_baselines3 import PPO

    cfg = cfg.resolved()
    out = Path(cfg.out)
    run_path = out / "run.json"
    last = out / "last.zip"
    if cfg.fresh and out.exists():
        for name in ("last.zip", "best.zip", "curve.json", "curve.png", "summary.json", "run.json"):
            (out / name).unlink(missing_ok=True)
        shutil.rmtree(out / "val", ignore_errors=True)
        shutil.rmtree(out / "tensorboard", ignore_errors=True)
    resume = last.is_file()
    if cfg.init and not resume:
        check_init(cfg)
    if resume:
        previous = json.loads(run_path.read_text()).get("identity") if run_path.is_file() else None
        if not cfg.matches(previous):
            raise ValueError(f"{out} holds an RL run with other settings ({previous}); pass --fresh to start over or use another --out")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_path, {"identity": cfg.identity(), "config": asdict(cfg), "command": train_command(cfg)})
    curve_path = out / "curve.json"
    curve: list[dict] = json.loads(curve_path.read_text())["curve"] if resume and curve_path.is_file() else []
    torch.set_num_threads(cfg.threads)
    env = make_vec_env(cfg)
    started = time.perf_counter()
    try:
        if resume or cfg.init:
            algorithm = PPO
            if cfg.exploration_coef > 0:
                from baselines.rl_expert.exploration import RoachPPO as algorithm
            # the run's step sizes (a resume's are the zip's: its identity matched; an --init may change them)
            model = algorithm.load(str(last if resume else cfg.init), env=env, device="cpu", tensorboard_log=str(out / "tensorboard"),
                                   **step_size_kwargs(cfg))
            model.cat_gym["config"] = asdict(cfg)
            if not resume:  # a new run from --init: Adam afresh, whether the zip holds its moments (a run's) or not (an export)
                policy = model.policy
                policy.optimizer = type(policy.optimizer)(policy.parameters(), **policy.optimizer.defaults)
        else:
            model = new_model(cfg, env, tensorboard_log=str(out / "tensorboard"))
        steps0 = int(model.num_timesteps)
        remaining = cfg.steps - steps0
        if remaining > 0:
            model.learn(total_timesteps=remaining, callback=_callback(cfg, out, curve, progress), tb_log_name="ppo",
                        reset_num_timesteps=False)
        atomic_save(model, last)
    finally:
        env.close()
    wall = time.perf_counter() - started
    parameters = sum(p.numel() for p in model.policy.parameters())
    best = max(curve, key=lambda c: c["ds"]) if curve else None
    summary = {"kind": KIND, "out": str(out), "command": train_command(cfg), "steps": int(model.num_timesteps), "parameters": parameters,
               "best": best, "best_checkpoint": str(out / "best.zip") if best else str(last), "curve": curve,
               "wall_s_this_run": round(wall, 1), "steps_per_s_this_run": round((model.num_timesteps - steps0) / wall, 1) if wall > 0 else None}
    atomic_write_json(out / "summary.json", summary)
    return summary
