"""The actor-gradient candidates of benchmarks/candidates: the alpha-order mix against the two losses it mixes."""

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch as th

from sb3_srl import SRL
from tests.conftest import SMALL
from tests.envs import CadenceEnv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "diagnostics"))

from candidates import CANDIDATES, AlphaMixSRL


def actor_gradients(model, data, seed=3):
    """The actor's parameter gradients of one actor loss on ``data``, with the sampling noise drawn from ``seed``."""
    model.actor.optimizer.zero_grad()
    th.manual_seed(seed)
    loss, _ = model.actor_loss(data, th.tensor(0.1))
    loss.backward()
    return [p.grad.clone() for p in model.actor.parameters()], loss.detach()


def trained(cls, **kwargs):
    model = cls("MlpSequencePolicy", CadenceEnv(), seq_len=4, learning_starts=20, batch_size=32, seed=0, **SMALL, **kwargs)
    return model.learn(80)


@pytest.mark.parametrize("termination_model", [True, False])
def test_alpha_zero_and_one_are_the_two_losses_and_between_them_their_weighted_sum(termination_model):
    paper = trained(SRL, termination_model=termination_model)
    mix, through = (
        cls("MlpSequencePolicy", CadenceEnv(), seq_len=4, termination_model=termination_model, **SMALL, **kwargs)
        for cls, kwargs in [(AlphaMixSRL, {}), (SRL, {"backprop_through_model": True})]
    )
    for model in (mix, through):  # the trained model's weights: actor, critic, dynamics and termination models
        model.set_parameters(paper.get_parameters())
    np.random.seed(0)
    data = paper.replay_buffer.sample(32)
    g0, loss0 = actor_gradients(paper, data)
    g1, _ = actor_gradients(through, data)
    assert any(not th.allclose(a, b) for a, b in zip(g0, g1))
    for alpha, expected in [(0.0, g0), (1.0, g1), (0.3, [0.7 * a + 0.3 * b for a, b in zip(g0, g1)])]:
        mix.mix_alpha = lambda d0, d1, alpha=alpha: (th.full((4,), alpha), th.zeros(4, dtype=th.bool))
        gradients, loss = actor_gradients(mix, data)
        for got, want in zip(gradients, expected):
            th.testing.assert_close(got, want, rtol=1e-5, atol=1e-6)
        th.testing.assert_close(loss, loss0)  # the value it reports is the paper's loss


def test_alpha_weighs_each_gradient_by_its_inverse_variance_and_the_bias_check_falls_back():
    model = AlphaMixSRL("MlpSequencePolicy", CadenceEnv(), seq_len=2, **SMALL)
    gen = th.Generator().manual_seed(0)
    noise = th.randn(4000, 2, 2, generator=gen)
    d0 = 1.0 * noise
    d1 = 2.0 * th.randn(4000, 2, 2, generator=gen)  # four times the variance, the same mean (0)
    alpha, biased = model.mix_alpha(d0, d1)
    th.testing.assert_close(alpha, th.full((2,), 0.2), atol=0.02, rtol=0)
    assert not biased.any()
    d1[:, 1] += 1.0  # position 1: the through-the-model mean is off by far more than 3 standard errors
    alpha, biased = model.mix_alpha(d0, d1)
    assert biased.tolist() == [False, True] and alpha[1] == 0 and alpha[0] > 0


def test_per_update_alpha_pools_the_positions_variances_and_bias_check():
    model = AlphaMixSRL("MlpSequencePolicy", CadenceEnv(), seq_len=2, per_update=True, **SMALL)
    assert CANDIDATES["alphamix_update"] == (AlphaMixSRL, {"per_update": True})
    gen = th.Generator().manual_seed(0)
    d0 = th.randn(4000, 2, 2, generator=gen) * th.tensor([1.0, 3.0]).view(1, 2, 1)  # variances 1 and 9 per entry
    d1 = 2.0 * th.randn(4000, 2, 2, generator=gen)  # 4 at both positions
    alpha, biased = model.mix_alpha(d0, d1)
    # per position it would be 0.2 and 0.69; pooled, (2 + 18) / (2 + 18 + 8 + 8) at both
    th.testing.assert_close(alpha, th.full((2,), 20 / 36), atol=0.02, rtol=0)
    assert not biased.any()
    d1[:, 1] += 1.0  # one position's bias fails the whole sequence's check
    alpha, biased = model.mix_alpha(d0, d1)
    assert biased.tolist() == [True, True] and alpha.tolist() == [0.0, 0.0]


@pytest.mark.parametrize("per_update", [False, True])
def test_alpha_is_traced_over_training_and_saved(tmp_path, per_update):
    model = trained(AlphaMixSRL, trace_every=20, per_update=per_update)
    assert CANDIDATES["alphamix"][0] is AlphaMixSRL
    trace = model.alpha_trace
    assert len(trace) >= 2 and all(len(entry["alpha"]) == 4 for entry in trace)
    if per_update:  # one alpha for the whole sequence, in every update and so in every mean
        assert all(np.allclose(entry["alpha"], entry["alpha"][0]) for entry in trace)
    assert all(0.0 <= a <= 1.0 for entry in trace for a in entry["alpha"]) and 0 <= trace[-1]["biased_share"] <= 1
    # The state-path terms reach every action but the last, whose own Q is the only term that depends on it
    for entry in trace:
        assert len(entry["own_norm"]) == len(entry["model_norm"]) == 4 and min(entry["own_norm"]) > 0
        assert min(entry["model_norm"][:-1]) > 0 and entry["model_norm"][-1] < 1e-6 * entry["own_norm"][-1]
    model.save(tmp_path / "mix")
    assert AlphaMixSRL.load(tmp_path / "mix").alpha_trace == trace


@pytest.mark.slow
def test_the_harness_keeps_the_alpha_trace_and_the_diagnostic_draws_it(tmp_path, capsys):
    import alpha_trace
    import reproduce

    from tests.test_reproduce import tiny_spec

    spec = replace(
        tiny_spec(tmp_path), algo="srl", j=2, budget=200, eval_freq=100, candidate="alphamix", srl_kwargs={"batch_size": 16}
    )
    (path,) = reproduce.train_and_evaluate(spec)
    trace = json.loads(Path(path).read_text())["alpha_trace"]
    assert trace and all(len(entry["alpha"]) == 2 and 0 <= min(entry["alpha"]) <= max(entry["alpha"]) <= 1 for entry in trace)
    alpha_trace.main([str(tmp_path)])
    out = capsys.readouterr().out
    means, _, ratio = alpha_trace.late_means(trace)
    assert f"srl-2-alphamix-s0: j = 0..1: {means[0]:.2f} {means[1]:.2f};" in out
    assert f"norm ratio: {ratio[0]:.2g} {ratio[1]:.2g}" in out and ratio[0] > 0 and ratio[1] < 1e-6
    assert (tmp_path / "alpha_trace.png").read_bytes().startswith(b"\x89PNG")
    with pytest.raises(SystemExit, match=r"No run in .* has an alpha trace"):
        alpha_trace.main([str(tmp_path / "models")])


def test_an_unknown_candidate_is_a_usage_error_that_lists_them(tmp_path):
    import subprocess

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "reproduce.py"
    argv = [sys.executable, str(script), "run", *"--env Pendulum-v1 --algos srl --js 4 --candidate alphamx".split()]
    run = subprocess.run([*argv, "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "--candidate 'alphamx' is not one of" in run.stderr
    assert all(name in run.stderr for name in CANDIDATES) and not list(tmp_path.iterdir())
