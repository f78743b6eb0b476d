"""SRL's ``rollout_kernel``: the fused CPU kernel trains as the PyTorch node does, and every way it can fail is clear."""

import io
import os
import time
import warnings

import numpy as np
import pytest
import torch as th

from sb3_srl import SRL
from sb3_srl.srl import fused_rollout
from tests.envs import CadenceEnv

SMALL = dict(policy_kwargs=dict(net_arch=dict(pi=[32], qf=[32, 32]), gru_hidden_size=24), dynamics_net_arch=(32,))


def kernels_or_skip() -> None:
    try:
        fused_rollout.load_kernels()
    except RuntimeError as error:
        pytest.skip(str(error))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_fused_and_torch_kernels_give_the_same_training_step(precision):
    """The same actor loss and gradients from either implementation, then a whole train() call with each."""
    kernels_or_skip()
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=6, learning_starts=0, batch_size=40, seed=1, **SMALL)
    model.learn(80)
    buffer = io.BytesIO()
    model.save(buffer)
    copies = []
    for kernel in ("torch", "fused"):
        buffer.seek(0)
        copy = SRL.load(buffer, rollout_kernel=kernel, precision=precision, device="cpu")
        copy.replay_buffer, _ = model.replay_buffer, copy.set_logger(model.logger)
        assert copy.actor.rollout_fused == (kernel == "fused")
        copies.append(copy)
    if copies[0].precision != precision:
        pytest.skip("no native bf16 on this CPU")
    data = model.replay_buffer.sample(40)
    ent_coef = copies[0]._current_ent_coef()
    results = []
    for copy in copies:
        th.manual_seed(0)
        copy.actor.optimizer.zero_grad()
        loss, log_prob = copy.actor_loss(data, ent_coef)
        loss.backward()
        results.append((loss.item(), log_prob.detach(), [p.grad.clone() for p in copy.actor.parameters()]))
    (loss_torch, lp_torch, grads_torch), (loss_fused, lp_fused, grads_fused) = results
    # fp32: the same maths to float32 rounding; bf16: the same bf16 products, summed in another order
    tolerance = 1e-5 if precision == "fp32" else 1e-3
    np.testing.assert_allclose(loss_fused, loss_torch, rtol=tolerance, atol=tolerance)
    th.testing.assert_close(lp_fused, lp_torch, rtol=tolerance, atol=tolerance)
    for grad, ref in zip(grads_fused, grads_torch):
        th.testing.assert_close(grad, ref, rtol=tolerance, atol=tolerance)
    for copy in copies:
        copy.train(gradient_steps=4, batch_size=40)


def test_auto_uses_the_kernel_on_cpu_and_the_setting_round_trips(tmp_path):
    model = SRL("MlpSequencePolicy", CadenceEnv(), rollout_kernel="torch", **SMALL)
    assert not model.actor.rollout_fused
    model.save(tmp_path / "torch.zip")
    loaded = SRL.load(tmp_path / "torch.zip")
    assert loaded.rollout_kernel == "torch" and not loaded.actor.rollout_fused
    # Models saved before the option load with its default
    del model.rollout_kernel
    model.save(tmp_path / "old.zip")
    kernels_or_skip()
    assert SRL.load(tmp_path / "old.zip").actor.rollout_fused
    assert SRL("MlpSequencePolicy", CadenceEnv(), **SMALL).actor.rollout_fused


def test_a_kernel_that_does_not_build_warns_on_auto_and_fails_on_fused(monkeypatch):
    from torch.utils import cpp_extension

    def no_compiler(**kwargs):
        raise FileNotFoundError("c++: not found")

    monkeypatch.setattr(cpp_extension, "load", no_compiler)
    monkeypatch.setattr(fused_rollout, "_fallback_warned", False)
    fused_rollout._build.cache_clear()
    try:
        with pytest.warns(UserWarning, match=r"c\+\+: not found.*PyTorch implementation"):
            model = SRL("MlpSequencePolicy", CadenceEnv(), **SMALL)
        assert not model.actor.rollout_fused
        model.learn(40)  # and trains with the PyTorch node
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # said once per process, not at every model
            assert not SRL("MlpSequencePolicy", CadenceEnv(), **SMALL).actor.rollout_fused
        with pytest.raises(RuntimeError, match=r"c\+\+: not found"):
            SRL("MlpSequencePolicy", CadenceEnv(), rollout_kernel="fused", **SMALL)
        # A model saved with "fused", loaded where the kernel does not build: the error, then the fix it names
        model.rollout_kernel = "fused"
        buffer = io.BytesIO()
        model.save(buffer)
        buffer.seek(0)
        with pytest.raises(RuntimeError, match=r"rollout_kernel='torch' \(to SRL\(\.\.\.\) or SRL\.load"):
            SRL.load(buffer)
        buffer.seek(0)
        assert not SRL.load(buffer, rollout_kernel="torch").actor.rollout_fused
    finally:
        # the next caller builds (or loads) the real one
        fused_rollout._build.cache_clear()


def test_the_build_error_names_the_fix(monkeypatch):
    from torch.utils import cpp_extension

    def no_compiler(**kwargs):
        raise FileNotFoundError("c++: not found")

    monkeypatch.setattr(cpp_extension, "load", no_compiler)
    fused_rollout._build.cache_clear()
    try:
        with pytest.raises(RuntimeError, match=r"c\+\+: not found.*C\+\+17 compiler.*rollout_kernel='torch'"):
            fused_rollout.load_kernels()
        # tried once per process: the same error again, without a second build
        monkeypatch.setattr(cpp_extension, "load", lambda **kwargs: pytest.fail("built twice"))
        with pytest.raises(RuntimeError, match=r"c\+\+: not found"):
            fused_rollout.load_kernels()
    finally:
        # the next caller builds (or loads) the real one
        fused_rollout._build.cache_clear()


def test_bad_rollout_kernel(tmp_path):
    with pytest.raises(ValueError, match="`rollout_kernel` must be one of"):
        SRL("MlpSequencePolicy", CadenceEnv(), rollout_kernel="cuda")
    SRL("MlpSequencePolicy", CadenceEnv(), rollout_kernel="torch", **SMALL).save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="`rollout_kernel` must be one of"):
        SRL.load(tmp_path / "m.zip", rollout_kernel=True)
    # The CPU kernel asked for on a GPU: checked before anything is built
    with pytest.raises(ValueError, match=r"rollout_kernel='fused' is the CPU kernel.*cuda"):
        fused_rollout.resolve_rollout_kernel("fused", th.device("cuda"))
    assert not fused_rollout.resolve_rollout_kernel("auto", th.device("cuda"))


def test_a_stale_build_lock_is_removed_and_a_fresh_one_kept(tmp_path, monkeypatch):
    """An interrupted first build leaves PyTorch's lock file, which would make every later run wait forever."""
    from torch.utils import cpp_extension

    monkeypatch.setattr(cpp_extension, "_get_build_directory", lambda name, verbose: str(tmp_path))
    lock = tmp_path / "lock"
    lock.write_text("")
    old = time.time() - 2 * fused_rollout.STALE_LOCK_S
    os.utime(lock, (old, old))
    with pytest.warns(UserWarning, match="interrupted build"):
        fused_rollout._remove_stale_lock("sb3_srl_rollout_cpu_test")
    assert not lock.exists()
    # A recent lock is a build in progress in another process: left alone
    lock.write_text("")
    fused_rollout._remove_stale_lock("sb3_srl_rollout_cpu_test")
    assert lock.exists()
