"""TempoRL's skip buffer: every sub-segment of each repetition, with its length and discounted reward."""

from typing import NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.preprocessing import get_action_dim, get_flattened_obs_dim
from stable_baselines3.common.vec_env import VecNormalize


class SkipSamples(NamedTuple):
    """A minibatch of the skip buffer: a repetition's sub-segment (s_k, a, length, s', discounted reward, terminated)."""

    observations: th.Tensor
    actions: th.Tensor
    lengths: th.Tensor
    next_observations: th.Tensor
    rewards: th.Tensor
    terminated: th.Tensor


class SkipReplayBuffer:
    """
    The skip network's data: after each primitive step of a repetition of action a, every sub-segment that ends
    there, (s_k, a, n - k, s', sum_{i>=k} gamma^(i-k) r_i, terminated) for each step k of the repetition so far,
    so a repetition of n steps gives n (n + 1) / 2 entries. A ring buffer of ``buffer_size`` entries.

    :param buffer_size: Number of entries kept
    :param observation_space: Observation space (flat Box)
    :param action_space: Action space (Box)
    :param device: Torch device of the samples
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space, device: th.device):
        obs_dim, action_dim = get_flattened_obs_dim(observation_space), get_action_dim(action_space)
        self.buffer_size = buffer_size
        self.observations = np.zeros((buffer_size, obs_dim), dtype=np.float32)
        self.next_observations = np.zeros((buffer_size, obs_dim), dtype=np.float32)
        self.actions = np.zeros((buffer_size, action_dim), dtype=np.float32)
        self.lengths = np.zeros(buffer_size, dtype=np.int64)
        self.rewards = np.zeros(buffer_size, dtype=np.float32)
        self.terminated = np.zeros(buffer_size, dtype=np.float32)
        self.pos, self.full, self.device = 0, False, device

    def size(self) -> int:
        """:return: The number of entries stored"""
        return self.buffer_size if self.full else self.pos

    def add(
        self, obs: np.ndarray, action: np.ndarray, length: int, next_obs: np.ndarray, reward: float, terminated: bool
    ) -> None:
        """
        :param obs: s_k, where the sub-segment starts
        :param action: The action held (scaled)
        :param length: Primitive steps of the sub-segment, 1..max_skip
        :param next_obs: s', where it ends (the terminal observation at an episode end)
        :param reward: Its discounted reward sum
        :param terminated: Whether s' is a termination (not a time-limit truncation)
        """
        self.observations[self.pos] = np.asarray(obs).ravel()
        self.actions[self.pos] = np.asarray(action).ravel()
        self.lengths[self.pos] = length
        self.next_observations[self.pos] = np.asarray(next_obs).ravel()
        self.rewards[self.pos] = reward
        self.terminated[self.pos] = float(terminated)
        self.pos = (self.pos + 1) % self.buffer_size
        self.full = self.full or self.pos == 0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> SkipSamples:
        """
        :param batch_size: Number of entries, drawn uniformly
        :param env: VecNormalize to normalize observations and rewards with, as SB3's buffers do at sampling
        :return: The entries
        """
        index = np.random.randint(0, self.size(), size=batch_size)
        obs, next_obs, rewards = self.observations[index], self.next_observations[index], self.rewards[index]
        if env is not None:
            obs, next_obs = cast(np.ndarray, env.normalize_obs(obs)), cast(np.ndarray, env.normalize_obs(next_obs))
            rewards = env.normalize_reward(rewards).astype(np.float32)
        columns = (obs, self.actions[index], self.lengths[index], next_obs, rewards, self.terminated[index])
        return SkipSamples(*(th.as_tensor(column, device=self.device) for column in columns))
