"""
Actor-loss candidates screened against SRL's options (docs/srl.md, "Choosing the actor loss"): subclasses of
:class:`~sb3_srl.SRL` that change only how the actor loss is computed, so that an idea can be measured with
``benchmarks/reproduce.py run --candidate NAME`` before it is allowed into the class.
"""

from typing import Any

import torch as th

from sb3_srl import SRL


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
        q_values = self.kernels.critic_q(self.critic, sequence_states.flatten(0, 1), actions.flatten(0, 1))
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
        q_values = self.kernels.critic_q(self.critic, sequence_states.flatten(0, 1), actions.flatten(0, 1))
        batch, n = actions.shape[:2]
        min_q = th.min(q_values.float(), dim=1).values.view(batch, n)
        termination = self.dynamics_trainer.termination
        assert termination is not None
        constants = {name: param.detach() for name, param in termination.named_parameters()}
        logits = th.func.functional_call(termination, constants, (sequence_states[:, 1:].flatten(0, 1),))
        alive = th.sigmoid(-logits.float().view(batch, n - 1)).cumprod(dim=1)
        return min_q, th.cat([alive.new_ones(batch, 1), alive], dim=1)


CANDIDATES: dict[str, tuple[type[SRL], dict[str, Any]]] = {
    "share50": (ShareSRL, {"model_share": 0.5}),
    "dreamer": (DreamerSRL, {}),
}
