"""
:class:`OpenLoopSAC`, what SRL, TempoRL and GPM add to SB3's SAC in the same way: each commits to several primitive
actions at a decision and executes them one per step, holding them in an :class:`~sb3_srl.common.action_queue.ActionQueue`.
"""

import functools
import io
import pathlib
import warnings
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import is_vectorized_observation

from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.buffers import EpisodeReplayBuffer, check_buffer_spaces, read_replay_buffer
from sb3_srl.common.progress import close_progress_bars
from sb3_srl.common.save_util import check_baseline_load
from sb3_srl.common.utils import (
    check_finite_input,
    check_finite_reset,
    check_finite_transition,
    check_policy_class,
    check_positive_int,
    policy_from_name,
)

SelfOpenLoopSAC = TypeVar("SelfOpenLoopSAC", bound="OpenLoopSAC")


class OpenLoopSAC(SAC):
    """
    The base of SRL, TempoRL and GPM: SB3's SAC whose ``predict`` executes committed actions one primitive step per
    call (the queue travels in ``state``, so SB3's ``evaluate_policy`` and RL Zoo's enjoy run the algorithm at its own
    decision rate), whose data collection refuses non-finite env outputs before they reach the replay buffer, and
    whose ``load`` and ``load_replay_buffer`` refuse another algorithm's files with one clear line.

    A subclass names its policy (:attr:`policy_base`, :attr:`default_policy`, :attr:`observation_note`) and fills in
    :meth:`_commitment_capacity` and :meth:`_act` (how ``predict`` commits), and where it needs them
    :meth:`_start_episodes` (the envs were reset) and :meth:`_checked_replay_buffer` (a buffer read from a file).

    :param args: SB3 SAC's arguments
    :param kwargs: SB3 SAC's keyword arguments
    """

    #: The policy class every policy of the algorithm derives from, and the alias of the default one
    policy_base: ClassVar[type[BasePolicy]]
    default_policy: ClassVar[str] = "MlpPolicy"
    #: What the error for an unknown policy name adds about the observations the algorithm takes
    observation_note: ClassVar[str] = ""
    #: Each env's committed actions while training (None until the first ``learn``); never saved
    _action_queue: ActionQueue | None = None
    #: The callback of the ``learn`` in progress, for closing its progress bars
    _learn_callback: BaseCallback | None = None

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        return policy_from_name(
            type(self).__name__, self.policy_aliases, policy_name, self.policy_base.__name__, self.observation_note
        )

    def _setup_model(self) -> None:
        check_policy_class(type(self).__name__, self.policy_class, self.policy_base, self.default_policy)
        super()._setup_model()

    # ------------------------------------------------------------------ acting

    def _commitment_capacity(self) -> int:
        """:return: The longest commitment of one decision, in primitive steps (the action queue's capacity)"""
        raise NotImplementedError

    def _act(self, observations: np.ndarray, queue: ActionQueue, deterministic: bool) -> np.ndarray:
        """
        Commit the envs the queue has due (whose commitment ran out, or whose episode starts) and take every env's
        next action.

        :param observations: One per env, shape (n_envs, *obs_shape)
        :param queue: Each env's committed actions, flat (n_envs, capacity, action_dim); updated in place
        :param deterministic: Whether to commit to deterministic actions
        :return: The actions in env units, n_envs * action_dim values
        """
        raise NotImplementedError

    def empty_queue(self, n_envs: int) -> ActionQueue:
        """:return: The action queue of ``n_envs`` envs that all start an episode"""
        return ActionQueue.empty(n_envs, self._commitment_capacity(), (get_action_dim(self.action_space),))

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray,
        state: ActionQueue | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, ActionQueue]:
        """
        One primitive action per call, committing to new actions once the last commitment has been executed and at
        every episode start; what is committed and not yet executed travels in ``state``.

        :param observation: the input observation(s)
        :param state: the state returned by the previous call (None at the start)
        :param episode_start: which envs start a new episode (as in recurrent policies)
        :param deterministic: Whether or not to return deterministic actions.
        :return: the action(s) in env units and the next state
        """
        check_finite_input("observation", observation)
        obs = np.asarray(observation)
        # SB3's check: a clear error for an observation of another shape (a reshape would split it into several)
        vectorized = is_vectorized_observation(obs, self.observation_space)
        assert isinstance(self.observation_space, spaces.Box)
        obs = obs.reshape(-1, *self.observation_space.shape)
        n_envs = len(obs)
        queue = ActionQueue.resume(state, n_envs, self._commitment_capacity(), (get_action_dim(self.action_space),))
        if episode_start is not None:
            starts = np.asarray(episode_start, dtype=bool)
            if starts.size != n_envs:
                raise ValueError(f"`episode_start` has {starts.size} entries for {n_envs} observation(s): give one per env.")
            queue.restart(starts.reshape(n_envs))
        actions = self._act(obs, queue, deterministic).reshape(n_envs, *self.action_space.shape)  # type: ignore[misc]
        return (actions if vectorized else actions[0]), queue

    def predict_sequence(
        self,
        observation: np.ndarray,
        n_actions: int | None = None,
        deterministic: bool = True,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        :meth:`~sb3_srl.common.type_aliases.SequencePredictor.predict_sequence`, which FAS evaluation calls: the k
        actions the algorithm executes open loop from one observation per env, in env units.

        :param observation: Observation(s), shape (*obs_shape) or (n_envs, *obs_shape)
        :param n_actions: k >= 1 (default: the longest commitment, SRL's ``seq_len``); any k, past it too
        :param deterministic: The deterministic actions instead of sampled ones
        :param prev_action: The action executed just before this decision, env units (SRL's GRU input; zeros, in
            scaled units, if None); TempoRL and GPM ignore it
        :return: Actions, shape (n_envs, k, *action_shape); (k, *action_shape) for one unbatched observation, as
            SB3's ``predict`` drops the batch axis for unbatched input
        """
        n_actions = self._commitment_capacity() if n_actions is None else check_positive_int("n_actions", n_actions)
        check_finite_input("observation", observation)
        return self._sequence(observation, n_actions, deterministic, prev_action)

    def _sequence(
        self, observation: np.ndarray, n_actions: int, deterministic: bool, prev_action: np.ndarray | None
    ) -> np.ndarray:
        """:meth:`predict_sequence` of checked arguments."""
        raise NotImplementedError

    # ------------------------------------------------------------------ data collection

    def _start_episodes(self) -> None:
        """The envs were reset: no commitment is in progress."""
        self._action_queue = self.empty_queue(self.n_envs)

    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> tuple[int, BaseCallback]:
        env_reset = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_reset or self._action_queue is None:
            self._start_episodes()
            check_finite_reset(self._last_obs)  # type: ignore[arg-type]
        return result

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        check_finite_transition(new_obs, reward, dones, infos, self.num_timesteps)  # type: ignore[arg-type]
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        self._transition_stored(buffer_action, dones)

    def _transition_stored(self, buffer_action: np.ndarray, dones: np.ndarray) -> None:
        """
        :param buffer_action: The scaled actions the envs executed, as the replay buffer stored them
        :param dones: Which envs' episodes ended with them
        """

    def learn(
        self: SelfOpenLoopSAC,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfOpenLoopSAC:
        """
        SB3's ``learn``, closing its progress bar when training ends with an exception (Ctrl-C), and warning where it
        ended before ``learning_starts`` with no gradient step taken.

        :param total_timesteps: The total number of primitive steps to train on
        :param callback: callback(s) called at every step with state of the algorithm.
        :param log_interval: The number of episodes before logging.
        :param tb_log_name: the name of the run for TensorBoard logging (default: the algorithm's name)
        :param reset_num_timesteps: whether or not to reset the current timestep number (used in logging)
        :param progress_bar: Display a progress bar using tqdm and rich.
        :return: the trained model
        """
        try:
            with close_progress_bars(lambda: getattr(self, "_learn_callback", None)):
                super().learn(
                    total_timesteps=total_timesteps,
                    callback=callback,
                    log_interval=log_interval,
                    tb_log_name=tb_log_name or type(self).__name__,
                    reset_num_timesteps=reset_num_timesteps,
                    progress_bar=progress_bar,
                )
        finally:
            # SB3's callbacks keep learn()'s globals (modules): held on, they would make the model impossible to copy
            self._learn_callback = None
        if self._n_updates == 0 and self.num_timesteps <= self.learning_starts:
            warnings.warn(
                f"learn() ended at {self.num_timesteps} steps, before learning_starts={self.learning_starts}: no "
                "gradient step was taken and the model is untrained. Give a larger budget or a smaller learning_starts.",
                stacklevel=2,
            )
        return self

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        learn_callback = super()._init_callback(callback, progress_bar)
        self._learn_callback = learn_callback
        return learn_callback

    # ------------------------------------------------------------------ save / load

    @classmethod
    def _check_load(
        cls, path: str | pathlib.Path | io.BufferedIOBase, env: Any, custom_objects: dict[str, Any] | None, kwargs: dict
    ) -> dict[str, Any]:
        """
        :param path: The file ``load`` reads
        :param env: The env given to ``load``
        :param custom_objects: The replacements given to ``load``
        :param kwargs: The load-time overrides given to ``load``
        :return: Further overrides for SB3's ``load``
        :raises TypeError: for an env id
        :raises ValueError: for a file saved by another algorithm
        """
        check_baseline_load(cls.__name__, path, env, custom_objects)
        return {}

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfOpenLoopSAC],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfOpenLoopSAC:
        """
        SB3's ``load``, after checking that the file was saved by this class (one line naming the file's algorithm
        where it is another, instead of SB3's ``KeyError`` on a network it lacks) and that ``env`` is an env.

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on (can be None if you only need prediction)
        :param device: Device on which the code should run
        :param custom_objects: Dictionary of objects to replace upon loading (see SB3's ``load``)
        :param print_system_info: Whether to print system info from the saved model
        :param force_reset: Force call to ``reset()`` before training to avoid unexpected behavior
        :param kwargs: extra arguments to change the model when loading
        :return: new model instance with loaded parameters
        """
        kwargs.update(cls._check_load(path, env, custom_objects, kwargs))
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)

    def _checked_replay_buffer(self, loaded: Any, path: str | pathlib.Path | io.BufferedIOBase) -> ReplayBuffer:
        """
        :param loaded: The replay buffer read from ``path``
        :param path: Where it was read from, for the messages
        :return: The buffer to train on (an episode buffer's next transition starts an episode)
        :raises ValueError: for a buffer of other spaces or another number of envs
        """
        assert self.replay_buffer is not None
        check_buffer_spaces(loaded, self.replay_buffer, path)
        if isinstance(loaded, EpisodeReplayBuffer):
            # The next transition is not the file's last one's successor: no window may join them
            loaded.start_episodes()
        return loaded

    def load_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase, truncate_last_traj: bool = True) -> None:
        """
        Load a replay buffer this algorithm can train on (see :meth:`_checked_replay_buffer`); any other is refused
        with one line and the current buffer kept.

        :param path: Path to the pickled replay buffer
        :param truncate_last_traj: Only for HER buffers, as in SB3
        """
        loaded = read_replay_buffer(self, functools.partial(super().load_replay_buffer, path, truncate_last_traj))
        self.replay_buffer = self._checked_replay_buffer(loaded, path)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_action_queue", "_learn_callback"]
