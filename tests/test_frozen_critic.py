"""The actor update's frozen critic through the fused CPU passes: the same Q-values and input gradients as autograd."""

import pytest
import torch as th
from torch import nn

from sb3_srl import SRL
from sb3_srl.common import precision as precision_module
from sb3_srl.srl import frozen_critic, srl
from sb3_srl.srl.frozen_critic import frozen_critic_q, fusable_critic
from tests.test_equivalence import clone, make_model
from tests.test_rollout_kernel import kernels_or_skip


def critic_of(qf: list[int], activation_fn: type[nn.Module] = nn.ReLU) -> nn.Module:
    model = SRL(
        "MlpSequencePolicy",
        "Pendulum-v1",
        policy_kwargs=dict(net_arch=dict(pi=[16], qf=qf), gru_hidden_size=8, activation_fn=activation_fn),
        dynamics_net_arch=(16,),
        seed=0,
        device="cpu",
    )
    return model.critic.requires_grad_(False)


def q_and_gradients(q_values: th.Tensor, observations: th.Tensor, actions: th.Tensor) -> list[th.Tensor]:
    weights = th.linspace(-1, 1, q_values.numel()).view_as(q_values)
    return [q_values.detach(), *th.autograd.grad((q_values * weights).sum(), (observations, actions))]


def cosine(a: th.Tensor, b: th.Tensor) -> float:
    return th.nn.functional.cosine_similarity(a.flatten(), b.flatten(), dim=0).item()


@pytest.mark.parametrize("qf", [[32, 32], [24, 16, 8]])
def test_q_values_and_input_gradients_match_autograd(qf):
    """
    fp32: the same products and the same sums, to float32 rounding. bf16: like autocast, every product's inputs are
    rounded to 8 significant bits, and the bias is added after the product's output is rounded (autocast adds it
    before), so both land as far from fp32 as each other, a few percent on a gradient summed over many rounded
    terms, and point the same way (cosine > 0.99).
    """
    kernels_or_skip()
    critic = critic_of(qf)
    gen = th.Generator().manual_seed(0)
    observations = th.randn(512, 3, generator=gen, requires_grad=True)
    actions = (th.rand(512, 1, generator=gen) * 2 - 1).requires_grad_(True)
    reference = q_and_gradients(th.cat(critic(observations, actions), dim=1), observations, actions)
    fused = q_and_gradients(frozen_critic_q(critic, observations, actions, th.float32), observations, actions)
    for value, ref in zip(fused, reference):
        th.testing.assert_close(value, ref, rtol=1e-5, atol=1e-6)
    if not precision_module.bf16_supported(th.device("cpu")):
        return
    with th.autocast("cpu", dtype=th.bfloat16):
        autocast = q_and_gradients(th.cat(critic(observations, actions), dim=1).float(), observations, actions)
    fused_bf16 = q_and_gradients(frozen_critic_q(critic, observations, actions, th.bfloat16), observations, actions)
    for value, by_autocast, ref in zip(fused_bf16, autocast, reference):
        assert value.dtype == th.float32
        assert cosine(value, ref) > 0.99
        error, autocast_error = (value - ref).norm() / ref.norm(), (by_autocast - ref).norm() / ref.norm()
        assert error < 2 * autocast_error + 1e-3


def test_which_critics_the_passes_take():
    """ReLU MLPs with a frozen weight set only; anything else goes through autograd (SRL checks at every update)."""
    assert fusable_critic(critic_of([32, 32]))
    assert not fusable_critic(critic_of([32, 32], nn.Tanh))
    assert not fusable_critic(critic_of([]))  # a linear critic: no ReLU layer to fuse
    assert not fusable_critic(critic_of([32, 32]).requires_grad_(True))  # its weights' gradients would be lost
    observations, actions = th.zeros(4, 3), th.zeros(4, 1)
    with pytest.raises(ValueError, match="ReLU MLPs on flat observations with every weight frozen"):
        frozen_critic_q(critic_of([32, 32], nn.Tanh), observations, actions, th.float32)


@pytest.mark.parametrize("backprop_through_model", [False, True])
def test_the_actor_update_takes_the_fused_critic_with_the_same_gradient(monkeypatch, backprop_through_model):
    kernels_or_skip()
    model = make_model()  # rollout_kernel "auto": the fused kernels on this CPU
    assert model.actor.rollout_fused
    data = model.replay_buffer.sample(32)
    ent_coef = model._current_ent_coef()
    calls = []
    apply = frozen_critic.FrozenCriticFunction.apply
    monkeypatch.setattr(frozen_critic.FrozenCriticFunction, "apply", lambda *args: calls.append(1) or apply(*args))
    gradients = []
    for fused in (True, False):
        copy = clone(model)
        copy.backprop_through_model = backprop_through_model
        monkeypatch.setattr(srl, "fusable_critic", fusable_critic if fused else lambda critic: False)
        # The actor's gradients as the optimizer would get them
        params = list(copy.actor.parameters())
        monkeypatch.setattr(copy.actor.optimizer, "step", lambda ps=params: gradients.append([p.grad.clone() for p in ps]))
        th.manual_seed(0)
        copy._actor_step(data, ent_coef)
        # The critic's weights require gradients again after the update
        assert all(param.requires_grad for param in copy.critic.parameters())
    assert len(calls) == 1
    for fused_gradient, gradient in zip(*gradients):
        th.testing.assert_close(fused_gradient, gradient, rtol=1e-4, atol=1e-6)
