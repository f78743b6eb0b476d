"""The deployed sequence actor as self-contained torch modules: env units in, env units out, no SB3 inside."""

import numpy as np
import torch as th
from gymnasium import spaces
from torch import nn

from sb3_srl.srl.policies import SequenceActor


class _ActorGraph(nn.Module):
    """
    What the three exported graphs share: the actor's networks (a copy), the action bounds and, when given,
    VecNormalize's observation statistics, baked in as constants.

    :param actor: The actor that acts deterministically (``policy.actor``)
    :param action_space: The env's action space (a bounded Box)
    :param obs_mean: VecNormalize's observation mean (None: observations go in as they are)
    :param obs_var: VecNormalize's observation variance
    :param clip_obs: VecNormalize's clipping of normalised observations
    :param epsilon: VecNormalize's epsilon
    """

    # Buffers (registered in __init__), declared for the type checker
    low: th.Tensor
    half_range: th.Tensor
    obs_mean: th.Tensor
    obs_std: th.Tensor

    def __init__(
        self,
        actor: SequenceActor,
        action_space: spaces.Box,
        obs_mean: np.ndarray | None = None,
        obs_var: np.ndarray | None = None,
        clip_obs: float = 10.0,
        epsilon: float = 1e-8,
    ):
        super().__init__()
        self.encoder = nn.Sequential(actor.features_extractor, actor.encoder)
        self.gru, self.mu = actor.gru, actor.mu
        self.action_shape = tuple(action_space.shape)
        low = th.as_tensor(action_space.low, dtype=th.float32).flatten()
        high = th.as_tensor(action_space.high, dtype=th.float32).flatten()
        self.register_buffer("low", low)
        self.register_buffer("half_range", (high - low) / 2)
        self.normalize = obs_mean is not None
        if self.normalize:
            self.register_buffer("obs_mean", th.as_tensor(obs_mean, dtype=th.float32))
            self.register_buffer("obs_std", th.sqrt(th.as_tensor(obs_var, dtype=th.float32) + epsilon))
            self.clip_obs = float(clip_obs)

    def initial_hidden(self, obs: th.Tensor) -> th.Tensor:
        if self.normalize:
            obs = th.clamp((obs - self.obs_mean) / self.obs_std, -self.clip_obs, self.clip_obs)
        return self.encoder(obs)

    def scale(self, action: th.Tensor) -> th.Tensor:
        """Env units (batch, *action_shape) -> the scaled [-1, 1] actions the GRU is fed, (batch, action_dim)."""
        return (action.flatten(1) - self.low) / self.half_range - 1

    def unscale(self, scaled: th.Tensor) -> th.Tensor:
        """Scaled actions (..., action_dim) -> env units (..., *action_shape)."""
        actions = self.low + (scaled + 1) * self.half_range
        return actions.reshape(*scaled.shape[:-1], *self.action_shape)

    def step(self, scaled_prev: th.Tensor, hidden: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """One GRU step fed the previous scaled action: the next scaled mean action and hidden state."""
        hidden = self.gru(scaled_prev, hidden)
        return th.tanh(self.mu(hidden)), hidden


class SequenceGraph(_ActorGraph):
    """
    ``(observation, prev_action) -> actions``: the deterministic sequence of ``n_actions`` actions from one
    observation, in env units, shape (batch, n_actions, *action_shape), as ``SRL.predict_sequence`` gives it.

    :param actor: The actor that acts deterministically
    :param action_space: The env's action space
    :param n_actions: K, the number of actions (fixed in the graph)
    :param kwargs: VecNormalize statistics, see :class:`_ActorGraph`
    """

    def __init__(self, actor: SequenceActor, action_space: spaces.Box, n_actions: int, **kwargs: float | np.ndarray | None):
        super().__init__(actor, action_space, **kwargs)  # type: ignore[arg-type]
        self.n_actions = n_actions

    def forward(self, observation: th.Tensor, prev_action: th.Tensor) -> th.Tensor:
        """
        :param observation: (batch, obs_dim), float32
        :param prev_action: The action executed just before, env units, (batch, *action_shape); at an episode
            start the middle of the bounds (the scaled zero action)
        :return: (batch, n_actions, *action_shape), env units
        """
        hidden, action = self.initial_hidden(observation), self.scale(prev_action)
        actions = []
        for _ in range(self.n_actions):
            action, hidden = self.step(action, hidden)
            actions.append(action)
        return self.unscale(th.stack(actions, dim=1))


class FirstStepGraph(_ActorGraph):
    """``(observation, prev_action) -> (action, hidden)``: a decision's first action and the GRU state after it."""

    def forward(self, observation: th.Tensor, prev_action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param observation: (batch, obs_dim), float32
        :param prev_action: The action executed just before, env units, (batch, *action_shape)
        :return: The first action (batch, *action_shape), env units, and the hidden state (batch, hidden)
        """
        action, hidden = self.step(self.scale(prev_action), self.initial_hidden(observation))
        return self.unscale(action), hidden


class NextStepGraph(_ActorGraph):
    """``(hidden, prev_action) -> (action, hidden)``: the next action of the sequence, one per control tick."""

    def forward(self, hidden: th.Tensor, prev_action: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param hidden: The GRU state the previous step returned, (batch, hidden)
        :param prev_action: The action that step returned, env units, (batch, *action_shape)
        :return: The next action (batch, *action_shape), env units, and the new hidden state
        """
        action, hidden = self.step(self.scale(prev_action), hidden)
        return self.unscale(action), hidden
