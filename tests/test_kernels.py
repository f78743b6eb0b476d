"""
The training kernels (``sb3_srl.srl.kernels``): the fused C++ rollout and frozen critic compute what PyTorch does,
nothing is built until training needs it, and every way a build can fail or wait is said clearly.
"""

import io
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import torch as th
from torch import nn

from sb3_srl import SRL, evaluate_fas
from sb3_srl.common import precision as precision_module
from sb3_srl.srl import kernels as kernels_module
from sb3_srl.srl.kernels import TrainingKernels, build
from sb3_srl.srl.kernels.frozen_critic import FrozenCriticFunction, frozen_critic_q, fusable_critic
from tests.conftest import SMALL
from tests.envs import CadenceEnv
from tests.test_equivalence import clone, make_model


def kernels_or_skip() -> None:
    try:
        build.load_kernels()
    except RuntimeError as error:
        pytest.skip(str(error))


@pytest.fixture
def no_build(monkeypatch):
    """Any attempt to build or load the extension fails the test."""
    monkeypatch.setattr(build, "_build", lambda verbose=False: pytest.fail("the extension was built or loaded"))
    monkeypatch.setattr(kernels_module, "load_kernels", lambda verbose=False: pytest.fail("the extension was loaded"))


@pytest.fixture
def broken_compiler(monkeypatch, tmp_path):
    """A machine whose compiler fails: the next build attempt fails with its error, said once per process."""
    from torch.utils import cpp_extension

    def no_compiler(**kwargs):
        raise FileNotFoundError("c++: not found")

    monkeypatch.setattr(cpp_extension, "load", no_compiler)
    monkeypatch.setattr(kernels_module, "_fallback_warned", False)
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))  # nothing cached there
    build._build.cache_clear()
    yield
    build._build.cache_clear()  # the next caller builds (or loads) the real one


def critic_of(qf: list[int], activation_fn: type[nn.Module] = nn.ReLU) -> nn.Module:
    model = SRL(
        "MlpSequencePolicy",
        "Pendulum-v1",
        policy_kwargs=dict(net_arch=dict(pi=[16], qf=qf), gru_hidden_size=8, activation_fn=activation_fn),
        dynamics_net_arch=(16,),
        seed=0,
        device="cpu",
    )
    return model.critic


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
    """ReLU MLPs only; anything else goes through autograd (the kernels check at every update)."""
    assert fusable_critic(critic_of([32, 32]))
    assert not fusable_critic(critic_of([32, 32], nn.Tanh))
    assert not fusable_critic(critic_of([]))  # a linear critic: no ReLU layer to fuse
    observations, actions = th.zeros(4, 3), th.zeros(4, 1)
    with pytest.raises(ValueError, match="ReLU MLPs on flat observations"):
        frozen_critic_q(critic_of([32, 32], nn.Tanh), observations, actions, th.float32)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_critic_q_is_the_same_either_way_and_trains_no_critic_weight(precision):
    kernels_or_skip()
    if precision == "bf16" and not precision_module.bf16_supported(th.device("cpu")):
        pytest.skip("no native bf16 on this CPU")
    critic = critic_of([32, 32])
    gen = th.Generator().manual_seed(0)
    observations = th.randn(64, 3, generator=gen, requires_grad=True)
    actions = (th.rand(64, 1, generator=gen) * 2 - 1).requires_grad_(True)
    results = []
    for kind in ("torch", "fused"):
        kernels = TrainingKernels(kind, th.device("cpu"), precision)
        kernels.prepare()
        assert kernels.fused == (kind == "fused")
        results.append(q_and_gradients(kernels.critic_q(critic, observations, actions).float(), observations, actions))
        assert all(param.grad is None and param.requires_grad for param in critic.parameters())
    tolerance = 1e-5 if precision == "fp32" else 5e-2
    for fused, reference in zip(*results):
        th.testing.assert_close(fused, reference, rtol=tolerance, atol=tolerance)


