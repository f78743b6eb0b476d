"""TempoRL's skip network, beside SAC's policy (TempoRL acts with SB3's ``SACPolicy``)."""

import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim
from stable_baselines3.common.torch_layers import create_mlp
from torch import nn


class SkipNetwork(nn.Module):
    """
    Q_skip(s, a): one value per repeat length 1..max_skip, an MLP on [s, a].

    :param observation_space: Observation space (flat Box)
    :param action_space: Action space (Box)
    :param max_skip: The longest repeat
    :param net_arch: Hidden layers
    """

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, max_skip: int, net_arch: list[int]):
        super().__init__()
        inputs = get_flattened_obs_dim(observation_space) + get_action_dim(action_space)
        self.net = nn.Sequential(*create_mlp(inputs, max_skip, net_arch))

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """:return: Q-values of the repeat lengths 1..max_skip, shape (batch, max_skip)"""
        return self.net(th.cat([obs.flatten(1).float(), actions.flatten(1).float()], dim=1))
