"""Common types, as SB3's ``common/type_aliases.py``."""

from typing import Protocol, runtime_checkable

import numpy as np
from stable_baselines3.common.type_aliases import PolicyPredictor


@runtime_checkable
class SequencePredictor(PolicyPredictor, Protocol):
    """
    What FAS evaluation needs of a model that acts open loop: SB3's ``predict``, and an action sequence from one
    observation. :class:`~sb3_srl.SRL`, its policy, :class:`~sb3_srl.baselines.ChunkedPolicy`,
    :class:`~sb3_srl.baselines.OnlinePlanningPolicy`, :class:`~sb3_srl.GPM` (its plan) and
    :class:`~sb3_srl.TempoRL` (its action held) implement it.
    """

    def predict_sequence(
        self,
        observation: np.ndarray,
        n_actions: int,
        deterministic: bool = True,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        k actions to execute open loop from one observation per env, in env units.

        :param observation: Observations, shape (n_envs, *obs_shape)
        :param n_actions: Number of actions k >= 1
        :param deterministic: The deterministic sequence instead of a sampled one
        :param prev_action: The action executed just before this decision, in env units, shape (n_envs,
            *action_shape); None at an episode start
        :return: Actions, shape (n_envs, k, *action_shape)
        """
