"""bfloat16 mixed precision: the same training step to bf16's resolution, and a clear fallback where it is not native."""

import io

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC

from sb3_srl import SRL
from sb3_srl.baselines import MixedPrecisionSAC
from sb3_srl.common import precision as precision_module
from tests.envs import CadenceEnv

needs_bf16 = pytest.mark.skipif(not precision_module.bf16_supported(th.device("cpu")), reason="no native bf16 on this CPU")


def precision_copies(model, steps):
    """Train ``model`` a little, then the same model loaded at fp32 and at bf16, sharing its replay buffer."""
    model.learn(steps)
    buffer = io.BytesIO()
    model.save(buffer)
    copies = []
    for precision in ("fp32", "bf16"):
        buffer.seek(0)
        copy = type(model).load(buffer, precision=precision, device="cpu")
        copy.replay_buffer, _ = model.replay_buffer, copy.set_logger(model.logger)
        copies.append(copy)
    return copies


def clones(**kwargs):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=8, learning_starts=200, batch_size=128, seed=0, **kwargs)
    return precision_copies(model, 300)


@needs_bf16
def test_bf16_step_matches_fp32_to_bf16_resolution():
    """
    bf16 keeps 8 significant bits (relative rounding 2^-9, about 0.2%) of each product's inputs and accumulates in
    fp32. What is scale-free agrees to that resolution: the model's predictions and the Q-values to 1% of their
    size (rms), the actor loss (a sum of Q-values) to 1%, and gradients point the same way (cosine > 0.99; the
    relative error of a whole gradient, a sum of thousands of rounded terms, is a few percent). The model's loss is
    a small mean of squared errors e = prediction - next state, whose relative error is no measure of bf16's: a
    rounding d of the predictions moves mean(e^2) by at most 2 rms(e) rms(d) + rms(d)^2, the bound it is held to,
    with rms(d) measured on the same batch.
    """
    fp32, bf16 = clones()
    assert (fp32.precision, bf16.precision) == ("fp32", "bf16")
    data = fp32.replay_buffer.sample(128)
    ent_coef = th.exp(fp32.log_ent_coef.detach())
    results = []
    for model in (fp32, bf16):
        # The predictions first, while both copies hold the same weights
        with th.no_grad(), model._matmul_precision():
            q_values = th.cat(model.critic(data.observations, data.actions), dim=1).float()
            next_states = model.dynamics(data.observations, data.actions).float()
        th.manual_seed(0)
        model.actor.optimizer.zero_grad()
        actor_loss, _ = model.actor_loss(data, ent_coef)
        actor_loss.backward()
        critic_loss = model.critic_loss(data, ent_coef)
        dynamics_loss = model.dynamics_trainer.train_step(data)
        assert actor_loss.dtype == critic_loss.dtype == dynamics_loss.dtype == th.float32
        grads = [p.grad.clone() for p in model.actor.parameters()]
        results.append((actor_loss.item(), dynamics_loss.item(), grads, q_values, next_states))
    (a32, d32, g32, q32, s32), (a16, d16, g16, q16, s16) = results
    np.testing.assert_allclose(a16, a32, rtol=1e-2)
    for grad32, grad16 in zip(g32, g16):
        assert th.nn.functional.cosine_similarity(grad32.flatten(), grad16.flatten(), dim=0) > 0.99

    def rms(x: th.Tensor) -> float:
        return x.pow(2).mean().sqrt().item()

    for pred32, pred16 in [(q32, q16), (s32, s16)]:
        assert 0 < rms(pred16 - pred32) <= 1e-2 * rms(pred32)  # the bf16 products did run, at bf16's resolution
    error, rounding = d32**0.5, rms(s16 - s32)
    assert abs(d16 - d32) <= 2 * error * rounding + rounding**2, (d16, d32, error, rounding)
    # master weights and optimizer states stay fp32
    assert all(
        p.dtype == th.float32 for p in [*bf16.critic.parameters(), *bf16.dynamics.parameters(), *bf16.actor.parameters()]
    )
    bf16.train(gradient_steps=4, batch_size=128)  # a whole train() call runs


def test_bf16_falls_back_to_fp32_where_it_is_not_native(monkeypatch):
    monkeypatch.setattr(precision_module, "bf16_supported", lambda device: False)
    with pytest.warns(UserWarning, match="no native bfloat16 matrix products"):
        model = SRL("MlpSequencePolicy", CadenceEnv(), precision="bf16", policy_kwargs=dict(net_arch=[8], gru_hidden_size=8))
    assert model.precision == "fp32"


def test_bad_precision():
    with pytest.raises(ValueError, match="`precision` must be one of"):
        SRL("MlpSequencePolicy", CadenceEnv(), precision="fp16")


def sac_clones():
    model = MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", learning_starts=100, batch_size=128, seed=0, device="cpu")
    return precision_copies(model, 200)


