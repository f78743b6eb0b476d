"""Models whose action is a chunk of J of the env's actions (chunked SAC): telling their spaces, and playing them."""

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_srl.common.utils import check_finite_input, check_positive_int


def chunk_length(chunk_space: gym.spaces.Space, action_space: gym.spaces.Space) -> int | None:
    """
    :param chunk_space: A model's action space
    :param action_space: The env's
    :return: J where ``chunk_space`` is a chunk of J of the env's Box actions, shape (J, *action_shape) (a chunked-SAC
        model's, trained through SequenceVecWrapper in sequence mode), else None
    """
    if not (isinstance(chunk_space, gym.spaces.Box) and isinstance(action_space, gym.spaces.Box)):
        return None
    shape, own = chunk_space.shape, action_space.shape
    return shape[0] if len(shape) == len(own) + 1 and shape[1:] == own else None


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
