"""
Actor-loss candidates screened against SRL's options (docs/experiments.md): subclasses of
:class:`~sb3_srl.SRL` that change only how the actor loss is computed, so that an idea can be measured with
``benchmarks/reproduce.py run --candidate NAME`` before it is allowed into the class.
"""

from typing import Any

import torch as th

from sb3_srl import SRL
from sb3_srl.srl.dynamics import DynamicsModelTrainer


def scale_gradient(x: th.Tensor, share: float) -> th.Tensor:
    """:return: ``x`` in the forward pass; its gradient multiplied by ``share`` in the backward pass"""
    return x.detach() + share * (x - x.detach())


class ShareSRL(SRL):
    """
    SRL differentiated through the model's states, each model step passing back only ``model_share`` of the
    gradient it receives: action a_j is scored by its own Q(s~_j, a_j) with weight 1 and by Q(s~_k, a_k), k > j,
    with weight ``model_share ** (k - j)`` through the states it leads to. 0 is the paper's loss, 1
    ``backprop_through_model=True``; 0.5 gives the consequences of an action at most the weight of its own Q.

    :param model_share: the factor per model step, in [0, 1]
    """

    def __init__(self, *args: Any, model_share: float = 0.5, **kwargs: Any):
        self.model_share = float(model_share)
        kwargs["backprop_through_model"] = True
        super().__init__(*args, **kwargs)

    def _sequence_min_q(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        target_model = self.dynamics_trainer.dynamics_target
        dtype = th.bfloat16 if self.precision == "bf16" else th.float32
        states = [observations.float()]
        for j in range(actions.shape[1] - 1):
            share = self.model_share
            step_actions = scale_gradient(actions[:, j : j + 1], share)
            states += target_model.rollout(scale_gradient(states[-1], share), step_actions, dtype)
        sequence_states = th.stack(states, dim=1)
        q_values = self._frozen_critic_q(sequence_states.flatten(0, 1), actions.flatten(0, 1))
        min_q = th.min(q_values.float(), dim=1).values.view(actions.shape[0], actions.shape[1])
        return min_q, self.dynamics_trainer.survival(sequence_states.detach())


class DreamerSRL(SRL):
    """
    Dreamer's actor objective (Hafner et al.): SRL differentiated through the model's states, each step weighted
    by the predicted probability that the episode still runs there, *that weight differentiated too*, as
    Dreamer's lambda-return keeps the gradient of its predicted continuation. ``termination_model`` alone
    detaches it, so the actor is never pushed away from a predicted termination; here the gradient of
    sum_j alive_j * Q_j reaches the actions through the termination head's input (its weights held constant).
    """

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs["backprop_through_model"] = True
        kwargs["termination_model"] = True
        super().__init__(*args, **kwargs)

    def _sequence_min_q(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        target_model = self.dynamics_trainer.dynamics_target
        dtype = th.bfloat16 if self.precision == "bf16" else th.float32
        states = [observations.float(), *target_model.rollout(observations, actions[:, :-1], dtype)]
        sequence_states = th.stack(states, dim=1)
        q_values = self._frozen_critic_q(sequence_states.flatten(0, 1), actions.flatten(0, 1))
        batch, n = actions.shape[:2]
        min_q = th.min(q_values.float(), dim=1).values.view(batch, n)
        termination = self.dynamics_trainer.termination
        assert termination is not None
        constants = {name: param.detach() for name, param in termination.named_parameters()}
        logits = th.func.functional_call(termination, constants, (sequence_states[:, 1:].flatten(0, 1),))
        alive = th.sigmoid(-logits.float().view(batch, n - 1)).cumprod(dim=1)
        return min_q, th.cat([alive.new_ones(batch, 1), alive], dim=1)


class EnsembleSRL(SRL):
    """
    SRL differentiated through an ensemble of dynamics models that distrusts them (PETS/MBPO): each of the
    ``n_models`` models rolls the sampled sequence out on its own, and step j is scored by the lowest min-Q over
    the members' states s~_j^k (and weighted by the lowest predicted survival). An action sequence scores well
    only where every model agrees that it does, so the actor cannot exploit one model's error. The members differ
    by their initial weights and are fitted on the same minibatches; the termination model is on, as in Dreamer.

    :param n_models: the ensemble's size (1 is ``backprop_through_model`` with ``termination_model``)
    """

    def __init__(self, *args: Any, n_models: int = 3, **kwargs: Any):
        self.n_models = int(n_models)
        kwargs["backprop_through_model"] = True
        kwargs["termination_model"] = True
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self.ensemble = [
            DynamicsModelTrainer(
                self.observation_space,
                self.action_space,
                self.dynamics_net_arch,
                self.dynamics_learning_rate,
                self.dynamics_tau,
                self.device,
                precision=self.precision,
            )
            for _ in range(self.n_models - 1)
        ]
        train_first = self.dynamics_trainer.train_step

        def train_step(replay_data: Any) -> th.Tensor:
            for member in self.ensemble:
                member.train_step(replay_data)
            return train_first(replay_data)

        self.dynamics_trainer.train_step = train_step  # type: ignore[method-assign]

    def _excluded_save_params(self) -> list[str]:
        # The extra members only train the actor: a saved model acts without them, as every SRL model does
        return [*super()._excluded_save_params(), "ensemble"]

    def _sequence_min_q(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        dtype = th.bfloat16 if self.precision == "bf16" else th.float32
        models = [self.dynamics_trainer.dynamics_target, *(member.dynamics_target for member in self.ensemble)]
        sequence_states = th.stack(
            [th.stack([observations.float(), *model.rollout(observations, actions[:, :-1], dtype)], dim=1) for model in models]
        )
        n_models, batch, n = sequence_states.shape[:3]
        all_actions = actions.unsqueeze(0).expand(n_models, *actions.shape)
        q_values = self._frozen_critic_q(sequence_states.flatten(0, 2), all_actions.flatten(0, 2))
        min_q = th.min(q_values.float(), dim=1).values.view(n_models, batch, n).min(dim=0).values
        alive = th.stack([self.dynamics_trainer.survival(states.detach()) for states in sequence_states]).min(dim=0).values
        return min_q, alive


CANDIDATES: dict[str, tuple[type[SRL], dict[str, Any]]] = {
    "share50": (ShareSRL, {"model_share": 0.5}),
    "dreamer": (DreamerSRL, {}),
    "ensemble3": (EnsembleSRL, {"n_models": 3}),
}
