"""Chunked SAC (action chunking): SB3 SAC trained on whole J-action chunks, and the policy that acts with it."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_srl.common.buffers import sample_columns
from sb3_srl.common.utils import check_finite_input, check_positive_int, chunk_length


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


class ChunkedPolicy:
    """
    Acting with a chunked SAC model: one observation -> its whole J-action chunk, open loop.

    At an ASL k <= J the first k actions of the chunk are executed. At k > J the chunk is exhausted before
    the next observation; since the policy may not observe in between, the last action of the chunk is
    held for the remaining k - J steps (the same rule in every table).

    :param model: SB3 SAC (or any SB3 model) trained on a chunk action space of shape (J, *action_shape)
    :param action_space: The primitive action space of the env
    """

    def __init__(self, model: Any, action_space: spaces.Box):
        if not isinstance(action_space, spaces.Box):
            raise TypeError(f"ChunkedPolicy takes the env's Box action space, got {action_space}.")
        chunk_len = chunk_length(model.action_space, action_space)
        if chunk_len is None:
            raise ValueError(
                f"The model's action space {model.action_space} is not a chunk of {action_space}: a chunked-SAC model's "
                f"action is J of the env's actions, shape (J, {', '.join(map(str, action_space.shape))}) (trained on "
                "SequenceVecWrapper(venv, J, mode='sequence'))."
            )
        self.model = model
        self.chunk_len = chunk_len
        self.observation_space = model.observation_space
        self.action_space = action_space

    def predict_sequence(
        self,
        observation: np.ndarray,
        n_actions: int,
        deterministic: bool = True,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        :meth:`~sb3_srl.common.type_aliases.SequencePredictor.predict_sequence`: the chunk's first k actions (its
        last one held beyond the chunk); ``prev_action`` is unused, as a chunk does not depend on it.
        """
        check_positive_int("n_actions", n_actions)
        check_finite_input("observation", observation)
        chunk, _ = self.model.predict(observation, deterministic=deterministic)
        vectorized = chunk.ndim > len(self.model.action_space.shape)
        chunk = chunk.reshape(-1, *self.model.action_space.shape)
        if n_actions <= self.chunk_len:
            actions = chunk[:, :n_actions]
        else:
            held = np.repeat(chunk[:, -1:], n_actions - self.chunk_len, axis=1)
            actions = np.concatenate([chunk, held], axis=1)
        return actions if vectorized else actions[0]

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """
        The first action of the chunk, one per observation.

        :param observation: The input observation(s)
        :param state: Unused (returned as given): each call decides from its observation alone
        :param episode_start: Unused: no state is carried
        :param deterministic: Deterministic actions
        :return: The actions (env units), and ``state``
        """
        actions = self.predict_sequence(observation, 1, deterministic)
        # The sequence axis sits before the action's own (there is no env axis for a single observation)
        return np.take(actions, 0, axis=-1 - len(self.action_space.shape)), state
