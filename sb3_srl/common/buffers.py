"""Sampling SB3's replay-buffer columns together with extra ones, shared by SRL's and chunked SAC's buffers."""

from typing import cast

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize


def sample_columns(
    buffer: ReplayBuffer, batch_inds: np.ndarray, extra: list[np.ndarray], env: VecNormalize | None = None
) -> tuple[np.ndarray, ...]:
    """
    SB3's ``ReplayBuffer._get_samples`` columns plus extra per-transition columns, drawn with the same env
    indices (SB3 draws them inside ``_get_samples``, so a subclass cannot reuse its method for extra columns).

    :param buffer: The replay buffer
    :param batch_inds: Row indices
    :param extra: Columns of shape (buffer_size, n_envs, ...) to sample alongside
    :param env: VecNormalize to normalize observations and rewards with
    :return: observations, actions, next observations, dones (timeouts excluded), rewards, then the extra columns
    """
    env_indices = np.random.randint(0, high=buffer.n_envs, size=(len(batch_inds),))
    if buffer.optimize_memory_usage:
        next_obs = buffer.observations[(batch_inds + 1) % buffer.buffer_size, env_indices, :]
    else:
        next_obs = buffer.next_observations[batch_inds, env_indices, :]
    dones = buffer.dones[batch_inds, env_indices] * (1 - buffer.timeouts[batch_inds, env_indices])
    # Flat observations: SB3's normaliser returns an array for an array (its dict case is for Dict spaces)
    return (
        cast(np.ndarray, buffer._normalize_obs(buffer.observations[batch_inds, env_indices, :], env)),
        buffer.actions[batch_inds, env_indices, :],
        cast(np.ndarray, buffer._normalize_obs(next_obs, env)),
        dones.reshape(-1, 1),
        buffer._normalize_reward(buffer.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        *(column[batch_inds, env_indices].reshape(len(batch_inds), -1) for column in extra),
    )
