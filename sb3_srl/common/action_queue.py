"""
The one idea SRL, TempoRL, GPM and :class:`~sb3_srl.fas.SequenceVecWrapper` share: commit to k actions, execute them
one primitive step at a time, then observe again.
"""

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np


class ActionQueue(NamedTuple):
    """
    Per env, the actions committed to and not yet executed, and the action executed last. A tuple of arrays, as SB3's
    recurrent policies' states are, so that ``evaluate_policy`` and RL Zoo's enjoy pass it back to ``predict``.

    The actions of an env are stored right-aligned: its next action is ``actions[i, capacity - remaining[i]]``, and
    ``remaining[i] == 0`` means a new commitment is due (at an episode start, or once the last one has run out).
    The methods change the arrays in place; :meth:`resume` copies a state handed in by a caller.

    :param actions: The committed actions, shape (n_envs, capacity, *action_shape)
    :param remaining: How many of each env's committed actions are still to execute, shape (n_envs,)
    :param prev_action: The action executed last, shape (n_envs, *action_shape); zeros at an episode start
    """

    actions: np.ndarray
    remaining: np.ndarray
    prev_action: np.ndarray

    @classmethod
    def empty(
        cls, n_envs: int, capacity: int, action_shape: Sequence[int], dtype: np.typing.DTypeLike = np.float32
    ) -> "ActionQueue":
        """
        :param n_envs: Number of envs
        :param capacity: The longest commitment (SRL's J, TempoRL's longest repeat, GPM's plan length)
        :param action_shape: The shape of one action
        :param dtype: The actions' dtype
        :return: The queue of envs that all start an episode: a commitment due, no previous action
        """
        shape = tuple(action_shape)
        return cls(
            np.zeros((n_envs, capacity, *shape), dtype=dtype),
            np.zeros(n_envs, dtype=np.int64),
            np.zeros((n_envs, *shape), dtype=dtype),
        )

    @classmethod
    def resume(cls, state: Any, n_envs: int, capacity: int, action_shape: Sequence[int]) -> "ActionQueue":
        """
        :param state: What the caller of ``predict`` passed back: the state of its previous call, or None
        :param n_envs: Number of envs of this call
        :param capacity: The model's longest commitment
        :param action_shape: The shape of one action
        :return: A copy of it (the caller's state is never modified), or an empty queue for None
        :raises ValueError: for anything else, or a state of other shapes
        """
        if state is None:
            return cls.empty(n_envs, capacity, action_shape)
        shape = tuple(action_shape)
        expected = [(n_envs, capacity, *shape), (n_envs,), (n_envs, *shape)]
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
    def capacity(self) -> int:
        """The longest commitment the queue holds."""
        return self.actions.shape[1]

    def due(self) -> np.ndarray:
        """:return: The indices of the envs whose commitment has run out"""
        return np.flatnonzero(self.remaining <= 0)

    def restart(self, envs: Any) -> None:
        """:param envs: Which envs start an episode (a boolean mask or indices): a commitment due, no previous action"""
        self.remaining[envs] = 0
        self.prev_action[envs] = 0

    def push(self, envs: Any, actions: np.ndarray) -> None:
        """
        Commit the given envs to new actions, dropping what they had left.

        :param envs: The envs (indices or a boolean mask)
        :param actions: Their actions, shape (n, k, *action_shape) with k <= capacity
        """
        k = actions.shape[1]
        if k > self.capacity:
            raise ValueError(f"A commitment of {k} actions does not fit a queue of capacity {self.capacity}.")
        self.actions[envs, self.capacity - k :] = actions
        self.remaining[envs] = k

    def hold(self, env: int, action: np.ndarray, n: int) -> None:
        """
        Commit one env to one action repeated ``n`` times (frame skip), dropping what it had left.

        :param env: The env
        :param action: The action, shape (*action_shape)
        :param n: How many steps to hold it, at most the capacity
        """
        self.push([env], np.repeat(np.asarray(action)[None, None], n, axis=1))

    def pending(self) -> np.ndarray:
        """:return: Each env's actions still to execute, next first, zero-padded to the capacity: (n_envs, capacity, ...)"""
        pending = np.zeros_like(self.actions)
        for i, left in enumerate(self.remaining):
            if left > 0:
                pending[i, :left] = self.actions[i, self.capacity - left :]
        return pending

    def pop(self) -> np.ndarray:
        """
        Every env's next action, which becomes its previous one; every env must have one (commit the due ones first).

        :return: The actions, shape (n_envs, *action_shape)
        """
        if (self.remaining <= 0).any():
            raise RuntimeError(f"Envs {self.due().tolist()} have no action committed: push() their next actions first.")
        actions = self.actions[np.arange(len(self.remaining)), self.capacity - self.remaining]
        self.remaining[:] -= 1
        self.prev_action[:] = actions
        return actions.copy()

    def take(self, env: int, n: int) -> np.ndarray:
        """
        :param env: One env
        :param n: How many of its committed actions to execute at once (at most ``remaining[env]``)
        :return: Those actions, shape (n, *action_shape)
        """
        if n > self.remaining[env]:
            raise RuntimeError(f"Env {env} has {self.remaining[env]} actions committed, {n} were asked for.")
        start = self.capacity - self.remaining[env]
        actions = self.actions[env, start : start + n].copy()
        self.remaining[env] -= n
        if n > 0:
            self.prev_action[env] = actions[-1]
        return actions

    def next_actions(self, plan: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """
        Each env's next action, committing the due envs to the actions ``plan`` gives them first.

        :param plan: ``plan(envs, prev_action)``: actions of shape (len(envs), k, *action_shape) for the envs of index
            ``envs``, whose previous actions are ``prev_action``
        :return: The actions, shape (n_envs, *action_shape)
        """
        due = self.due()
        if len(due) > 0:
            self.push(due, plan(due, self.prev_action[due]))
        return self.pop()

    def executed(self, actions: np.ndarray, dones: np.ndarray) -> None:
        """
        :param actions: The actions the envs executed (with exploration noise, say): they become the previous ones
        :param dones: Which envs' episodes ended with them: those start with a new commitment and no previous action
        """
        self.prev_action[:] = np.asarray(actions, dtype=self.prev_action.dtype).reshape(self.prev_action.shape)
        self.restart(np.asarray(dones, dtype=bool))
