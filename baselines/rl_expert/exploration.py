"""Roach's exploration term: before an episode's failure ending, pull the policy towards a
suggested action distribution.

Over the last ``EXPLORATION_STEPS`` (100) steps before an ending, the loss gains
``exploration_coef`` (Roach: 0.05) x the KL divergence from a suggested Beta to the
policy's, on one action: after standing too long (``blocked``) the acceleration's
Beta(2.5, 1), go; after leaving the route (``lateral``) the steering's Beta(1, 1), any
direction; after a collision or a red light (``collision``) the acceleration's Beta(1, 1.5),
stop. Only the steps of the rollout in which the episode ended are marked.

``ExplorationRolloutBuffer`` keeps the suggestions beside SB3's rollout; ``RoachPPO`` is SB3's
PPO with the marking during collection and an update loop that adds the term (the rest of
its loss is PPO's clipped surrogate, value and entropy terms, with SB3's early stop on
``target_kl``).
"""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer

EXPLORATION_STEPS = 100
STEER, ACCELERATION = 0, 1
SUGGESTIONS = {"blocked": (ACCELERATION, 2.5, 1.0), "lateral": (STEER, 1.0, 1.0), "collision": (ACCELERATION, 1.0, 1.5)}
"""``info["rl_ending"]`` -> (action index, suggested Beta's alpha and beta)."""


class ExplorationRolloutBuffer(DictRolloutBuffer):
    """SB3's ``DictRolloutBuffer`` with, per step and action, a suggested Beta and whether it applies."""

    def reset(self) -> None:
        super().reset()
        shape = (self.buffer_size, self.n_envs, self.action_dim)
        self.explore_alpha = np.ones(shape, dtype=np.float32)
        self.explore_beta = np.ones(shape, dtype=np.float32)
        self.explore_mask = np.zeros(shape, dtype=np.float32)

    def mark(self, env_index: int, ending: str) -> None:
        """Mark the ``EXPLORATION_STEPS`` steps of env ``env_index`` up to the one about to be
        added (its episode just ended with ``ending``)."""
        if ending not in SUGGESTIONS:
            return
        action, alpha, beta = SUGGESTIONS[ending]
        first = max(0, self.pos - EXPLORATION_STEPS + 1)
        self.explore_alpha[first:self.pos + 1, env_index, action] = alpha
        self.explore_beta[first:self.pos + 1, env_index, action] = beta
        self.explore_mask[first:self.pos + 1, env_index, action] = 1.0

    def get(self, batch_size=None):
        """SB3's minibatches, each with the suggestions of its samples: (samples, alpha, beta, mask)."""
        if not self.generator_ready:
            for name in ("explore_alpha", "explore_beta", "explore_mask"):
                setattr(self, name, self.swap_and_flatten(getattr(self, name)))
        self._batch_indices: list[np.ndarray] = []
        for samples in super().get(batch_size):
            indices = self._batch_indices.pop()
            yield samples, self.to_torch(self.explore_alpha[indices]), self.to_torch(self.explore_beta[indices]), \
                self.to_torch(self.explore_mask[indices])

    def _get_samples(self, batch_inds, env=None):
        if hasattr(self, "_batch_indices"):
            self._batch_indices.append(batch_inds)
        return super()._get_samples(batch_inds, env)


def exploration_kl(distribution, alpha: torch.Tensor, beta: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean over the samples of the masked KL(suggested Beta || the policy's Beta), summed over actions."""
    suggested = torch.distributions.Beta(alpha, beta)
    kl = torch.distributions.kl_divergence(suggested, torch.distributions.Beta(distribution.alpha, distribution.beta))
    return (kl * mask).sum(dim=-1).mean()


class RoachPPO(PPO):
    """PPO with Roach's exploration term (``exploration_coef``; the policy a ``BetaPolicy``)."""

    def __init__(self, *args, exploration_coef: float = 0.05, **kwargs):
        kwargs.setdefault("rollout_buffer_class", ExplorationRolloutBuffer)
        self.exploration_coef = float(exploration_coef)
        super().__init__(*args, **kwargs)

    def _update_info_buffer(self, infos, dones=None) -> None:
        super()._update_info_buffer(infos, dones)
        if dones is None or not isinstance(self.rollout_buffer, ExplorationRolloutBuffer):
            return
        for k, (info, done) in enumerate(zip(infos, dones)):
            if done and info.get("rl_ending"):
                self.rollout_buffer.mark(k, info["rl_ending"])

    def train(self) -> None:
        """PPO's update (clipped surrogate, value and entropy terms, gradient clipping, the early
        stop on ``target_kl``) plus ``exploration_coef`` x ``exploration_kl``."""
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        clip = self.clip_range(self._current_progress_remaining)
        logs: dict[str, list[float]] = {"policy_gradient_loss": [], "value_loss": [], "entropy_loss": [], "exploration_loss": [],
                                        "clip_fraction": [], "approx_kl": []}
        stop = False
        for _ in range(self.n_epochs):
            for data, alpha, beta, mask in self.rollout_buffer.get(self.batch_size):
                values, log_prob, entropy = policy.evaluate_actions(data.observations, data.actions)
                advantages = data.advantages
                if self.normalize_advantage and len(advantages) > 1:
                    advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
                ratio = torch.exp(log_prob - data.old_log_prob)
                surrogate = torch.min(advantages * ratio, advantages * torch.clamp(ratio, 1 - clip, 1 + clip))
                policy_loss = -surrogate.mean()
                value_loss = torch.nn.functional.mse_loss(data.returns, values.flatten())
                entropy_loss = -entropy.mean()
                explore = exploration_kl(policy.action_dist, alpha, beta, mask)
                loss = policy_loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss + self.exploration_coef * explore
                with torch.no_grad():
                    log_ratio = log_prob - data.old_log_prob
                    approx_kl = float(((torch.exp(log_ratio) - 1) - log_ratio).mean())
                if self.target_kl is not None and approx_kl > 1.5 * self.target_kl:
                    stop = True
                    break
                policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), self.max_grad_norm)
                policy.optimizer.step()
                for key, value in (("policy_gradient_loss", policy_loss), ("value_loss", value_loss), ("entropy_loss", entropy_loss),
                                   ("exploration_loss", explore)):
                    logs[key].append(float(value.detach()))
                logs["clip_fraction"].append(float((torch.abs(ratio - 1) > clip).float().mean()))
                logs["approx_kl"].append(approx_kl)
            if stop:
                break
        self._n_updates += self.n_epochs
        for key, values in logs.items():
            if values:
                self.logger.record(f"train/{key}", float(np.mean(values)))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/clip_range", clip)