@needs_bf16
def test_bf16_sac_matches_fp32_to_bf16_resolution():
    """The SAC baseline's bf16 products, against its fp32 ones, to the resolution justified above."""
    fp32, bf16 = sac_clones()
    assert (fp32.precision, bf16.precision) == ("fp32", "bf16")
    data = fp32.replay_buffer.sample(128)
    results = []
    for model in (fp32, bf16):
        model.policy.set_training_mode(True)  # as in SAC.train(); acting (eval mode) stays fp32, checked below
        th.manual_seed(0)
        actions, log_prob = model.actor.action_log_prob(data.observations)
        q_values = model.critic(data.observations, actions)
        assert log_prob.dtype == th.float32 and all(q.dtype == th.float32 for q in q_values)
        model.actor.optimizer.zero_grad()
        (0.2 * log_prob - th.min(*q_values)).mean().backward()
        results.append((log_prob.detach(), q_values[0].detach(), [p.grad.clone() for p in model.actor.parameters()]))
    (lp32, q32, g32), (lp16, q16, g16) = results
    assert not th.equal(q16, q32)  # the bf16 products did run
    with th.no_grad():  # and the target critic's too, which computes the TD targets
        targets = [model.critic_target(data.next_observations, data.actions)[0] for model in (fp32, bf16)]
    assert not th.equal(*targets) and targets[1].dtype == th.float32
    np.testing.assert_allclose(lp16.mean().item(), lp32.mean().item(), rtol=1e-2)
    np.testing.assert_allclose(q16.numpy(), q32.numpy(), rtol=2e-2, atol=2e-2)
    for grad32, grad16 in zip(g32, g16):
        assert th.nn.functional.cosine_similarity(grad32.flatten(), grad16.flatten(), dim=0) > 0.99
    bf16.train(gradient_steps=4, batch_size=128)  # SB3's whole train() runs, on fp32 master weights
    assert all(p.dtype == th.float32 for p in bf16.policy.parameters())
    for model in (fp32, bf16):
        model.policy.set_training_mode(False)
    bf16.policy.load_state_dict(fp32.policy.state_dict())
    with th.no_grad():
        assert th.equal(bf16.critic(data.observations, data.actions)[0], fp32.critic(data.observations, data.actions)[0])
        assert th.equal(
            bf16.critic_target(data.observations, data.actions)[0], fp32.critic_target(data.observations, data.actions)[0]
        )
        assert th.equal(bf16.actor(data.observations, deterministic=True), fp32.actor(data.observations, deterministic=True))


def test_sac_precision_option_save_load_and_fallback(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="`precision` must be one of"):
        MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", precision="fp16")
    with pytest.raises(ValueError, match="not with policy_kwargs"):
        MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(precision="bf16"))
    model = MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", device="cpu")
    model.save(tmp_path / "sac.zip")
    # fp32 is SB3 SAC: the same weights load into it
    SAC("MlpPolicy", "Pendulum-v1", device="cpu").policy.load_state_dict(model.policy.state_dict())
    monkeypatch.setattr(precision_module, "bf16_supported", lambda device: False)
    with pytest.warns(UserWarning, match="no native bfloat16 matrix products"):
        loaded = MixedPrecisionSAC.load(tmp_path / "sac.zip", precision="bf16", device="cpu")
    loaded.policy.set_training_mode(True)
    assert loaded.precision == loaded.policy.precision == loaded.critic_target.active_precision == "fp32"


def test_fp32_mixed_precision_sac_is_sb3_sac():
    weights = []
    for cls in (SAC, MixedPrecisionSAC):
        # One after the other: each seeds the global random streams when it is built
        model = cls("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=32, seed=3, device="cpu")
        model.learn(120)
        weights.append(model.policy.state_dict())
    for name, value in weights[0].items():
        assert th.equal(weights[1][name], value), name


@pytest.mark.parametrize("dtype", [th.float32, th.bfloat16])
def test_model_rollout_is_the_autocast_loop(dtype):
    """The weights cast once per sequence: bit for bit what autocast gives step by step, states and their gradients."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seed=0).dynamics_trainer.dynamics_target
    gen = th.Generator().manual_seed(0)
    observations = th.randn(64, 3, generator=gen)
    actions = (th.rand(64, 7, 1, generator=gen) * 2 - 1).requires_grad_(True)
    states = [observations]
    with th.autocast("cpu", dtype=th.bfloat16, enabled=dtype == th.bfloat16):
        for j in range(actions.shape[1]):
            states.append(model(states[-1], actions[:, j]).float())
    rolled = model.rollout(observations, actions, dtype)
    assert all(th.equal(a, b) for a, b in zip(rolled, states[1:]))
    grad_loop, grad_rolled = (th.autograd.grad(th.stack(s).sum(), actions)[0] for s in (states[1:], rolled))
    assert th.equal(grad_rolled, grad_loop)


def test_mixed_precision_sac_leaves_the_callers_policy_kwargs_alone(tmp_path):
    """A dict shared with SB3's SAC stays SB3's: MixedPrecisionSAC writes its precision into a copy."""
    shared = dict(net_arch=[32])
    MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=shared)
    assert shared == dict(net_arch=[32])
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=shared).save(tmp_path / "s.zip")
    assert "precision" not in SAC.load(tmp_path / "s.zip").policy_kwargs  # it loads: no stray precision
    assert MixedPrecisionSAC("MlpPolicy", "Pendulum-v1", policy_kwargs=shared).precision == "fp32"  # and again
