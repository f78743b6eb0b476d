"""
Replay-buffer pieces several algorithms share: reading a buffer to check and the check of its spaces (SRL's,
TempoRL's and GPM's ``load_replay_buffer``), SB3's columns sampled with extra ones (SRL's and chunked SAC's
buffers), and windows of consecutive transitions that never mix episodes (latent SRL's model, GPM's critic).
"""

from collections.abc import Callable
from typing import Any, NamedTuple, cast

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import VecNormalize


def read_replay_buffer(model: OffPolicyAlgorithm, load: Callable[[], None]) -> Any:
    """
    Run SB3's ``load_replay_buffer`` and return what it read, the model's buffer left as it was whatever happens
    (SB3 replaces it before its own check, so a file of anything else would otherwise stay in the model): the
    caller checks what was read and only then installs it.

    :param model: The model whose ``load_replay_buffer`` is overridden
    :param load: SB3's method, bound with its arguments
    :return: What the file held (SB3 has checked it is a ReplayBuffer)
    :raises ValueError: for a file whose pickled classes lived in a module that moved in 0.3
    """
    from sb3_srl.common.save_util import moved_module

    current = model.replay_buffer
    try:
        load()
        return model.replay_buffer
    except ModuleNotFoundError as error:
        new = moved_module(error.name)
        if new is None:
            raise
        raise ValueError(
            f"This replay buffer was saved by sb3-srl 0.2, whose {error.name} moved to {new} in 0.3, and cannot be read "
            "by 0.3: the current buffer is kept. Collect new data, or finish the run with sb3-srl 0.2."
        ) from None
    finally:
        model.replay_buffer = current


def check_buffer_spaces(loaded: ReplayBuffer, current: ReplayBuffer, path: Any) -> None:
    """
    :param loaded: The replay buffer ``load_replay_buffer`` read
    :param current: The model's buffer, which it replaces
    :param path: Where it was read from, for the message
    :raises ValueError: for a buffer of other observation or action shapes, or of another number of envs
    """
    if (loaded.obs_shape, loaded.action_dim, loaded.n_envs) != (current.obs_shape, current.action_dim, current.n_envs):
        raise ValueError(
            f"{path} holds transitions of observation shape {loaded.obs_shape}, action dimension {loaded.action_dim} "
            f"and {loaded.n_envs} env(s); this model has {current.obs_shape}, {current.action_dim} and "
            f"{current.n_envs}. The current buffer is kept; load a buffer saved by a model of this env."
        )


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


class WindowSamples(NamedTuple):
    """
    Windows of H consecutive transitions of one env each.

    :param observations: o_t .. o_{t+H}, shape (batch, H + 1, *obs_shape): o_t, then each transition's next
        observation (the terminal one where an episode ended)
    :param actions: a_t .. a_{t+H-1}, shape (batch, H, action_dim), scaled
    :param rewards: r_t .. r_{t+H-1}, shape (batch, H)
    :param terminated: 1 where transition t+h ended its episode by a termination (not a time-limit truncation),
        shape (batch, H)
    :param mask: 1 where o_{t+h} belongs to o_t's episode, else 0, shape (batch, H + 1); the first column is 1
    """

    observations: th.Tensor
    actions: th.Tensor
    rewards: th.Tensor
    terminated: th.Tensor
    mask: th.Tensor


class EpisodeReplayBuffer(ReplayBuffer):
    """
    SB3's :class:`~stable_baselines3.common.buffers.ReplayBuffer` that also records which rows start an episode, so
    that :meth:`sample_windows` can draw runs of consecutive transitions that stay inside one episode. A row starts
    one after an episode end and after an env reset that ended none (a new ``learn()``, told by
    :meth:`start_episodes`). Everything else, timeouts included, is SB3's.

    :param buffer_size: Max number of element in the buffer
    :param observation_space: Observation space
    :param action_space: Action space
    :param device: PyTorch device
    :param n_envs: Number of parallel environments
    :param optimize_memory_usage: Enable SB3's memory efficient variant (obs and next obs share one array)
    :param handle_timeout_termination: Handle timeout termination (due to timelimit) separately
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
        self.starts = np.zeros((self.buffer_size, self.n_envs), dtype=bool)
        self.episode_starts = np.ones(self.n_envs, dtype=bool)

    def start_episodes(self) -> None:
        """The envs were reset: the next transition of every env starts an episode."""
        self.episode_starts[:] = True

    def reset(self) -> None:
        super().reset()
        self.start_episodes()

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.starts[self.pos] = self.episode_starts
        super().add(obs, next_obs, action, reward, done, infos)
        self.episode_starts = np.asarray(done, dtype=bool).reshape(self.n_envs).copy()

    def sample_windows(self, batch_size: int, horizon: int, env: VecNormalize | None = None) -> WindowSamples:
        """
        Windows of ``horizon`` consecutive transitions, each of one env, starting anywhere in the buffer. A window
        never mixes episodes or envs: the steps after an episode end (termination or truncation), after an env
        reset, and past the newest transition are masked out.

        :param batch_size: Number of windows
        :param horizon: H, transitions per window
        :param env: VecNormalize to normalize the observations and rewards with
        :return: The windows
        """
        upper = self.buffer_size if self.full else self.pos
        start = np.random.randint(0, upper, size=batch_size)
        env_indices = np.random.randint(0, high=self.n_envs, size=(batch_size,))
        rows = (start[:, None] + np.arange(horizon)) % self.buffer_size
        envs = env_indices[:, None]
        if self.optimize_memory_usage:
            next_obs = self.observations[(rows + 1) % self.buffer_size, envs]
        else:
            next_obs = self.next_observations[rows, envs]
        # Transition k of a window is newer than its start (no wrap past the newest row, pos - 1) and of its episode
        written = np.arange(horizon) <= ((self.pos - 1 - start) % self.buffer_size)[:, None]
        new_episode = np.cumsum(self.starts[rows, envs] * (np.arange(horizon) > 0), axis=1) > 0
        dones = self.dones[rows, envs]
        ended = np.cumsum(dones, axis=1) - dones > 0  # an episode end among the transitions before k
        valid = written & ~new_episode & ~ended
        first = cast(np.ndarray, self._normalize_obs(self.observations[start, env_indices], env))
        observations = np.concatenate([first[:, None], cast(np.ndarray, self._normalize_obs(next_obs, env))], axis=1)
        mask = np.concatenate([np.ones((batch_size, 1)), valid], axis=1).astype(np.float32)
        # Steps outside the episode are zeroed, so that no value of another episode reaches a loss even unmasked
        rewards = self._normalize_reward(self.rewards[rows, envs], env) * valid
        terminated = dones * (1 - self.timeouts[rows, envs]) * valid
        columns = (observations, self.actions[rows, envs], rewards.astype(np.float32), terminated.astype(np.float32), mask)
        return WindowSamples(*(self.to_torch(column) for column in columns))
