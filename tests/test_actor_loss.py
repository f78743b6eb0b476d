"""The temporal-recall actor loss against a value computed by hand."""

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from sb3_srl import SRL
from sb3_srl.srl.buffers import SequenceReplayBufferSamples
from tests.envs import CadenceEnv


class FixedModel(nn.Module):
    """s' = 0.9 s + 0.5 sum(a), with a parameter so we can check no gradient reaches it."""

    def __init__(self):
        super().__init__()
        self.scale = nn.Parameter(th.tensor(0.9))

    def forward(self, obs, actions):
        return self.scale * obs + 0.5 * actions.sum(dim=1, keepdim=True)

    def rollout(self, obs, actions, dtype=th.float32):
        # DynamicsModel's interface: the states along a sequence, each from the one before
        states = [obs]
        for j in range(actions.shape[1]):
            states.append(self(states[-1], actions[:, j]))
        return states[1:]


def by_hand_gru(x, h, cell: nn.GRUCell):
    # The GRU equations, written out (PyTorch's gate order: reset, update, new)
    w_ir, w_iz, w_in = cell.weight_ih.chunk(3)
    w_hr, w_hz, w_hn = cell.weight_hh.chunk(3)
    b_ir, b_iz, b_in = cell.bias_ih.chunk(3)
    b_hr, b_hz, b_hn = cell.bias_hh.chunk(3)
    r = th.sigmoid(x @ w_ir.T + b_ir + h @ w_hr.T + b_hr)
    z = th.sigmoid(x @ w_iz.T + b_iz + h @ w_hz.T + b_hz)
    n = th.tanh(x @ w_in.T + b_in + r * (h @ w_hn.T + b_hn))
    return (1 - z) * n + z * h


def by_hand_mlp(x, linears):
    for i, layer in enumerate(linears):
        x = F.linear(x, layer.weight, layer.bias)
        if i < len(linears) - 1:
            x = th.relu(x)
    return x


def tiny_model(seq_len, action_dim, **kwargs):
    return SRL(
        "MlpSequencePolicy",
        CadenceEnv(action_dim=action_dim),
        seq_len=seq_len,
        policy_kwargs=dict(net_arch=dict(pi=[6], qf=[7]), gru_hidden_size=4),
        dynamics_net_arch=(8,),
        seed=0,
        device="cpu",
        **kwargs,
    )


