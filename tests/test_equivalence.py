"""The optimised training step computes what a plain, unoptimised step computes (to 1e-5)."""

import copy
import functools
import io

import numpy as np
import pytest
import torch as th
from torch.nn import functional as F

from sb3_srl import SRL
from sb3_srl.common.precision import bf16_supported
from sb3_srl.srl.micro_batches import backward_in_parts
from sb3_srl.srl.rollout import GRURolloutFunction, gru_rollout
from tests.envs import CadenceEnv


def plain_actor_loss(model, data, ent_coef, noise=None, through_model=False):
    """
    Textbook version: one critic call per step of the sequence, critic weights not frozen, the whole batch at once;
    with a termination model, step j weighted by the product of 1 - P(terminated) over the model's states s~_1..s~_j.
    """
    actor = model.actor
    termination = model.dynamics_trainer.termination
    h = actor.encoder(actor.extract_features(data.observations, actor.features_extractor))
    action, state, loss = data.prev_actions, data.observations, 0.0
    alive = th.ones(data.observations.shape[0])
    log_probs = []
    for j in range(model.seq_len):
        if j > 0 and termination is not None:
            with th.no_grad():
                alive = alive * th.sigmoid(-termination(state))
        h = actor.gru(action, h)
        mean = actor.mu(h)
        log_std = th.clamp(actor.log_std(h), -20, 2)
        gaussian = th.distributions.Normal(mean, log_std.exp())
        u = gaussian.rsample() if noise is None else mean + log_std.exp() * noise[j]
        action = th.tanh(u)
        log_prob = gaussian.log_prob(u).sum(1) - th.log(1 - action**2 + 1e-6).sum(1)
        q = th.min(th.cat(model.critic(state, action), dim=1), dim=1).values
        loss = loss + (alive * (ent_coef * log_prob - q)).mean()
        log_probs.append(log_prob)
        with th.set_grad_enabled(through_model):
            state = model.dynamics_trainer.dynamics_target(state, action)
    return loss, th.stack(log_probs, 1)


def clone(model):
    """An independent copy of the model's networks and optimisers (save/load round trip), sharing its buffer."""
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    copy = SRL.load(buffer, device="cpu")
    copy.replay_buffer = model.replay_buffer
    copy.set_logger(model.logger)
    return copy


def make_model(**policy_kwargs):
    model = SRL(
        "MlpSequencePolicy",
        CadenceEnv(),
        seq_len=5,
        learning_starts=0,
        batch_size=32,
        seed=3,
        policy_kwargs=dict(net_arch=dict(pi=[32], qf=[32, 32]), gru_hidden_size=24, **policy_kwargs),
        dynamics_net_arch=(32,),
    )
    model.learn(64)  # a filled buffer and trained (non-initial) weights
    return model


