"""Model-based online planning with SRL's own learned dynamics model (reference, section 7)."""

from typing import Any

import numpy as np
import torch as th

from sb3_srl.common.utils import check_finite_input, check_positive_int


class OnlinePlanningPolicy:
    """
    Online planning with SRL's learned dynamics model (reference, section 7): at a decision the actor
    produces only the first action for the current (predicted) state, the target dynamics model predicts the
    next state, and so on k times; the k actions are then executed open loop. Unlike SRL itself it calls the
    model at deployment.

    :param model: A trained SRL model
    """

    def __init__(self, model: Any):
        if not hasattr(model, "dynamics_trainer"):
            raise TypeError(f"OnlinePlanningPolicy needs an SRL model (with a dynamics model), got {type(model).__name__}.")
        self.model = model
        self.policy = model.policy
        self.observation_space = model.observation_space
        self.action_space = model.action_space

    @th.no_grad()
    def predict_sequence(
        self,
        observation: np.ndarray,
        n_actions: int,
        deterministic: bool = True,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        :meth:`~sb3_srl.common.type_aliases.SequencePredictor.predict_sequence`: each action the actor's first for
        the model's predicted state (``prev_action`` None: zeros in scaled units).
        """
        check_positive_int("n_actions", n_actions)
        check_finite_input("observation", observation)
        policy = self.policy
        policy.set_training_mode(False)
        obs, vectorized = policy.obs_to_tensor(observation)
        batch = obs.shape[0]
        prev = policy.prev_action_tensor(prev_action, batch)
        # The state the model predicts: the observation, or a latent policy's latent
        state = policy.encode(obs)
        target_model = self.model.dynamics_trainer.dynamics_target
        actions = []
        for _ in range(n_actions):
            action = policy.actor.rollout_from_features(state, prev, 1, deterministic)[0][:, 0]
            actions.append(action)
            state, prev = target_model(state, action), action
        scaled_actions = th.stack(actions, dim=1).cpu().numpy()
        unscaled = policy.unscale_action(scaled_actions.reshape(batch, n_actions, *self.action_space.shape))
        return unscaled if vectorized else unscaled[0]

    def predict(
        self, observation: np.ndarray, state: Any = None, episode_start: Any = None, deterministic: bool = True
    ) -> tuple[np.ndarray, Any]:
        """
        One action per observation (planning one step ahead is the actor itself).

        :param observation: The input observation(s)
        :param state: Unused (returned as given): each call decides from its observation alone
        :param episode_start: Unused: no state is carried
        :param deterministic: Deterministic actions
        :return: The actions (env units), and ``state``
        """
        actions = self.predict_sequence(observation, 1, deterministic)
        # The sequence axis sits before the action's own (there is no env axis for a single observation)
        return np.take(actions, 0, axis=-1 - len(self.action_space.shape)), state