def test_actor_loss_by_hand():
    """The paper's loss (``termination_model=False``): every step of the sequence counts fully."""
    seq_len, batch, action_dim = 3, 5, 2
    model = tiny_model(seq_len, action_dim, termination_model=False)
    fixed = FixedModel()
    model.dynamics_trainer.dynamics_target = fixed
    gen = th.Generator().manual_seed(1)
    data = SequenceReplayBufferSamples(
        observations=th.randn(batch, 3, generator=gen),
        actions=th.rand(batch, action_dim, generator=gen) * 2 - 1,
        next_observations=th.randn(batch, 3, generator=gen),
        dones=th.zeros(batch, 1),
        rewards=th.zeros(batch, 1),
        prev_actions=th.rand(batch, action_dim, generator=gen) * 2 - 1,
    )
    alpha = th.tensor(0.37)

    th.manual_seed(123)
    loss, log_prob = model.actor_loss(data, alpha)
    loss.backward()

    # --- by hand ---
    actor, critic = model.actor, model.critic
    encoder = [m for m in actor.encoder if isinstance(m, nn.Linear)]
    q_nets = [[m for m in q if isinstance(m, nn.Linear)] for q in critic.q_networks]
    th.manual_seed(123)
    with th.no_grad():
        h = by_hand_mlp(data.observations, encoder)
        a = data.prev_actions
        s = data.observations
        expected, expected_log_probs = 0.0, []
        for _ in range(seq_len):
            h = by_hand_gru(a, h, actor.gru)
            mean = F.linear(h, actor.mu.weight, actor.mu.bias)
            log_std = F.linear(h, actor.log_std.weight, actor.log_std.bias).clamp(-20, 2)
            eps = th.randn(batch, action_dim)
            u = mean + log_std.exp() * eps
            a = th.tanh(u)
            logp = th.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(1) - th.log(1 - a**2 + 1e-6).sum(1)
            q = th.min(*[by_hand_mlp(th.cat([s, a], 1), net) for net in q_nets]).squeeze(1)
            expected += (alpha * logp - q).mean()
            expected_log_probs.append(logp)
            s = 0.9 * s + 0.5 * a.sum(1, keepdim=True)

    np.testing.assert_allclose(loss.item(), expected.item(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(log_prob.detach().numpy(), th.stack(expected_log_probs, 1).numpy(), rtol=1e-5, atol=1e-5)
    # no gradient through the model; the actor gets one
    assert fixed.scale.grad is None
    assert actor.gru.weight_hh.grad is not None and actor.gru.weight_hh.grad.abs().sum() > 0
    # the actor's update moves the actor only, and computes no gradient for the critic's weights
    critic.zero_grad(set_to_none=True)
    critic_before = [p.clone() for p in critic.parameters()]
    gru_before = actor.gru.weight_hh.clone()
    model.actor.optimizer.zero_grad()
    loss, _ = model.actor_loss(data, alpha)
    loss.backward()
    model.actor.optimizer.step()
    assert all(p.grad is None for p in critic.parameters())
    assert all(th.equal(a, b) for a, b in zip(critic_before, critic.parameters()))
    assert all(p.requires_grad for p in critic.parameters())
    assert not th.equal(gru_before, actor.gru.weight_hh)
    # Acting still plans seq_len actions per decision
    assert model.predict_sequence(np.zeros(3, dtype=np.float32)).shape == (seq_len, action_dim)


def test_policy_delay_and_entropy_target():
    model = SRL(
        "MlpSequencePolicy",
        CadenceEnv(),
        seq_len=2,
        policy_delay=3,
        learning_starts=0,
        batch_size=8,
        policy_kwargs=dict(net_arch=[8], gru_hidden_size=8),
        dynamics_net_arch=(8,),
        seed=0,
    )
    assert model.target_entropy == -2.0  # -d per primitive action
    model.learn(10)  # fills the buffer and runs 10 gradient steps (updates 0..9)
    actor_steps = []
    loss = model.actor_loss
    model.actor_loss = lambda data, ent_coef: actor_steps.append(model._n_updates) or loss(data, ent_coef)
    log_alpha = model.log_ent_coef.item()
    model.train(gradient_steps=7, batch_size=8)
    # global counter: updates 10..16, actor on those divisible by 3
    assert actor_steps == [12, 15]
    assert model.log_ent_coef.item() != log_alpha


def start_states(batch, action_dim):
    """A minibatch of which the actor loss reads only the states and previous actions (fixed seed)."""
    gen = th.Generator().manual_seed(1)
    observations, prev_actions = th.randn(batch, 3, generator=gen), th.rand(batch, action_dim, generator=gen) * 2 - 1
    return SequenceReplayBufferSamples(
        observations, th.zeros(batch, action_dim), th.zeros(batch, 3), th.zeros(batch, 1), th.zeros(batch, 1), prev_actions
    )


def test_backprop_through_model_by_hand():
    """With backprop_through_model the model's states keep the actions' gradient (model weights fixed)."""
    seq_len, batch, action_dim = 3, 5, 2
    grads = {}
    for through in (False, True):
        model = tiny_model(seq_len, action_dim, backprop_through_model=through, termination_model=False)
        model.dynamics_trainer.dynamics_target = FixedModel().requires_grad_(False)
        data = start_states(batch, action_dim)
        observations, prev_actions = data.observations, data.prev_actions
        alpha = th.tensor(0.37)
        th.manual_seed(123)
        loss, _ = model.actor_loss(data, alpha)
        grads[through] = th.autograd.grad(loss, list(model.actor.parameters()))
        # By hand, in autograd: the same sampled sequence, states with or without their graph
        th.manual_seed(123)
        actions, log_prob = model.actor.rollout(observations, prev_actions, seq_len, with_log_prob=True)
        states, expected = observations, 0.0
        for j in range(seq_len):
            q = th.min(*model.critic(states, actions[:, j])).squeeze(1)
            expected = expected + (alpha * log_prob[:, j] - q).mean()
            states = 0.9 * states + 0.5 * actions[:, j].sum(1, keepdim=True)
            states = states if through else states.detach()
        np.testing.assert_allclose(loss.item(), expected.item(), rtol=1e-5)
        for grad, ref in zip(grads[through], th.autograd.grad(expected, list(model.actor.parameters()))):
            th.testing.assert_close(grad, ref, rtol=1e-5, atol=1e-6)
    # Same loss value, another gradient
    assert any(not th.allclose(a, b) for a, b in zip(grads[False], grads[True]))


class FixedTermination(nn.Module):
    """Termination logit 3 * s[0]: a known P(terminated | s') for the by-hand loss."""

    def forward(self, obs):
        return 3.0 * obs[:, 0]


def test_termination_model_weights_the_loss_by_hand():
    """The default loss: step j's term is weighted by prod_{i=1..j} (1 - P(terminated at s~_i)), no gradient."""
    seq_len, batch, action_dim = 4, 5, 2
    model = tiny_model(seq_len, action_dim)
    assert model.termination_model
    model.dynamics_trainer.dynamics_target = FixedModel().requires_grad_(False)
    model.dynamics_trainer.termination = FixedTermination()
    data = start_states(batch, action_dim)
    observations, prev_actions = data.observations, data.prev_actions
    alpha = th.tensor(0.37)
    th.manual_seed(123)
    loss, _ = model.actor_loss(data, alpha)
    grads = th.autograd.grad(loss, list(model.actor.parameters()))
    th.manual_seed(123)
    actions, log_prob = model.actor.rollout(observations, prev_actions, seq_len, with_log_prob=True)
    states, alive, expected = observations, th.ones(batch), 0.0
    for j in range(seq_len):
        if j > 0:
            alive = alive * (1 - th.sigmoid(3.0 * states[:, 0]))
        q = th.min(*model.critic(states, actions[:, j])).squeeze(1)
        expected = expected + (alive * (alpha * log_prob[:, j] - q)).mean()
        states = (0.9 * states + 0.5 * actions[:, j].sum(1, keepdim=True)).detach()
    np.testing.assert_allclose(loss.item(), expected.item(), rtol=1e-5)
    for grad, ref in zip(grads, th.autograd.grad(expected, list(model.actor.parameters()))):
        th.testing.assert_close(grad, ref, rtol=1e-5, atol=1e-6)
    # Without a termination model every step counts fully: the paper's loss
    assert th.equal(model.dynamics_trainer.survival(th.zeros(2, 3, 3))[:, 0], th.ones(2))
    model.dynamics_trainer.termination = None
    assert th.equal(model.dynamics_trainer.survival(th.randn(2, 3, 3)), th.ones(2, 3))
