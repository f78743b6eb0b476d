"""The optimised training step computes what a plain, unoptimised step computes (to 1e-5)."""

import copy
import io
import weakref

import numpy as np
import pytest
import torch as th
from torch.nn import functional as F

from sb3_srl import SRL
from sb3_srl.common.gru_rollout import GRURolloutFunction, sample_sequence
from sb3_srl.common.min_q import min_q_values
from sb3_srl.srl import srl as srl_module
from tests.envs import CadenceEnv


def plain_actor_loss(model, data, ent_coef, noise=None):
    """Textbook version: one critic call per step of the sequence, critic weights not frozen, the whole batch at once."""
    actor = model.actor
    h = actor.encoder(actor.extract_features(data.observations, actor.features_extractor))
    action, state, loss = data.prev_actions, data.observations, 0.0
    log_probs = []
    for j in range(model.seq_len):
        h = actor.gru(action, h)
        mean = actor.mu(h)
        log_std = th.clamp(actor.log_std(h), -20, 2)
        gaussian = th.distributions.Normal(mean, log_std.exp())
        u = gaussian.rsample() if noise is None else mean + log_std.exp() * noise[j]
        action = th.tanh(u)
        log_prob = gaussian.log_prob(u).sum(1) - th.log(1 - action**2 + 1e-6).sum(1)
        q = th.min(th.cat(model.critic(state, action), dim=1), dim=1).values
        loss = loss + (ent_coef * log_prob - q).mean()
        log_probs.append(log_prob)
        with th.no_grad():
            state = model.dynamics_learner.dynamics_target(state, action)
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


@pytest.mark.parametrize("recompute", [False, True])
def test_actor_loss_and_gradients_match_plain_version(recompute):
    model = make_model(recompute_rollout=recompute)
    data = model.replay_buffer.sample(32)
    ent_coef = model._current_ent_coef()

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
    learner = ref.dynamics_learner
    dyn_loss = F.mse_loss(learner.dynamics(model_data.observations, model_data.actions), model_data.next_observations)
    learner.optimizer.zero_grad()
    dyn_loss.backward()
    learner.optimizer.step()
    with th.no_grad():
        for p, tp in zip(learner.dynamics.parameters(), learner.dynamics_target.parameters()):
            tp.mul_(1 - learner.tau).add_(learner.tau * p)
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
    for module in ("dynamics", "dynamics_target"):
        for a, b in zip(getattr(model.dynamics_learner, module).parameters(), getattr(learner, module).parameters()):
            th.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    th.testing.assert_close(model.log_ent_coef, ref.log_ent_coef, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.logger.name_to_value["train/critic_loss"], critic_loss.item(), rtol=1e-5)
    np.testing.assert_allclose(model.logger.name_to_value["train/actor_loss"], actor_loss.item(), rtol=1e-5)


