"""
The GRU rollout node with each step's elementwise work fused into one C++ pass per batch row (CPU, float32):
:class:`~sb3_srl.srl.rollout.GRURolloutFunction`'s maths and skeleton, its per-step work compiled.
"""

import functools

import torch as th
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN

from sb3_srl.srl.kernels.build import load_kernels
from sb3_srl.srl.rollout import (
    allocate_steps,
    batch_first,
    gru_rollout,
    head_gradient_terms,
    input_gradients,
    join_heads,
    squashed_log_prob,
)

# Rows per chunk of the kernel's gradient sums (kGrainRows in the C++ source)
CHUNK_ROWS = 16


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
        bf16: bool,
        h0: th.Tensor,
        prev_action: th.Tensor,
        noise: th.Tensor,
        *weights: th.Tensor,
    ) -> tuple[th.Tensor, th.Tensor]:
        weight_ih, weight_hh, bias_ih, bias_hh, weight_mu, bias_mu, weight_log_std, bias_log_std = weights
        kernels = load_kernels()
        n_steps, batch, action_dim = noise.shape
        hidden = h0.shape[1]
        noise = noise.contiguous()
        weight_heads, bias_heads = join_heads(weight_mu, bias_mu, weight_log_std, bias_log_std)
        weight_ih_t = weight_ih.t().contiguous()
        bias_rz = bias_ih[: 2 * hidden] + bias_hh[: 2 * hidden]
        bias_hn, bias_in = bias_hh[2 * hidden :].contiguous(), bias_ih[2 * hidden :].contiguous()
        hs, rz, ns, hidden_ns, actions, heads = allocate_steps(h0, prev_action, noise)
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
        return batch_first(actions, log_prob)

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
        return input_gradients(
            ctx, grad_h, grad_next_input, grad_weight_ih, grad_weight_hh, grad_bias_ih, grad_bias_hh, grad_heads, hs
        )


#: :func:`~sb3_srl.srl.rollout.gru_rollout` through the fused CPU kernel (float32 CPU tensors)
fused_gru_rollout = functools.partial(gru_rollout, function=FusedGRURolloutFunction)