def test_actor_loss_and_gradients_match_plain_version():
    model = make_model()
    data = model.replay_buffer.sample(32)
    ent_coef = th.exp(model.log_ent_coef.detach())

    th.manual_seed(0)
    loss, log_prob = model.actor_loss(data, ent_coef)
    model.actor.optimizer.zero_grad()
    loss.backward()
    grads = [p.grad.clone() for p in model.actor.parameters()]

    reference = clone(model)
    th.manual_seed(0)
    ref_loss, ref_log_prob = plain_actor_loss(reference, data, ent_coef)
    reference.actor.optimizer.zero_grad()
    ref_loss.backward()
    np.testing.assert_allclose(loss.item(), ref_loss.item(), rtol=1e-5, atol=1e-5)
    th.testing.assert_close(log_prob, ref_log_prob, rtol=1e-5, atol=1e-5)
    for grad, ref in zip(grads, reference.actor.parameters()):
        th.testing.assert_close(grad, ref.grad, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("action_dim, seq_len", [(2, 2), (2, 4), (3, 3), (3, 4)])
@pytest.mark.parametrize("through_model", [False, True])
def test_actor_gradient_matches_the_plain_loop_for_several_action_dims(action_dim, seq_len, through_model):
    """
    The actor gradient of either loss, through the real dynamics model, against the plain nn.GRUCell loop with
    autograd through that model: the through-the-model path has no defect where actions have several dimensions.
    """
    model = SRL(
        "MlpSequencePolicy",
        CadenceEnv(action_dim=action_dim),
        seq_len=seq_len,
        learning_starts=0,
        batch_size=16,
        seed=3,
        policy_kwargs=dict(net_arch=dict(pi=[16], qf=[16, 16]), gru_hidden_size=12),
        dynamics_net_arch=(16,),
        backprop_through_model=through_model,
    )
    model.learn(40)
    data = model.replay_buffer.sample(16)
    ent_coef = th.exp(model.log_ent_coef.detach())
    th.manual_seed(0)
    loss, _ = model.actor_loss(data, ent_coef)
    grads = th.autograd.grad(loss, list(model.actor.parameters()))
    th.manual_seed(0)
    noise = th.randn(seq_len, 16, action_dim)
    ref_loss, _ = plain_actor_loss(model, data, ent_coef, noise, through_model=through_model)
    ref_grads = th.autograd.grad(ref_loss, list(model.actor.parameters()))
    np.testing.assert_allclose(loss.item(), ref_loss.item(), rtol=1e-5, atol=1e-5)
    for grad, ref in zip(grads, ref_grads):
        th.testing.assert_close(grad, ref, rtol=1e-4, atol=1e-5)
    assert all(param.grad is None for param in model.dynamics_trainer.dynamics_target.parameters())


def test_training_step_matches_plain_sac_style_updates():
    """One full gradient step (critic, model, actor, alpha, targets) against a plain re-implementation."""
    model = make_model()
    reference = clone(model)
    model._n_updates = reference._n_updates = 0  # an actor step this time

    state = th.random.get_rng_state()
    np_state = np.random.get_state()
    model.train(gradient_steps=1, batch_size=32)

    th.random.set_rng_state(state)
    np.random.set_state(np_state)
    ref = reference
    data = ref.replay_buffer.sample(32)
    alpha = th.exp(ref.log_ent_coef.detach())
    with th.no_grad():
        next_actions, next_log_prob = ref.actor.rollout(data.next_observations, data.actions, 1, with_log_prob=True)
        next_q = th.min(th.cat(ref.critic_target(data.next_observations, next_actions[:, 0]), 1), 1, keepdim=True).values
        target = data.rewards + (1 - data.dones) * ref.gamma * (next_q - alpha * next_log_prob)
    critic_loss = 0.5 * sum(F.mse_loss(q, target) for q in ref.critic(data.observations, data.actions))
    ref.critic.optimizer.zero_grad()
    critic_loss.backward()
    ref.critic.optimizer.step()
    model_data = ref.replay_buffer.sample(32)
    learner = ref.dynamics_trainer
    dyn_loss = F.mse_loss(learner.dynamics(model_data.observations, model_data.actions), model_data.next_observations)
    learner.optimizer.zero_grad()
    dyn_loss.backward()
    learner.optimizer.step()
    with th.no_grad():
        for p, tp in zip(learner.dynamics.parameters(), learner.dynamics_target.parameters()):
            tp.mul_(1 - learner.tau).add_(learner.tau * p)
    # The default's termination classifier: one cross-entropy step on the same transitions
    logits = learner.termination(model_data.next_observations)
    termination_loss = F.binary_cross_entropy_with_logits(logits, model_data.dones.flatten())
    learner.termination_optimizer.zero_grad()
    termination_loss.backward()
    learner.termination_optimizer.step()
    actor_loss, log_prob = plain_actor_loss(ref, model_data, alpha)
    ref.actor.optimizer.zero_grad()
    actor_loss.backward()
    ref.actor.optimizer.step()
    alpha_loss = -(ref.log_ent_coef * (log_prob.detach().mean(1) + ref.target_entropy)).mean()
    ref.ent_coef_optimizer.zero_grad()
    alpha_loss.backward()
    ref.ent_coef_optimizer.step()
    with th.no_grad():
        for p, tp in zip(ref.critic.parameters(), ref.critic_target.parameters()):
            tp.mul_(1 - ref.tau).add_(ref.tau * p)

    for module in ("actor", "critic", "critic_target"):
        for a, b in zip(getattr(model, module).parameters(), getattr(ref, module).parameters()):
            th.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    for module in ("dynamics", "dynamics_target", "termination"):
        for a, b in zip(getattr(model.dynamics_trainer, module).parameters(), getattr(learner, module).parameters()):
            th.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(model.log_ent_coef, ref.log_ent_coef, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.logger.name_to_value["train/critic_loss"], critic_loss.item(), rtol=1e-5)
    np.testing.assert_allclose(model.logger.name_to_value["train/actor_loss"], actor_loss.item(), rtol=1e-5)


def test_actor_micro_batches_match_one_pass_over_the_batch():
    """The actor update in micro-batches (12 + 12 + 8 rows) has the gradients, loss and log-probs of one pass over all 32."""
    model = make_model()
    model.actor_micro_batch_size = 12
    reference = clone(model)
    data = model.replay_buffer.sample(32)
    ent_coef = th.exp(model.log_ent_coef.detach())
    th.manual_seed(0)
    model.actor.optimizer.zero_grad()
    actor_loss, log_prob = backward_in_parts(functools.partial(model.actor_loss, ent_coef=ent_coef), data, 12)

    # The noise the micro-batches drew: per part, one (rows, action_dim) draw per step
    th.manual_seed(0)
    draws = [[th.randn(rows, model.actor.action_dim) for _ in range(model.seq_len)] for rows in (12, 12, 8)]
    noise = th.stack([th.cat([part[j] for part in draws]) for j in range(model.seq_len)])
    ref_loss, ref_log_prob = plain_actor_loss(reference, data, ent_coef, noise)
    reference.actor.optimizer.zero_grad()
    ref_loss.backward()
    np.testing.assert_allclose(actor_loss.item(), ref_loss.item(), rtol=1e-5, atol=1e-5)
    th.testing.assert_close(log_prob, ref_log_prob.detach(), rtol=1e-5, atol=1e-5)  # what the entropy update reads
    for param, ref in zip(model.actor.parameters(), reference.actor.parameters()):
        th.testing.assert_close(param.grad, ref.grad, rtol=1e-5, atol=1e-5)


def step_by_step_rollout(actor, h, action, noise):
    """The loop the rollout node replaces, in autograd: nn.GRUCell, the heads, the squashed-Gaussian log-prob."""
    actions, log_probs = [], []
    for eps in noise:
        h = actor.gru(action, h)
        mean = actor.mu(h)
        log_std = th.clamp(actor.log_std(h), -20, 2)
        action = th.tanh(mean + log_std.exp() * eps)
        gaussian = (-0.5 * eps.pow(2) - log_std - 0.5 * np.log(2 * np.pi)).sum(1)
        log_probs.append(gaussian - th.log(1 - action.pow(2) + 1e-6).sum(1))
        actions.append(action)
    return th.stack(actions, 1), th.stack(log_probs, 1)


def compare_rollouts(actor, dtype, rtol, atol, deterministic=False, batch=6):
    th.manual_seed(0)
    steps = 7
    h0 = th.randn(batch, actor.gru_hidden_size, dtype=dtype, requires_grad=True)
    prev = (th.rand(batch, actor.action_dim, dtype=dtype) * 2 - 1).requires_grad_(True)
    noise = th.randn(steps, batch, actor.action_dim, dtype=dtype) * (0.0 if deterministic else 1.0)
    weights_a, weights_lp = th.randn(batch, steps, actor.action_dim, dtype=dtype), th.randn(batch, steps, dtype=dtype)
    inputs = (h0, prev, *actor.gru.parameters(), *actor.mu.parameters(), *actor.log_std.parameters())

    def loss(actions, log_prob):
        return (actions * weights_a).sum() + (log_prob * weights_lp).sum()

    actions, log_prob = gru_rollout(actor.gru, actor.mu, actor.log_std, h0, prev, noise)
    grads = th.autograd.grad(loss(actions, log_prob), inputs)
    ref_actions, ref_log_prob = step_by_step_rollout(actor, h0, prev, noise)
    ref_grads = th.autograd.grad(loss(ref_actions, ref_log_prob), inputs)
    th.testing.assert_close(actions, ref_actions, rtol=rtol, atol=atol)
    # SB3's log-prob recomputes the noise as (u - mean) / std, which rounds where std is far below |mean|
    th.testing.assert_close(log_prob, ref_log_prob, rtol=max(rtol, 1e-8), atol=max(atol, 1e-7))
    for grad, ref in zip(grads, ref_grads):
        th.testing.assert_close(grad, ref, rtol=rtol, atol=atol)
    # only one of the two outputs used
    log_prob_only = gru_rollout(actor.gru, actor.mu, actor.log_std, h0, prev, noise)[1]
    (grad_h0,) = th.autograd.grad(log_prob_only.sum(), h0)
    (ref_h0,) = th.autograd.grad(step_by_step_rollout(actor, h0, prev, noise)[1].sum(), h0)
    th.testing.assert_close(grad_h0, ref_h0, rtol=rtol, atol=atol)
    return h0, prev, noise


@pytest.mark.parametrize("deterministic", [False, True])
def test_rollout_node_matches_step_by_step_autograd(deterministic):
    actor = make_model().actor
    compare_rollouts(actor, th.float32, rtol=1e-5, atol=1e-5, deterministic=deterministic)
    double = copy.deepcopy(actor).double()
    h0, prev, noise = compare_rollouts(double, th.float64, rtol=1e-9, atol=1e-9, deterministic=deterministic)
    params = (*double.gru.parameters(), *double.mu.parameters(), *double.log_std.parameters())
    assert th.autograd.gradcheck(lambda *args: GRURolloutFunction.apply(False, *args), (h0, prev, noise[:3], *params))
    # log-stds past the clamp bounds get no gradient there (tanh saturates, so only in double precision)
    with th.no_grad():
        double.log_std.bias[0] = 2.5
        double.log_std.bias[-1] = -21.0
    compare_rollouts(double, th.float64, rtol=1e-9, atol=1e-9, deterministic=deterministic)


def test_deterministic_actions_are_the_plain_mean_loop():
    """Acting deterministically: nn.GRUCell fed back tanh(mean), any length."""
    model = make_model()
    actor = model.actor
    th.manual_seed(2)
    obs = th.randn(4, *model.observation_space.shape)
    prev = th.rand(4, actor.action_dim) * 2 - 1
    with th.no_grad():
        actions, _ = actor.rollout(obs, prev, 9, deterministic=True)
        h, action, reference = actor.encoder(obs), prev, []
        for _ in range(9):
            h = actor.gru(action, h)
            action = th.tanh(actor.mu(h))
            reference.append(action)
    th.testing.assert_close(actions, th.stack(reference, 1), rtol=1e-6, atol=1e-6)
    # with gradients the rollout node runs it (zero noise): the same actions
    differentiable, _ = actor.rollout(obs, prev, 9, deterministic=True)
    assert differentiable.requires_grad
    th.testing.assert_close(differentiable.detach(), actions, rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not bf16_supported(th.device("cpu")), reason="no native bf16 on this CPU")
def test_rollout_node_bf16_matches_fp32_loop_to_bf16_resolution():
    """bf16 hidden-side products: actions to about 1% (8 significant bits per input), gradients aligned (cosine)."""
    actor = make_model().actor
    th.manual_seed(0)
    batch, steps = 64, 16
    h0 = th.randn(batch, actor.gru_hidden_size, requires_grad=True)
    prev = (th.rand(batch, actor.action_dim) * 2 - 1).requires_grad_(True)
    noise = th.randn(steps, batch, actor.action_dim)
    weights_a, weights_lp = th.randn(batch, steps, actor.action_dim), th.randn(batch, steps)
    inputs = (h0, prev, *actor.gru.parameters(), *actor.mu.parameters(), *actor.log_std.parameters())
    results = []
    for outputs in (
        gru_rollout(actor.gru, actor.mu, actor.log_std, h0, prev, noise, bf16=True),
        step_by_step_rollout(actor, h0, prev, noise),
    ):
        actions, log_prob = outputs
        assert actions.dtype == log_prob.dtype == th.float32
        grads = th.autograd.grad((actions * weights_a).sum() + (log_prob * weights_lp).sum(), inputs)
        results.append((actions.detach(), log_prob.detach(), grads))
    (actions, log_prob, grads), (ref_actions, ref_log_prob, ref_grads) = results
    assert not th.equal(actions, ref_actions)  # the bf16 products did run
    th.testing.assert_close(actions, ref_actions, rtol=0, atol=2e-2)
    th.testing.assert_close(log_prob, ref_log_prob, rtol=2e-2, atol=5e-2)
    for grad, ref in zip(grads, ref_grads):
        assert grad.dtype == th.float32
        assert th.nn.functional.cosine_similarity(grad.flatten(), ref.flatten(), dim=0) > 0.99
