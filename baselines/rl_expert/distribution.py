"""A Beta action distribution for SB3's PPO, and the actor-critic policy that uses it.

Roach's policy outputs, per action dimension, the two concentrations of a Beta
distribution over [0, 1] (``softplus`` of a linear layer) and maps its samples to the
action range [-1, 1]: ``a = 2 x - 1``. Unlike a Gaussian, it puts no probability
outside the action box, so nothing is clipped and full lock or full braking are
reachable without a saturated mean. The deterministic action is the mode.

Here the concentrations are ``softplus(linear) + offset``: with the default offset of
1 both are at least 1, the density is unimodal and the mode is always defined (Roach's
policy uses no offset; ``offset=0`` gives exactly its parameterisation, the mode then
falls back to an edge or the centre for U-shaped densities).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from stable_baselines3.common.distributions import Distribution
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

EPS = 1e-6
"""Samples are kept this far inside (0, 1) when their log-probability is taken."""
LOG2 = math.log(2.0)


def beta_log_prob(x: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Log-density of Beta(alpha, beta) at ``x`` in (0, 1), elementwise."""
    return ((alpha - 1.0) * torch.log(x) + (beta - 1.0) * torch.log1p(-x)
            + torch.lgamma(alpha + beta) - torch.lgamma(alpha) - torch.lgamma(beta))


def beta_entropy(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Differential entropy of Beta(alpha, beta), elementwise."""
    total = alpha + beta
    return (torch.lgamma(alpha) + torch.lgamma(beta) - torch.lgamma(total) - (alpha - 1.0) * torch.digamma(alpha)
            - (beta - 1.0) * torch.digamma(beta) + (total - 2.0) * torch.digamma(total))


def beta_mode(alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """Mode of Beta(alpha, beta) on [0, 1]: (alpha - 1) / (alpha + beta - 2) when both exceed 1;
    0 or 1 when only one does (the density rises to that edge); 0.5 when neither does."""
    both = (alpha > 1.0) & (beta > 1.0)
    inner = (alpha - 1.0) / torch.where(both, alpha + beta - 2.0, torch.ones_like(alpha))
    edge = torch.where(alpha > 1.0, torch.ones_like(alpha), torch.where(beta > 1.0, torch.zeros_like(alpha), torch.full_like(alpha, 0.5)))
    return torch.where(both, inner, edge)


class BetaDistribution(Distribution):
    """Independent Beta distributions over each of ``action_dim`` actions in [-1, 1]."""

    def __init__(self, action_dim: int, offset: float = 1.0):
        super().__init__()
        if not offset >= 0.0:
            raise ValueError(f"offset must be >= 0, got {offset!r}")
        self.action_dim = int(action_dim)
        self.offset = float(offset)
        self.alpha: torch.Tensor | None = None
        self.beta: torch.Tensor | None = None

    def proba_distribution_net(self, latent_dim: int) -> nn.Module:
        """The layer from the policy latent to both concentrations' logits (2 x action_dim)."""
        return nn.Linear(latent_dim, 2 * self.action_dim)

    def proba_distribution(self, params: torch.Tensor) -> BetaDistribution:
        raw_alpha, raw_beta = params.float().chunk(2, dim=-1)
        self.alpha = nn.functional.softplus(raw_alpha) + self.offset + EPS
        self.beta = nn.functional.softplus(raw_beta) + self.offset + EPS
        self.distribution = torch.distributions.Beta(self.alpha, self.beta, validate_args=False)
        return self

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """Sum over the action dimensions of the log-density of ``actions`` in [-1, 1]
        (the Beta's at (a + 1) / 2, minus log 2 for the change of variable)."""
        x = ((actions + 1.0) * 0.5).clamp(EPS, 1.0 - EPS)
        return (beta_log_prob(x, self.alpha, self.beta) - LOG2).sum(dim=-1)

    def entropy(self) -> torch.Tensor:
        return (beta_entropy(self.alpha, self.beta) + LOG2).sum(dim=-1)

    def sample(self) -> torch.Tensor:
        return 2.0 * self.distribution.sample() - 1.0

    def mode(self) -> torch.Tensor:
        return 2.0 * beta_mode(self.alpha, self.beta) - 1.0

    def actions_from_params(self, params: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        self.proba_distribution(params)
        return self.get_actions(deterministic=deterministic)

    def log_prob_from_params(self, params: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        actions = self.actions_from_params(params)
        return actions, self.log_prob(actions)


class BetaPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` with a ``BetaDistribution`` over its Box actions in [-1, 1].

    ``beta_offset`` is the distribution's ``offset``; everything else is
    ``ActorCriticPolicy``'s (``net_arch``, ``features_extractor_class``, ...)."""

    def __init__(self, observation_space, action_space, lr_schedule, *args, beta_offset: float = 1.0, **kwargs):
        low, high = action_space.low, action_space.high
        if len(action_space.shape) != 1 or (low != -1.0).any() or (high != 1.0).any():
            raise ValueError(f"BetaPolicy needs a 1-d Box action space in [-1, 1], got {action_space}")
        self._pending_beta_offset = float(beta_offset)
        super().__init__(observation_space, action_space, lr_schedule, *args, **kwargs)

    def _build(self, lr_schedule) -> None:
        """The networks and optimiser: SB3's, with the Beta head in place of its Gaussian one."""
        self.beta_offset = self._pending_beta_offset
        self.action_dist = BetaDistribution(self.action_space.shape[0], self.beta_offset)
        self._build_mlp_extractor()
        self.action_net = self.action_dist.proba_distribution_net(self.mlp_extractor.latent_dim_pi)
        self.value_net = nn.Linear(self.mlp_extractor.latent_dim_vf, 1)
        if self.ortho_init:
            gains = {self.mlp_extractor: math.sqrt(2), self.action_net: 0.01, self.value_net: 1.0}
            if self.share_features_extractor:
                gains[self.features_extractor] = math.sqrt(2)
            else:
                gains[self.pi_features_extractor] = math.sqrt(2)
                gains[self.vf_features_extractor] = math.sqrt(2)
            for module, gain in gains.items():
                module.apply(lambda m, g=gain: self.init_weights(m, gain=g))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def extract_features(self, obs, features_extractor=None):
        """SB3's, except that an extractor with ``raw_observation`` gets the observation unprocessed."""
        if not getattr(self.features_extractor, "raw_observation", False):
            return super().extract_features(obs, features_extractor)
        if self.share_features_extractor:
            return (features_extractor or self.features_extractor)(obs)
        return self.pi_features_extractor(obs), self.vf_features_extractor(obs)

    def _get_action_dist_from_latent(self, latent_pi: torch.Tensor) -> BetaDistribution:
        return self.action_dist.proba_distribution(self.action_net(latent_pi))

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["beta_offset"] = self.beta_offset
        return data
