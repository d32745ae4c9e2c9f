"""The RL expert's features extractor, shaped like Roach's network (sizes: ``config.RL_PRESETS``).

Roach's network: a stack of strided convolutions over the BEV, flattened; an MLP over the
state vector; both concatenated into two fully connected layers; SB3's policy and value
MLPs follow. ``paper`` has Roach's sizes on its 192 px BEV; ``cpu`` the same shape on a
64 px BEV of the same 38.4 m square, with 3x3 convolutions, so PPO learns at hundreds of
environment steps per second on two cores (FLOPs per sample in ``cat-gym bench --train rl``).
"""

from __future__ import annotations

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from baselines.rl_expert.config import RL_PRESETS


class RoachCNN(BaseFeaturesExtractor):
    """Features of ``{"bev": (C, H, W) uint8, "state": (S,)}``: the BEV / 255 through the conv stack,
    flattened, the state through its MLP, concatenated -> ``fc_dims``."""

    def __init__(self, observation_space: gym.spaces.Dict, convs=RL_PRESETS["cpu"]["convs"], state_dims=RL_PRESETS["cpu"]["state_dims"],
                 fc_dims=RL_PRESETS["cpu"]["fc_dims"]):
        super().__init__(observation_space, features_dim=int(fc_dims[-1]))
        channels, height, width = observation_space["bev"].shape
        layers: list[nn.Module] = []
        for out, kernel, stride in convs:
            layers += [nn.Conv2d(channels, int(out), int(kernel), int(stride), padding=int(kernel) // 2), nn.ReLU(inplace=True)]
            channels = int(out)
        layers.append(nn.Flatten())
        self.cnn = nn.Sequential(*layers)
        with torch.no_grad():
            flat = self.cnn(torch.zeros(1, *observation_space["bev"].shape)).shape[1]
        state = []
        size = observation_space["state"].shape[0]
        for dim in state_dims:
            state += [nn.Linear(size, int(dim)), nn.ReLU(inplace=True)]
            size = int(dim)
        self.state_mlp = nn.Sequential(*state)
        fc = []
        size = flat + size
        for dim in fc_dims:
            fc += [nn.Linear(size, int(dim)), nn.ReLU(inplace=True)]
            size = int(dim)
        self.fc = nn.Sequential(*fc)

    raw_observation = True
    """``BetaPolicy`` hands this extractor the observation as stored (the BEV in uint8), skipping SB3's
    preprocessing: converting a uint8 BEV once, straight into the channels-last layout, saves three passes
    over a float batch (PPO's update ran 1.6x faster on two cores)."""

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """``obs["bev"]``: the stored uint8 BEV (0..255), or a float one SB3 has already divided by 255."""
        if self.cnn[0].weight.is_contiguous():
            # channels_last convolutions train 1.6-2x faster on a CPU; switched on the first pass, after
            # SB3's orthogonal initialisation (which needs the standard layout)
            self.cnn.to(memory_format=torch.channels_last)
        bev = obs["bev"]
        if not bev.is_contiguous(memory_format=torch.channels_last):
            bev = bev.permute(0, 2, 3, 1).contiguous().permute(0, 3, 1, 2)  # the channels-last layout, in uint8
        if bev.dtype == torch.uint8:
            bev = bev.float().mul_(1.0 / 255.0)
        # else SB3 has divided it by 255 already: its ActorCriticPolicy.get_distribution and predict_values
        # call the base class's extract_features, past BetaPolicy's raw path
        return self.fc(torch.cat([self.cnn(bev), self.state_mlp(obs["state"].float())], dim=1))


def policy_kwargs(preset: str, beta_offset: float = 1.0) -> dict:
    """``policy_kwargs`` of ``PPO(BetaPolicy, ...)`` for a preset."""
    p = RL_PRESETS[preset]
    return {
        "features_extractor_class": RoachCNN,
        "features_extractor_kwargs": {"convs": p["convs"], "state_dims": p["state_dims"], "fc_dims": p["fc_dims"]},
        "net_arch": {"pi": list(p["net_arch"]), "vf": list(p["net_arch"])},
        "beta_offset": float(beta_offset),
    }
