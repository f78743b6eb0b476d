"""
Actor-loss candidates screened against SRL's options (docs/experiments.md): subclasses of
:class:`~sb3_srl.SRL` that change only how the actor loss is computed, so that an idea can be measured with
``benchmarks/reproduce.py run --candidate NAME`` before it is allowed into the class.
"""

from typing import Any

import numpy as np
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


class AlphaMixSRL(SRL):
    """
    The alpha-order gradient (Suh et al., "Do Differentiable Simulators Give Better Policy Gradients?", ICML 2022)
    in SRL's setting: the two gradients of the same sampled sequences, the paper's (each action scored by its own
    Q at the model's states, the states carrying no gradient) and the through-the-model one
    (``backprop_through_model``), mixed per position j of the sequence as g_j = (1 - alpha_j) g0_j + alpha_j g1_j,
    alpha_j = var0_j / (var0_j + var1_j) from the per-sample variances over the minibatch of the two gradients
    with respect to action j, which weighs each by the inverse of its variance. Suh et al.'s bias check falls
    back to the paper's gradient (alpha_j = 0) where the two means differ by more than ``bias_z`` standard errors
    of their difference (a paired test: both are gradients of the same samples; Suh et al. test the first-order
    mean against the zeroth-order one's confidence interval, and in SRL neither is unbiased). The mix is taken at
    the actions (each sample's loss depends on its own actions only, so per-sample action gradients come from one
    backward pass), and the actor's parameters get J^T g plus the entropy term's own gradient. The termination
    model's weights are constants of both (as with ``termination_model``).

    With ``per_update`` one alpha serves the whole sequence: the variances and the bias check pooled over the J
    positions (the issue asks which of the two granularities works; ``alphamix_update`` screens this one).

    ``alpha_trace`` keeps, every ``trace_every`` primitive steps, means over the updates since its last entry: per
    position, ``alpha``, and the norms of the batch-mean gradient at a_j of its own Q's term (``own_norm``, the
    paper's gradient) and of the later Q's terms that reach a_j through the model's states (``model_norm``, the
    through-the-model gradient less the paper's); and the share of updates where the bias check fired. It is saved
    with the model.

    :param bias_z: The bias check's threshold, in standard errors of the two means' difference (inf: no check)
    :param per_update: One alpha per update, from the variances over all positions, instead of one per position
    :param trace_every: Primitive steps between the entries of ``alpha_trace``
    """

    def __init__(self, *args: Any, bias_z: float = 3.0, per_update: bool = False, trace_every: int = 1000, **kwargs: Any):
        self.bias_z = float(bias_z)
        self.per_update = bool(per_update)
        self.trace_every = int(trace_every)
        self.alpha_trace: list[dict[str, Any]] = []
        # Per position, the alphas summed since the last trace entry, then the count of updates the bias check fired
        self._alpha_sums: th.Tensor | None = None
        self._alpha_count = 0
        # The mix is the candidate's own: the flag would only change _sequence_min_q's default, which is not used
        kwargs["backprop_through_model"] = False
        super().__init__(*args, **kwargs)

    def mix_alpha(self, d0: th.Tensor, d1: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param d0: Per-sample gradients of the paper's loss with respect to the actions, shape (batch, J, action_dim)
        :param d1: The same of the through-the-model loss
        :return: alpha_j, shape (J,), and which positions failed the bias check, shape (J,) (with ``per_update``
            the same value at every position)
        """
        batch, positions = d0.shape[0], d0.shape[1]
        if self.per_update:
            # One "position" holding the whole sequence's gradient
            d0, d1 = d0.reshape(batch, 1, -1), d1.reshape(batch, 1, -1)
        var0 = d0.var(dim=0, unbiased=True).sum(dim=-1)
        var1 = d1.var(dim=0, unbiased=True).sum(dim=-1)
        alpha = var0 / (var0 + var1).clamp_min(th.finfo(var0.dtype).tiny)
        # Paired: the two gradients are of the same samples, so the difference's own spread is the test's
        difference = d1 - d0
        gap = difference.mean(dim=0).norm(dim=-1)
        biased = gap > self.bias_z * (difference.var(dim=0, unbiased=True).sum(dim=-1) / batch).sqrt()
        alpha = th.where(biased, th.zeros_like(alpha), alpha)
        return alpha.expand(positions), biased.expand(positions)

    def actor_loss(self, replay_data: Any, ent_coef: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        states = self.policy.encode(replay_data.observations)
        actions, log_prob = self._sample_sequences(states, replay_data.prev_actions, self.seq_len)
        leaf = actions.detach().requires_grad_(True)
        gradients, losses = [], []
        for through_model in (False, True):
            self.backprop_through_model = through_model
            try:
                q_values, alive = self._sequence_min_q(states.detach(), leaf)
            finally:
                self.backprop_through_model = False
            value_loss = -(alive * q_values).mean(dim=0).sum()
            losses.append(value_loss.detach())
            # The batch mean's gradient times the batch size: each row's own gradient
            gradients.append(th.autograd.grad(value_loss, leaf)[0] * actions.shape[0])
        d0, d1 = gradients
        state_path = d1 - d0
        alpha, biased = self.mix_alpha(d0, d1)
        self._record_alpha(alpha, biased, d0.mean(dim=0).norm(dim=-1), state_path.mean(dim=0).norm(dim=-1))
        mixed = (d0 + alpha.view(1, -1, 1) * state_path) / actions.shape[0]
        entropy_loss = (alive.detach() * ent_coef * log_prob).mean(dim=0).sum()
        surrogate = (actions * mixed.detach()).sum() + entropy_loss
        # The value reported is the paper's loss; the gradient is the mix's
        reported = losses[0] + entropy_loss.detach()
        return reported + surrogate - surrogate.detach(), log_prob

    def run_record(self) -> dict[str, Any]:
        """:return: What the harness adds to the run's JSON: the alpha trace (``benchmarks/diagnostics/alpha_trace.py``)"""
        return {"alpha_trace": self.alpha_trace}

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        super().train(gradient_steps, batch_size)
        if self.alpha_trace:
            self.logger.record("train/alpha_mean", float(np.mean(self.alpha_trace[-1]["alpha"])))

    def _record_alpha(self, alpha: th.Tensor, biased: th.Tensor, own_norm: th.Tensor, model_norm: th.Tensor) -> None:
        # Summed on the device: one transfer per trace entry, not per actor update
        row = th.cat(
            [alpha.detach().float(), own_norm.detach().float(), model_norm.detach().float(), biased.any().float()[None]]
        )
        self._alpha_sums = row + (0 if self._alpha_sums is None else self._alpha_sums)
        self._alpha_count += 1
        if not self.alpha_trace or self.num_timesteps - self.alpha_trace[-1]["step"] >= self.trace_every:
            *means, biased_share = (self._alpha_sums / self._alpha_count).tolist()
            n = len(alpha)
            self.alpha_trace.append(
                {
                    "step": self.num_timesteps,
                    "alpha": means[:n],
                    "own_norm": means[n : 2 * n],
                    "model_norm": means[2 * n :],
                    "biased_share": biased_share,
                }
            )
            self._alpha_sums, self._alpha_count = None, 0


CANDIDATES: dict[str, tuple[type[SRL], dict[str, Any]]] = {
    "share50": (ShareSRL, {"model_share": 0.5}),
    "dreamer": (DreamerSRL, {}),
    "ensemble3": (EnsembleSRL, {"n_models": 3}),
    "alphamix": (AlphaMixSRL, {}),
    "alphamix_update": (AlphaMixSRL, {"per_update": True}),
}
