"""SRL's replay buffer: SB3's, with the action executed before each transition."""

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecNormalize

from sb3_srl.common.buffers import EpisodeReplayBuffer, sample_columns


class SequenceReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` plus ``prev_actions``: the action a_{t-1} executed before a_t (zeros at episode start)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    prev_actions: th.Tensor
    discounts: th.Tensor | None = None


class SequenceReplayBuffer(EpisodeReplayBuffer):
    """
    SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` with one more column, ``prev_actions`` (and, as an
    :class:`~sb3_srl.common.buffers.EpisodeReplayBuffer`, the episode starts that latent SRL's windows need).

    The sequence actor's GRU is fed the previous action, so every primitive transition is stored with
    the (scaled) action executed just before it: the buffer derives it from its own previous row of the
    same env, zeros where that row ended an episode (or after :meth:`start_episodes`). ``add`` takes SB3's
    arguments, so SB3's ``_store_transition`` fills it as it is. Everything else, timeouts included, is SB3's.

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
        # np.zeros like SB3's own columns, so that memory is committed only as rows are written
        self.prev_actions = np.zeros(self.actions.shape, dtype=self.actions.dtype)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if "starts" not in state:
            self.starts = self._derive_starts()

    def _derive_starts(self) -> np.ndarray:
        """
        The ``starts`` column of a buffer pickled before it was stored (sb3-srl 0.1), from what such a buffer holds:
        a row starts an episode after a row that ended one, at the first row written, and where its previous action
        is zeros although its env's previous row acted (an env reset without an episode end, a new ``learn()``).

        :return: One flag per row and env
        """
        previous = np.roll(np.arange(self.buffer_size), 1)
        starts = self.dones[previous].astype(bool)
        zero_prev = ~self.prev_actions.reshape(self.buffer_size, self.n_envs, -1).any(axis=2)
        acted = self.actions[previous].reshape(self.buffer_size, self.n_envs, -1).any(axis=2)
        starts |= zero_prev & acted
        if not self.full:
            starts[0], starts[self.pos :] = True, False
        return starts

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The previous row holds each env's previous action (row pos - 1 wraps to the end once the buffer is full)
        prev_action = self.actions[(self.pos - 1) % self.buffer_size].copy()
        prev_action[self.episode_starts] = 0.0
        self.prev_actions[self.pos] = prev_action
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(  # type: ignore[override]
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> SequenceReplayBufferSamples:
        data = sample_columns(self, batch_inds, [self.prev_actions], env)
        return SequenceReplayBufferSamples(*tuple(map(self.to_torch, data)))
