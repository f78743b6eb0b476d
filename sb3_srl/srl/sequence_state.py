"""The open-loop action queue of each env: what SRL's ``predict`` returns as its state and what data collection keeps."""

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np


class SequenceState(NamedTuple):
    """
    Per env, the sequence being executed and the action executed last, all in SB3's scaled action space. A tuple
    of arrays, as SB3's recurrent policies' states are, so that ``evaluate_policy`` and RL Zoo's enjoy pass it back.

    :param actions: The planned sequences, shape (n_envs, seq_len, action_dim)
    :param step: Index of each env's next action, shape (n_envs,); ``seq_len``: a new sequence is due
    :param prev_action: The action executed last (the GRU's first input), shape (n_envs, action_dim); zeros at an
        episode start
    """

    actions: np.ndarray
    step: np.ndarray
    prev_action: np.ndarray

    @classmethod
    def start(cls, n_envs: int, seq_len: int, action_dim: int) -> "SequenceState":
        """:return: The state of envs that all start an episode: a new sequence due, no previous action"""
        return cls(
            np.zeros((n_envs, seq_len, action_dim), dtype=np.float32),
            np.full(n_envs, seq_len, dtype=np.int64),
            np.zeros((n_envs, action_dim), dtype=np.float32),
        )

    @classmethod
    def resume(cls, state: Any, n_envs: int, seq_len: int, action_dim: int) -> "SequenceState":
        """
        :param state: What the caller passed back: the state of the previous ``predict`` call, or None
        :param n_envs: Number of envs of this call
        :param seq_len: The model's J
        :param action_dim: The model's action dimension
        :return: A copy of it (the caller's state is never modified), or a fresh one for None
        :raises ValueError: for anything else, or a state of other shapes
        """
        if state is None:
            return cls.start(n_envs, seq_len, action_dim)
        expected = [(n_envs, seq_len, action_dim), (n_envs,), (n_envs, action_dim)]
        if not (isinstance(state, tuple) and len(state) == 3):
            raise ValueError(
                f"`state` must be the state returned by the previous predict() call of this model (or None), got "
                f"{type(state).__name__}."
            )
        parts = [np.array(part) for part in state]
        if [part.shape for part in parts] != expected:
            raise ValueError(
                f"`state` holds arrays of shapes {[part.shape for part in parts]}, expected {expected} for {n_envs} env(s): "
                "pass the state returned by the previous predict() call of this model (or None)."
            )
        return cls(parts[0].astype(np.float32), parts[1].astype(np.int64), parts[2].astype(np.float32))

    @property
    def seq_len(self) -> int:
        """J, the length of the sequences."""
        return self.actions.shape[1]

    def restart(self, envs: np.ndarray) -> None:
        """:param envs: Which envs start an episode (a boolean mask or indices): a new sequence, no previous action"""
        self.step[envs] = self.seq_len
        self.prev_action[envs] = 0.0

    def next_actions(self, plan: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """
        Each env's next action, planning a new sequence where one is due; the actions become the previous ones.

        :param plan: ``plan(envs, prev_action)``: scaled sequences of shape (len(envs), seq_len, action_dim) for the
            envs of index ``envs``, whose previous actions are ``prev_action``
        :return: The scaled actions, shape (n_envs, action_dim)
        """
        due = np.flatnonzero(self.step >= self.seq_len)
        if len(due) > 0:
            self.actions[due] = plan(due, self.prev_action[due])
            self.step[due] = 0
        actions = self.actions[np.arange(len(self.step)), self.step]
        self.step[:] += 1
        self.prev_action[:] = actions
        return actions.copy()

    def executed(self, actions: np.ndarray, dones: np.ndarray) -> None:
        """
        :param actions: The scaled actions the envs executed (with exploration noise), shape (n_envs, ...)
        :param dones: Which envs' episodes ended with them: those start a new sequence
        """
        self.prev_action[:] = np.asarray(actions, dtype=np.float32).reshape(self.prev_action.shape)
        self.restart(np.asarray(dones, dtype=bool))
