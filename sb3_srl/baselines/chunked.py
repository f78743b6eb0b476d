"""Chunked SAC (action chunking): the replay buffer that trains SB3 SAC on whole J-action chunks (it acts through
:class:`~sb3_srl.common.chunks.ChunkedPolicy`)."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_srl.common.buffers import sample_columns


class ChunkReplayBuffer(ReplayBuffer):
    """
    Replay buffer for chunked SAC: a transition is one chunk of up to J primitive steps, executed open loop
    by a :class:`~sb3_srl.fas.sequence_wrapper.SequenceVecWrapper` (sequence mode). It stores the chunk
    reward sum_k gamma^k r_k and the bootstrap discount gamma^n for the n steps actually executed (fewer than
    J when the episode ended); SB3's SAC uses ``replay_data.discounts`` in its target.

    :param buffer_size: Max number of chunks in the buffer
    :param observation_space: Observation space
    :param action_space: The chunk action space, shape (J, *action_shape)
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Enable SB3's memory efficient variant (obs and next obs share one array)
    :param handle_timeout_termination: Handle timeout termination separately
    :param gamma: Per-primitive-step discount
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        gamma: float = 0.99,
    ):
        super().__init__(
            buffer_size, observation_space, action_space, device, n_envs, optimize_memory_usage, handle_timeout_termination
        )
        self.gamma = gamma
        self.discounts = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def add(  # type: ignore[override]
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        if any("primitive_rewards" not in info for info in infos):
            raise ValueError("ChunkReplayBuffer needs the env wrapped in SequenceVecWrapper (infos with 'primitive_rewards').")
        chunk_rewards = np.array(
            [np.sum(info["primitive_rewards"] * self.gamma ** np.arange(len(info["primitive_rewards"]))) for info in infos],
            dtype=np.float32,
        )
        self.discounts[self.pos] = [self.gamma ** info["n_primitive_steps"] for info in infos]
        super().add(obs, next_obs, action, chunk_rewards, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        data = sample_columns(self, batch_inds, [self.discounts], env)
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))