@pytest.mark.parametrize("backprop_through_model", [False, True])
def test_the_actor_update_takes_the_fused_critic_with_the_same_gradient(monkeypatch, backprop_through_model):
    kernels_or_skip()
    model = make_model()  # training_kernels "auto": the fused kernels on this CPU
    assert model.kernels.fused
    data = model.replay_buffer.sample(32)
    ent_coef = model._current_ent_coef()
    calls = []
    apply = FrozenCriticFunction.apply
    monkeypatch.setattr(FrozenCriticFunction, "apply", lambda *args: calls.append(1) or apply(*args))
    gradients = []
    for fused in (True, False):
        copy = clone(model)
        copy.backprop_through_model = backprop_through_model
        copy.kernels.prepare()
        monkeypatch.setattr(kernels_module, "fusable_critic", fusable_critic if fused else lambda critic: False)
        # The actor's gradients as the optimizer would get them
        params = list(copy.actor.parameters())
        monkeypatch.setattr(copy.actor.optimizer, "step", lambda ps=params: gradients.append([p.grad.clone() for p in ps]))
        th.manual_seed(0)
        copy._actor_step(data, ent_coef)
        # The critic's weights got no gradient and were never switched off
        assert all(param.grad is None and param.requires_grad for param in copy.critic.parameters())
    assert len(calls) == 1
    for fused_gradient, gradient in zip(*gradients):
        th.testing.assert_close(fused_gradient, gradient, rtol=1e-4, atol=1e-6)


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
        copy = SRL.load(buffer, training_kernels=kernel, precision=precision, device="cpu")
        copy.replay_buffer, _ = model.replay_buffer, copy.set_logger(model.logger)
        copy.kernels.prepare()
        assert copy.kernels.fused == (kernel == "fused")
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


def test_nothing_is_built_until_learn(tmp_path, no_build, monkeypatch):
    """Construction, save, load, acting, sequences and FAS never build or load the extension; learn() does, once."""
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=5, batch_size=8, **SMALL)
    model.save(tmp_path / "m.zip")
    loaded = SRL.load(tmp_path / "m.zip")
    obs = np.zeros(3, np.float32)
    loaded.predict(obs)
    loaded.predict(obs, deterministic=True)
    loaded.predict_sequence(obs, n_actions=5)
    evaluate_fas(loaded, CadenceEnv(), asls=(1, 2), n_eval_episodes=1, offset=10.0, max_reward=10.0)
    assert not loaded.kernels.fused
    monkeypatch.undo()  # from here on, building is allowed: learn() loads the kernels, once
    kernels_or_skip()
    calls, load = [], kernels_module.load_kernels
    monkeypatch.setattr(kernels_module, "load_kernels", lambda verbose=False: calls.append(1) or load(verbose))
    loaded.set_env(CadenceEnv())
    loaded.learn(20)
    loaded.learn(20, reset_num_timesteps=False)
    assert calls == [1] and loaded.kernels.fused


def test_training_kernels_round_trip_and_torch_never_builds(tmp_path, no_build):
    model = SRL("MlpSequencePolicy", CadenceEnv(), training_kernels="torch", learning_starts=5, batch_size=8, **SMALL)
    model.learn(20)
    model.save(tmp_path / "torch.zip")
    loaded = SRL.load(tmp_path / "torch.zip", env=CadenceEnv())
    assert loaded.training_kernels == "torch"
    loaded.learn(20)
    assert not loaded.kernels.fused


def test_a_kernel_that_does_not_build_warns_on_auto_and_fails_on_fused(broken_compiler):
    model = SRL("MlpSequencePolicy", CadenceEnv(), learning_starts=5, batch_size=8, **SMALL)
    with pytest.warns(UserWarning, match=r"c\+\+: not found.*PyTorch implementation"):
        model.learn(20)  # and trains with the PyTorch node
    assert not model.kernels.fused
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once per process, not at every model
        SRL("MlpSequencePolicy", CadenceEnv(), learning_starts=5, batch_size=8, **SMALL).learn(10)
    # "fused": loads and acts without the kernels; training says what failed and the fix
    model.training_kernels = "fused"
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    fused = SRL.load(buffer, env=CadenceEnv())
    fused.predict_sequence(np.zeros(3, np.float32))
    with pytest.raises(RuntimeError, match=r"training_kernels='torch' \(to SRL\(\.\.\.\) or SRL\.load"):
        fused.learn(10)
    buffer.seek(0)
    SRL.load(buffer, env=CadenceEnv(), training_kernels="torch").learn(10)


def test_the_build_error_names_the_fix(broken_compiler, monkeypatch, capsys):
    from torch.utils import cpp_extension

    with pytest.raises(RuntimeError, match=r"c\+\+: not found.*C\+\+17 compiler.*training_kernels='torch'"):
        build.load_kernels()
    assert "building the fused CPU training kernels" in capsys.readouterr().err  # said when it starts
    # tried once per process: the same error again, without a second build
    monkeypatch.setattr(cpp_extension, "load", lambda **kwargs: pytest.fail("built twice"))
    with pytest.raises(RuntimeError, match=r"c\+\+: not found"):
        build.load_kernels()


