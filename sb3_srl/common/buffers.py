"""Replay buffer that also records the action executed before each transition."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


class SequenceReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` plus ``prev_actions``: the action a_{t-1} executed before a_t (zeros at episode start)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    prev_actions: th.Tensor
    discounts: th.Tensor | None = None


def split_samples(samples: SequenceReplayBufferSamples, rows: int) -> list[SequenceReplayBufferSamples]:
    """
    :param samples: A minibatch
    :param rows: Rows per part
    :return: The minibatch as consecutive parts of ``rows`` rows (the last may have fewer); views, no copies
    """
    parts = [None if column is None else column.split(rows) for column in samples]
    n_parts = len(parts[0])  # type: ignore[arg-type]
    return [SequenceReplayBufferSamples(*(None if column is None else column[k] for column in parts)) for k in range(n_parts)]


class SequenceReplayBuffer(ReplayBuffer):
    """
    SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` with one more column, ``prev_actions``.

    The sequence actor's GRU is fed the previous action, so every primitive transition is stored with
    the (scaled) action executed just before it. Everything else, timeouts included, is SB3's.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Enable SB3's memory efficient variant (obs and next obs share one array)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit) separately
    """

    prev_actions: np.ndarray

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
    ):
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        # np.zeros (calloc) like SB3's own columns: memory is committed as rows are written. np.zeros_like would
        # write the whole column at once (12 MB resident from the start for Hopper's 1e6 x 3 actions)
        self.prev_actions = np.zeros(self.actions.shape, dtype=self.actions.dtype)

    def add(  # type: ignore[override]
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
        prev_action: np.ndarray | None = None,
    ) -> None:
        """
        Add one primitive transition per env.

        :param obs: observations s_t
        :param next_obs: next observations s_{t+1} (terminal observations for finished episodes)
        :param action: scaled actions a_t
        :param reward: rewards r_t
        :param done: episode ends
        :param infos: the env infos (timeouts)
        :param prev_action: scaled actions a_{t-1}, zeros where the episode just started
        """
        if prev_action is None:
            raise ValueError(
                "SequenceReplayBuffer.add() needs `prev_action` (the action executed before `action`, zeros at episode start)."
            )
        # Written before super().add() moves `pos`
        self.prev_actions[self.pos] = np.asarray(prev_action).reshape((self.n_envs, self.action_dim))
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> SequenceReplayBufferSamples:
        # Same as SB3's, but the env indices must be shared with the prev_actions column
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
            self.prev_actions[batch_inds, env_indices, :],
        )
        return SequenceReplayBufferSamples(*tuple(map(self.to_torch, data)))
