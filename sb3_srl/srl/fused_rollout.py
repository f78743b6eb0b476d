"""
The GRU rollout node with each step's elementwise work fused into one C++ pass per batch row (CPU, float32),
compiled on first use with the machine's compiler and cached, and the choice between it and the PyTorch node.
"""

import functools
import hashlib
import os
import platform
import time
import warnings
from pathlib import Path
from types import ModuleType

import torch as th
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

from sb3_srl.srl.rollout import gru_rollout, head_gradient_terms, squashed_log_prob

ROLLOUT_KERNELS = ("auto", "fused", "torch")
# The extension: the rollout steps, the frozen critic's passes and the module binding them (kernels.h declares them)
SOURCES = [Path(__file__).parent / "csrc" / name for name in ("gru_rollout_cpu.cpp", "frozen_mlp_cpu.cpp", "module.cpp")]
# Rows per chunk of the kernel's gradient sums (kGrainRows in the C++ source)
CHUNK_ROWS = 16
# A build takes about a minute; a lock file this old was left by one that did not finish
STALE_LOCK_S = 600
# "auto" says once per process that it falls back, not at every model it creates
_fallback_warned = False


def _cpu_key() -> str:
    # Compiled with -march=native: a build cached in a home directory shared by machines with other CPUs
    # (a cluster) must not be loaded there, so the extension's name carries the CPU's identity
    try:
        with open("/proc/cpuinfo") as f:
            ident = "".join(line for line in f if line.startswith(("flags", "model name")))
    except OSError:
        ident = platform.processor()
    return hashlib.sha1(f"{platform.machine()} {ident}".encode()).hexdigest()[:10]


def load_kernels(verbose: bool = False) -> ModuleType:
    """
    Compile (first call on a machine, about a minute; then cached under ``TORCH_EXTENSIONS_DIR`` or
    ``~/.cache/torch_extensions``) and load the fused CPU rollout kernels, once per process.

    :param verbose: Print the compiler's output
    :return: The extension module
    :raises RuntimeError: Where it cannot be built (no C++ compiler with OpenMP, no ninja), with the reason
    """
    result = _build(verbose)
    if isinstance(result, RuntimeError):
        raise result
    return result