def test_bad_training_kernels(tmp_path):
    with pytest.raises(ValueError, match="`training_kernels` must be one of"):
        SRL("MlpSequencePolicy", CadenceEnv(), training_kernels="cuda")
    SRL("MlpSequencePolicy", CadenceEnv(), training_kernels="torch", **SMALL).save(tmp_path / "m.zip")
    with pytest.raises(ValueError, match="`training_kernels` must be one of"):
        SRL.load(tmp_path / "m.zip", training_kernels=True)
    # The CPU kernel asked for on a GPU: refused when the model is built, before anything is compiled
    with pytest.raises(ValueError, match=r"training_kernels='fused' is the CPU kernel.*cuda"):
        TrainingKernels("fused", th.device("cuda"))
    assert not TrainingKernels("auto", th.device("cuda")).fused


HOLD_THE_LOCK = """
import sys, time
from pathlib import Path
from sb3_srl.srl.kernels.build import _build_lock
with _build_lock(Path(sys.argv[1])):
    print("locked", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def test_a_lock_left_by_a_dead_build_is_removed_and_said(tmp_path, capsys):
    leftover = tmp_path / "lock"  # PyTorch's own lock file, as a killed build leaves it
    leftover.write_text("")
    with build._build_lock(tmp_path):
        pass
    assert not leftover.exists()
    assert f"removing {leftover}, left by a build of the kernels that did not finish" in capsys.readouterr().err


def test_a_live_build_is_waited_for_and_its_lock_kept(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", HOLD_THE_LOCK, str(tmp_path), "1.5"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        (tmp_path / "lock").write_text("")  # the live build's own PyTorch lock: not ours to take
        start = time.monotonic()
        with build._build_lock(tmp_path):
            waited = time.monotonic() - start
    finally:
        holder.wait(timeout=60)
    assert waited > 0.5
    assert "waiting for another process that is building the kernels" in capsys.readouterr().err


def test_a_killed_build_leaves_no_lock_that_blocks(tmp_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", HOLD_THE_LOCK, str(tmp_path), "60"], stdout=subprocess.PIPE, text=True)
    assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
    holder.kill()  # SIGKILL: no cleanup ran
    holder.wait(timeout=60)
    start = time.monotonic()
    with build._build_lock(tmp_path):
        assert time.monotonic() - start < 5


@pytest.mark.slow
def test_the_kernels_can_be_built_ahead_of_time():
    kernels_or_skip()
    run = subprocess.run([sys.executable, "-m", "sb3_srl.srl.kernels"], capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert f"fused CPU training kernels: {build.build_directory()}" in run.stdout


def install_at(root, monkeypatch, edit: str = ""):
    """The kernels' sources as another install of the package (another path) holds them, optionally edited."""
    source_dir = root / "csrc"
    source_dir.mkdir(parents=True)
    for path in build.SOURCE_DIR.iterdir():
        source_dir.joinpath(path.name).write_bytes(path.read_bytes() + edit.encode() * (path.name == "module.cpp"))
    monkeypatch.setattr(build, "SOURCE_DIR", source_dir)
    monkeypatch.setattr(build, "SOURCES", [source_dir / source.name for source in build.SOURCES])


def test_installs_at_other_paths_share_one_build_and_other_sources_get_their_own(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path / "extensions"))
    name = build.extension_name()
    install_at(tmp_path / "venv1", monkeypatch)
    folder = build.build_directory()
    staged = build._staged_sources(folder)
    # what the compiler is given lies in the build folder, whichever install asks
    assert [path.parent for path in staged] == [folder / "csrc"] * 3 and (folder / "csrc" / "kernels.h").is_file()
    assert [path.name for path in staged] == [source.name for source in build.SOURCES]
    mtimes = [path.stat().st_mtime_ns for path in staged]
    install_at(tmp_path / "venv2", monkeypatch)
    assert build.extension_name() == name and build.build_directory() == folder
    # unchanged copies are not rewritten, so that ninja has nothing to rebuild
    assert build._staged_sources(folder) == staged and [path.stat().st_mtime_ns for path in staged] == mtimes
    # another version of the sources builds beside it, never over it
    install_at(tmp_path / "venv3", monkeypatch, edit="// another version\n")
    assert build.extension_name() != name and build.build_directory() != folder