def test_actor_micro_batches_match_one_pass_over_the_batch():
    """The actor update in micro-batches (12 + 12 + 8 rows) has the gradients and losses of one pass over all 32."""
    model = make_model()
    model.actor_micro_batch_size = 12
    reference = clone(model)
    data = model.replay_buffer.sample(32)
    ent_coef = model._current_ent_coef()
    th.manual_seed(0)
    actor_loss, ent_coef_loss = model._actor_step(data, ent_coef)

    # The noise the micro-batches drew: per part, one (rows, action_dim) draw per step
    th.manual_seed(0)
    draws = [[th.randn(rows, model.actor.action_dim) for _ in range(model.seq_len)] for rows in (12, 12, 8)]
    noise = th.stack([th.cat([part[j] for part in draws]) for j in range(model.seq_len)])
    ref_loss, ref_log_prob = plain_actor_loss(reference, data, ent_coef, noise)
    reference.actor.optimizer.zero_grad()
    ref_loss.backward()
    ref_ent_coef_loss = -(reference.log_ent_coef * (ref_log_prob.detach().mean(1) + reference.target_entropy)).mean()
    np.testing.assert_allclose(actor_loss.item(), ref_loss.item(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ent_coef_loss.item(), ref_ent_coef_loss.item(), rtol=1e-5, atol=1e-5)
    for param, ref in zip(model.actor.parameters(), reference.actor.parameters()):
        th.testing.assert_close(param.grad, ref.grad, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(
    "micro_batch_size, row_steps, passes", [(None, 40, 4), (None, 640, 1), (None, 1, 32), (10, 40, 4), (64, 40, 1)]
)
def test_actor_update_passes(monkeypatch, micro_batch_size, row_steps, passes):
    """On CPU, no setting means CPU_ACTOR_ROW_STEPS // seq_len rows per pass (at least 1); a setting wins."""
    monkeypatch.setattr(srl_module, "CPU_ACTOR_ROW_STEPS", row_steps)
    model = make_model()  # seq_len 5
    model.actor_micro_batch_size = micro_batch_size
    rows, actor_loss = [], model.actor_loss

    def counted(data, ent_coef):
        rows.append(len(data.observations))
        return actor_loss(data, ent_coef)

    monkeypatch.setattr(model, "actor_loss", counted)
    model._actor_step(model.replay_buffer.sample(32), model._current_ent_coef())
    assert len(rows) == passes and sum(rows) == 32


def test_default_actor_passes_by_device_and_seq_len():
    model = make_model()
    assert srl_module.CPU_ACTOR_ROW_STEPS == 2048
    for seq_len, rows in [(1, 2048), (4, 512), (8, 256), (16, 128), (30, 68), (4096, 1)]:
        model.seq_len = seq_len
        assert model._actor_micro_batch_rows(256) == rows
    model.device = th.device("cuda")  # only the rule is asked, nothing runs there
    assert model._actor_micro_batch_rows(256) == 256
    model.actor_micro_batch_size = 64
    assert model._actor_micro_batch_rows(256) == 64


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


def compare_rollouts(actor, dtype, rtol, atol, recompute):
    th.manual_seed(0)
    batch, steps = 6, 7
    h0 = th.randn(batch, actor.gru_hidden_size, dtype=dtype, requires_grad=True)
    prev = (th.rand(batch, actor.action_dim, dtype=dtype) * 2 - 1).requires_grad_(True)
    noise = th.randn(steps, batch, actor.action_dim, dtype=dtype)
    weights_a, weights_lp = th.randn(batch, steps, actor.action_dim, dtype=dtype), th.randn(batch, steps, dtype=dtype)
    inputs = (h0, prev, *actor.gru.parameters(), *actor.mu.parameters(), *actor.log_std.parameters())

    def loss(actions, log_prob):
        return (actions * weights_a).sum() + (log_prob * weights_lp).sum()

    actions, log_prob = sample_sequence(actor.gru, actor.mu, actor.log_std, h0, prev, noise, recompute)
    grads = th.autograd.grad(loss(actions, log_prob), inputs)
    ref_actions, ref_log_prob = step_by_step_rollout(actor, h0, prev, noise)
    ref_grads = th.autograd.grad(loss(ref_actions, ref_log_prob), inputs)
    th.testing.assert_close(actions, ref_actions, rtol=rtol, atol=atol)
    th.testing.assert_close(log_prob, ref_log_prob, rtol=rtol, atol=atol)
    for grad, ref in zip(grads, ref_grads):
        th.testing.assert_close(grad, ref, rtol=rtol, atol=atol)
    # only one of the two outputs used
    log_prob_only = sample_sequence(actor.gru, actor.mu, actor.log_std, h0, prev, noise, recompute)[1]
    (grad_h0,) = th.autograd.grad(log_prob_only.sum(), h0)
    (ref_h0,) = th.autograd.grad(step_by_step_rollout(actor, h0, prev, noise)[1].sum(), h0)
    th.testing.assert_close(grad_h0, ref_h0, rtol=rtol, atol=atol)
    return h0, prev, noise


@pytest.mark.parametrize("recompute", [False, True])
def test_rollout_node_matches_step_by_step_autograd(recompute):
    actor = make_model().actor
    compare_rollouts(actor, th.float32, rtol=1e-5, atol=1e-5, recompute=recompute)
    double = copy.deepcopy(actor).double()
    h0, prev, noise = compare_rollouts(double, th.float64, rtol=1e-9, atol=1e-9, recompute=recompute)
    params = (*double.gru.parameters(), *double.mu.parameters(), *double.log_std.parameters())
    assert th.autograd.gradcheck(lambda *args: GRURolloutFunction.apply(*args, recompute), (h0, prev, noise[:3], *params))
    # log-stds past the clamp bounds get no gradient there (tanh saturates, so only in double precision)
    with th.no_grad():
        double.log_std.bias[0] = 2.5
        double.log_std.bias[-1] = -21.0
    compare_rollouts(double, th.float64, rtol=1e-9, atol=1e-9, recompute=recompute)


def test_chunked_min_q_matches_one_critic_call():
    model = make_model()
    critic = model.critic
    th.manual_seed(1)
    states = th.randn(11, *model.observation_space.shape)
    actions = (th.rand(11, model.actor.action_dim) * 2 - 1).requires_grad_(True)
    weights = th.randn(11)
    value = min_q_values(critic, states, actions, chunk_rows=4)  # 3 chunks, the last one short
    (grad,) = th.autograd.grad((value * weights).sum(), actions)
    ref_value = th.min(th.cat(critic(states, actions), dim=1), dim=1).values
    (ref_grad,) = th.autograd.grad((ref_value * weights).sum(), actions)
    th.testing.assert_close(value, ref_value, rtol=1e-6, atol=1e-6)
    th.testing.assert_close(grad, ref_grad, rtol=1e-5, atol=1e-6)
    # the critic's weights get no gradient from it, although they require one
    critic.zero_grad(set_to_none=True)
    min_q_values(critic, states, actions, chunk_rows=4).sum().backward()
    assert all(p.requires_grad and p.grad is None for p in critic.parameters())
    with th.no_grad():
        th.testing.assert_close(min_q_values(critic, states, actions), ref_value)


@pytest.mark.parametrize("recompute", [False, True])
def test_actor_loss_graph_keeps_few_hidden_sized_tensors(recompute):
    """Memory: per step the graph keeps h, plus r|z, n and hidden n unless recomputed; no critic activations."""
    model = make_model(recompute_rollout=recompute)
    data = model.replay_buffer.sample(32)
    params = {p.untyped_storage().data_ptr() for module in (model.actor, model.critic) for p in module.parameters()}
    packed = []

    def pack(tensor):
        packed.append(weakref.ref(tensor))
        return tensor

    with th.autograd.graph.saved_tensors_hooks(pack, lambda tensor: tensor):
        loss, _ = model.actor_loss(data, model._current_ent_coef())
    # What the graph still holds (the critic's chunk graphs are gone once their dQ/da is taken)
    alive = {ref().untyped_storage().data_ptr(): ref().untyped_storage().nbytes() for ref in packed if ref() is not None}
    for ptr in params:
        alive.pop(ptr, None)
    hidden_bytes = 32 * model.actor.gru_hidden_size * 4
    critic_width = model.critic.q_networks[0][0].out_features
    assert 32 * model.seq_len * critic_width * 4 not in alive.values()  # no critic activations over all pairs
    # h_0..h_J and the encoder's hidden layer (< 2 units); without recompute also r|z (two units), n and the
    # candidate's hidden part of every step
    hidden_sized = sum(nbytes for nbytes in alive.values() if nbytes >= hidden_bytes)
    per_step = 1 if recompute else 5
    assert hidden_sized <= (per_step * model.seq_len + 3) * hidden_bytes
    loss.backward()


def test_recompute_rollout_is_saved_and_loaded():
    model = make_model(recompute_rollout=True)
    assert model.actor.recompute_rollout and model.policy.recompute_rollout
    copy_ = clone(model)
    assert copy_.actor.recompute_rollout and copy_.policy.recompute_rollout
    assert not make_model().actor.recompute_rollout