@functools.cache
def _build(verbose: bool) -> ModuleType | RuntimeError:
    # The failure is kept too: a process that cannot build tries once, not at every model it creates
    from torch.utils import cpp_extension

    name = f"sb3_srl_rollout_cpu_{_cpu_key()}"
    _remove_stale_lock(name)
    flags = ["-O3", "-march=native", "-fopenmp"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        flags.append("-mprefer-vector-width=512")  # GCC's default 256 leaves half of AVX-512 unused; ignored below it
    try:
        return cpp_extension.load(
            name=name,
            sources=[str(source) for source in SOURCES],
            extra_cflags=flags,
            extra_ldflags=["-fopenmp"],
            verbose=verbose,
        )
    except Exception as error:  # the compiler's and ninja's failures come as several exception types
        return RuntimeError(
            f"Could not build sb3-srl's fused CPU rollout kernel ({type(error).__name__}: {error}). It needs a C++17 "
            "compiler with OpenMP (g++ or clang++; set CXX to choose) and ninja (`pip install sb3-srl[fused]`). "
            "Install them, or pass rollout_kernel='torch' (to SRL(...) or SRL.load(...)) to use the PyTorch implementation."
        )


def _remove_stale_lock(name: str) -> None:
    # PyTorch's loader waits for as long as a build's lock file exists; one left by an interrupted build (Ctrl-C
    # during the first compile) would make every later run wait forever
    from torch.utils.cpp_extension import _get_build_directory

    lock = Path(_get_build_directory(name, verbose=False)) / "lock"
    try:
        age = time.time() - lock.stat().st_mtime
    except OSError:
        return
    if age > STALE_LOCK_S:
        warnings.warn(f"Removing {lock}, left {age / 60:.0f} minutes ago by an interrupted build of the rollout kernel.")
        lock.unlink(missing_ok=True)


def resolve_rollout_kernel(rollout_kernel: str, device: th.device, verbose: int = 0) -> bool:
    """
    :param rollout_kernel: ``"auto"``, ``"fused"`` or ``"torch"``
    :param device: The training device
    :param verbose: SB3's verbosity: 1 or more says when the kernel is being built or loaded
    :return: Whether training rollouts use the fused CPU kernel: ``"fused"`` requires it (CPU, and it builds),
        ``"auto"`` uses it on CPU where it builds and otherwise warns and uses the PyTorch node, ``"torch"`` never
    """
    if rollout_kernel not in ROLLOUT_KERNELS:
        raise ValueError(f"`rollout_kernel` must be one of {ROLLOUT_KERNELS}, got {rollout_kernel!r}.")
    if rollout_kernel == "torch" or (rollout_kernel == "auto" and device.type != "cpu"):
        return False
    if device.type != "cpu":
        raise ValueError(
            f"rollout_kernel='fused' is the CPU kernel, but the model is on {device}: pass rollout_kernel='auto' (the "
            "PyTorch implementation off the CPU; to SRL(...) or SRL.load(...)) or device='cpu'."
        )
    if verbose >= 1 and _build.cache_info().currsize == 0:
        print(f"Loading the fused CPU rollout kernel (built once per machine, cached in {_extensions_dir()})")
    try:
        load_kernels()
    except RuntimeError as error:
        if rollout_kernel == "fused":
            raise
        global _fallback_warned
        if not _fallback_warned:
            warnings.warn(f"{error} Training with the PyTorch implementation, which is slower.", stacklevel=3)
            _fallback_warned = True
        return False
    return True


def _extensions_dir() -> str:
    from torch.utils.cpp_extension import _get_build_directory

    return os.path.dirname(_get_build_directory("sb3_srl", verbose=False))


class FusedGRURolloutFunction(th.autograd.Function):
    """
    :class:`~sb3_srl.srl.rollout.GRURolloutFunction`'s maths, with the elementwise work of each step (gates, new
    hidden state, heads and action forward; head and gate gradients backward, with the input weights' and the
    biases' gradients summed as it goes) in one compiled pass per batch row, and the hidden-side products in
    PyTorch (bfloat16 inputs with ``bf16``, as there). CPU, float32 tensors only.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx,
        h0: th.Tensor,
        prev_action: th.Tensor,
        noise: th.Tensor,
        weight_ih: th.Tensor,
        weight_hh: th.Tensor,
        bias_ih: th.Tensor,
        bias_hh: th.Tensor,
        weight_mu: th.Tensor,
        bias_mu: th.Tensor,
        weight_log_std: th.Tensor,
        bias_log_std: th.Tensor,
        bf16: bool = False,
    ) -> tuple[th.Tensor, th.Tensor]:
        kernels = load_kernels()
        n_steps, batch, action_dim = noise.shape
        hidden = h0.shape[1]
        noise = noise.contiguous()
        weight_heads = th.cat([weight_mu, weight_log_std])
        bias_heads = th.cat([bias_mu, bias_log_std])
        weight_ih_t = weight_ih.t().contiguous()
        bias_rz = bias_ih[: 2 * hidden] + bias_hh[: 2 * hidden]
        bias_hn, bias_in = bias_hh[2 * hidden :].contiguous(), bias_ih[2 * hidden :].contiguous()
        hs = h0.new_empty(n_steps + 1, batch, hidden)
        rz = h0.new_empty(n_steps, batch, 2 * hidden)
        ns = h0.new_empty(n_steps, batch, hidden)
        hidden_ns = h0.new_empty(n_steps, batch, hidden)
        actions = h0.new_empty(n_steps + 1, batch, action_dim)
        heads = h0.new_empty(n_steps, batch, 2 * action_dim)
        hs[0] = h0
        actions[0] = prev_action
        # The hidden-side product's inputs: h itself in fp32, a bfloat16 copy of it (written by the kernel) in bf16
        product_dtype = th.bfloat16 if bf16 else th.float32
        weight_hh_t = weight_hh.to(product_dtype).t()
        hs_product = h0.new_empty(n_steps + 1, batch, hidden, dtype=th.bfloat16) if bf16 else hs
        if bf16:
            hs_product[0] = h0
        gates_h = h0.new_empty(batch, 3 * hidden, dtype=product_dtype)
        # Per-step views made once: slicing inside the loop costs more than some of the kernels
        h_steps, product_steps, action_steps = hs.unbind(0), hs_product.unbind(0), actions.unbind(0)
        for j, (rz_j, n_j, hidden_n_j, heads_j, noise_j) in enumerate(
            zip(rz.unbind(0), ns.unbind(0), hidden_ns.unbind(0), heads.unbind(0), noise.unbind(0))
        ):
            th.mm(product_steps[j], weight_hh_t, out=gates_h)
            kernels.forward_step(
                gates_h,
                action_steps[j],
                weight_ih_t,
                bias_rz,
                bias_hn,
                bias_in,
                h_steps[j],
                weight_heads,
                bias_heads,
                noise_j,
                rz_j,
                n_j,
                hidden_n_j,
                h_steps[j + 1],
                product_steps[j + 1] if bf16 else None,
                heads_j,
                action_steps[j + 1],
                LOG_STD_MIN,
                LOG_STD_MAX,
            )
        log_prob = squashed_log_prob(heads, actions[1:], noise)
        ctx.save_for_backward(noise, weight_ih_t, weight_hh, weight_heads, hs, hs_product, actions, heads, rz, ns, hidden_ns)
        ctx.bf16 = bf16  # type: ignore[attr-defined]
        return actions[1:].transpose(0, 1).contiguous(), log_prob.t().contiguous()

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx, grad_actions: th.Tensor | None, grad_log_prob: th.Tensor | None
    ) -> tuple[th.Tensor | None, ...]:
        kernels = load_kernels()
        (
            noise,
            weight_ih_t,
            weight_hh,
            weight_heads,
            hs,
            hs_product,
            actions,
            heads,
            rz_all,
            ns_all,
            hidden_ns_all,
        ) = ctx.saved_tensors  # type: ignore[attr-defined]
        n_steps, batch, action_dim = noise.shape
        hidden = hs.shape[2]
        one_minus_a2, grad_raw_per_u, grad_action_direct, grad_raw_direct = head_gradient_terms(
            noise, actions[1:], heads, grad_actions, grad_log_prob
        )
        grad_action_direct = grad_action_direct.contiguous()
        raw_direct_steps = grad_raw_direct.contiguous().unbind(0) if grad_raw_direct is not None else [None] * n_steps
        product_dtype = th.bfloat16 if ctx.bf16 else th.float32  # type: ignore[attr-defined]
        weight_hh_product = weight_hh.to(product_dtype)
        grad_heads = hs.new_empty(n_steps, batch, 2 * action_dim)
        # Every step's hidden-side gate gradients, in the products' dtype, for one W_hh-gradient product at the end
        grad_gates = hs.new_empty(n_steps, batch, 3 * hidden, dtype=product_dtype)
        # Per chunk of rows: the gate gradients [r | z | hidden_n | n-pre] times (a_{j-1} | 1), summed over its rows
        sums = hs.new_zeros((batch + CHUNK_ROWS - 1) // CHUNK_ROWS, action_dim + 1, 4 * hidden)
        grad_h = hs.new_zeros(batch, hidden)
        grad_next_input = hs.new_zeros(batch, action_dim)
        steps = zip(
            grad_action_direct.unbind(0),
            one_minus_a2.unbind(0),
            grad_raw_per_u.unbind(0),
            raw_direct_steps,
            hs.unbind(0),
            rz_all.unbind(0),
            ns_all.unbind(0),
            hidden_ns_all.unbind(0),
            actions.unbind(0),
            grad_heads.unbind(0),
            grad_gates.unbind(0),
        )
        for step in reversed(list(steps)):
            grad_action_j, one_minus_a2_j, raw_per_u_j, raw_direct_j, h_j, rz_j, n_j, hidden_n_j, x_j, heads_j, gates_j = step
            kernels.backward_step(
                grad_h,
                grad_next_input,
                grad_action_j,
                one_minus_a2_j,
                raw_per_u_j,
                raw_direct_j,
                weight_heads,
                h_j,
                rz_j,
                n_j,
                hidden_n_j,
                x_j,
                weight_ih_t,
                heads_j,
                gates_j,
                sums,
            )
            if ctx.bf16:  # type: ignore[attr-defined]
                grad_h.add_(th.mm(gates_j, weight_hh_product))
            else:
                grad_h.addmm_(gates_j, weight_hh)
        grad_weight_hh = th.mm(grad_gates.view(-1, 3 * hidden).t(), hs_product[:n_steps].reshape(-1, hidden)).float()
        sums = sums.sum(dim=0)
        grad_weight_ih = th.cat([sums[:action_dim, : 2 * hidden], sums[:action_dim, 3 * hidden :]], dim=1).t().contiguous()
        grad_bias_hh = sums[action_dim, : 3 * hidden]
        grad_bias_ih = th.cat([sums[action_dim, : 2 * hidden], sums[action_dim, 3 * hidden :]])
        grad_heads_rows = grad_heads.view(-1, 2 * action_dim)
        grad_weight_heads = grad_heads_rows.t() @ hs[1:].reshape(-1, hidden)
        grad_bias_heads = grad_heads_rows.sum(dim=0)
        grads = (
            grad_h,
            grad_next_input,
            None,
            grad_weight_ih,
            grad_weight_hh,
            grad_bias_ih,
            grad_bias_hh,
            grad_weight_heads[:action_dim],
            grad_bias_heads[:action_dim],
            grad_weight_heads[action_dim:],
            grad_bias_heads[action_dim:],
            None,
        )
        return tuple(grad if need else None for grad, need in zip(grads, ctx.needs_input_grad))  # type: ignore[attr-defined]


#: :func:`~sb3_srl.srl.rollout.gru_rollout` through the fused CPU kernel (float32 CPU tensors)
fused_gru_rollout = functools.partial(gru_rollout, function=FusedGRURolloutFunction)
