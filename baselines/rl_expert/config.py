"""The RL expert's presets (BEV, network, PPO schedule) and ``RLTrainConfig``, the settings of
``cat-gym train rl``. Imports nothing heavy: the command line builds its flags and the env
workers their envs without loading torch or SB3."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from cat_gym.training.config import PresetConfig, check_int, check_number

SPEED_SCALE_MPS = 10.0
"""The state vector holds the speed divided by this."""

RL_PRESETS: dict[str, dict] = {
    "paper": {
        "bev_channels": "history", "bev_size": 192, "pixels_per_meter": 5.0,
        "convs": ((8, 5, 2), (16, 5, 2), (32, 5, 2), (64, 3, 2), (128, 3, 2), (256, 3, 1)),
        "state_dims": (256, 256), "fc_dims": (512, 256), "net_arch": (256, 256),
    },
    "cpu": {
        "bev_channels": "history", "bev_size": 64, "pixels_per_meter": 64 / 38.4,
        "convs": ((8, 3, 2), (16, 3, 2), (32, 3, 2), (64, 3, 2)),
        "state_dims": (64, 64), "fc_dims": (256, 128), "net_arch": (128, 128),
    },
}
"""Per preset: the BEV (``bev_channels`` 15 = Roach's masks, size, scale), the convolutions
(out channels, kernel, stride; ReLU after each, padding kernel // 2), the state MLP, the fully
connected layers after the concatenation, and the policy/value MLPs (``net_arch``)."""


def env_settings(preset: str) -> dict:
    """The BEV settings of ``CatUrban-Teacher-v0`` a preset's network reads."""
    p = RL_PRESETS[preset]
    return {"bev_channels": p["bev_channels"], "bev_size": p["bev_size"], "pixels_per_meter": p["pixels_per_meter"]}


RL_SCHEDULE_PRESETS: dict[str, dict[str, Any]] = {
    "paper": {"envs": 6, "workers": 6, "n_steps": 2048, "batch_size": 256, "epochs": 20, "lr": 1e-5},
    "cpu": {"envs": 16, "workers": 0, "n_steps": 64, "batch_size": 512, "epochs": 3, "lr": 3e-4},
}
"""Per size preset, the values of the fields left None. ``paper``: Roach's PPO (12,288 steps per
update from 6 simulators, 20 epochs, lr 1e-5). ``cpu``: 16 envs stepped in the learner's process
(one forward pass acts for all 16; on two cores this beat 2 worker processes, 416 against 388 env
steps/s, and SB3's one process per env far more), 1,024 steps per update, 3 epochs (4 epochs: about
420-480 steps/s, 3: about 550) and a larger learning rate, so updates are frequent and cheap."""


@dataclass
class RLTrainConfig(PresetConfig):
    """Settings of ``cat-gym train rl`` (SB3 PPO on CatUrban-Teacher-v0 with Roach's reward and endings)."""

    out: str = "runs/rl_expert"
    """Run folder: last.zip, best.zip, curve.json, val/, tensorboard/, summary.json; rerun the same command to resume."""
    preset: str = "cpu"
    """Size preset of the BEV, the network and the PPO schedule: paper or cpu."""
    steps: int = 1_000_000
    """Environment steps to train for in total (a resumed run continues to this many)."""
    envs: int | None = None
    """Environments stepping in lockstep (None: the preset's); the policy acts for all of them in one forward pass."""
    workers: int | None = None
    """Processes stepping the environments, each its share in turn (0: in the learner's process; None: the preset's)."""
    n_steps: int | None = None
    """Steps per environment per PPO update (None: the preset's)."""
    batch_size: int | None = None
    """Minibatch size of the PPO epochs (None: the preset's)."""
    epochs: int | None = None
    """PPO epochs over each rollout (None: the preset's)."""
    lr: float | None = None
    """Adam's learning rate (None: the preset's)."""
    gamma: float = 0.99
    """Discount factor (Roach: 0.99)."""
    gae_lambda: float = 0.9
    """GAE lambda (Roach: 0.9)."""
    clip_range: float = 0.2
    """PPO clipping (Roach: 0.2)."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient (Roach: 0.01)."""
    vf_coef: float = 0.5
    """Value loss coefficient (Roach: 0.5)."""
    max_grad_norm: float = 0.5
    """Gradient norm clipping (Roach: 0.5)."""
    target_kl: float | None = None
    """Stop an update's epochs early once the approximate KL exceeds this (Roach: 0.01; None: never)."""
    exploration_coef: float = 0.0
    """Weight of Roach's exploration term (KL to a suggested Beta over the 100 steps before a failure ending; Roach:
    0.05; 0: plain PPO)."""
    beta_offset: float = 1.0
    """Added to softplus of each Beta concentration (1: unimodal Betas; 0: Roach's parameterisation)."""
    traffic: str = "regular,dense"
    """Traffic levels of the training envs, comma separated, given to the envs in turn."""
    max_lateral_m: float = 3.5
    """An episode ends when the ego is farther than this from the route (Roach: 3.5 m)."""
    blocked_s: float = 90.0
    """An episode ends after the ego has stood still this long (Roach: 90 s)."""
    val_every: int = 100_000
    """Environment steps between evaluations on the held-out train routes (and between checkpoints)."""
    val_routes_per_town: int = 1
    """Held-out routes per town in each evaluation (train-suite routes 390.. of each of the 8 towns)."""
    threads: int = 2
    """Torch threads of the learner process."""
    seed: int = 0
    """Seed of the network, the envs' routes and traffic, and PPO's sampling."""
    fresh: bool = False
    """Start over even if out holds a run."""
    init: str | None = None
    """A `cat-gym train rl` zip (a run's or the shipped export) that a new run starts from: its weights and step
    count, Adam afresh; its settings must be this run's, the run-only fields and the update's step sizes (lr,
    ent_coef, clip_range, epochs, target_kl) aside."""

    SCHEDULE_PRESETS: ClassVar[dict[str, dict[str, Any]]] = RL_SCHEDULE_PRESETS
    RUN_ONLY: ClassVar[tuple[str, ...]] = ("out", "steps", "val_every", "val_routes_per_town", "workers", "threads", "fresh", "init")
    """Fields a resumed run may change."""
    INIT_TUNABLE: ClassVar[tuple[str, ...]] = ("lr", "ent_coef", "clip_range", "epochs", "target_kl")
    """Fields a new run from ``init`` may change besides ``RUN_ONLY``: how far each update moves the policy,
    not what the network, the envs or the returns are (a lower learning rate to fine-tune, say)."""

    def check(self) -> None:
        from cat_gym.envs.settings import TRAFFIC_LEVELS

        check_int("workers", self.workers, minimum=0)
        for key in ("steps", "envs", "n_steps", "batch_size", "epochs", "val_every", "val_routes_per_town", "threads"):
            check_int(key, getattr(self, key))
        if self.envs * self.n_steps < self.batch_size:
            raise ValueError(f"envs x n_steps ({self.envs * self.n_steps}) must be at least batch_size ({self.batch_size})")
        for key in ("lr", "max_lateral_m", "blocked_s", "clip_range", "vf_coef", "max_grad_norm"):
            check_number(key, getattr(self, key), above=0.0)
        for key in ("gamma", "gae_lambda"):
            check_number(key, getattr(self, key), above=0.0, at_most=1.0)
        check_number("ent_coef", self.ent_coef, at_least=0.0)
        check_number("exploration_coef", self.exploration_coef, at_least=0.0)
        check_number("beta_offset", self.beta_offset, at_least=0.0)
        if self.target_kl is not None:
            check_number("target_kl", self.target_kl, above=0.0)
        bad = [t for t in self.traffic_levels() if t not in TRAFFIC_LEVELS]
        if bad or not self.traffic_levels():
            raise ValueError(f"traffic must be comma-separated levels of {TRAFFIC_LEVELS}, got {self.traffic!r}")
        check_int("seed", self.seed, minimum=0)

    def traffic_levels(self) -> list[str]:
        return [t.strip() for t in self.traffic.split(",") if t.strip()]
