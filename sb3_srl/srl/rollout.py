"""The sequence actor's GRU rollout (sampled and deterministic) as one autograd node with a hand-written backward."""

import torch as th
from stable_baselines3.common.distributions import SquashedDiagGaussianDistribution
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch import nn

# SB3's epsilon in the tanh correction of the log-probability
TANH_EPSILON = SquashedDiagGaussianDistribution(1).epsilon


def squashed_log_prob(heads: th.Tensor, actions: th.Tensor, noise: th.Tensor) -> th.Tensor:
    """
    SB3's squashed-Gaussian log-probability of a rollout's actions, all steps at once.

    :param heads: Mean | raw log-std of every step, shape (n_actions, batch, 2 * action_dim)
    :param actions: The actions tanh(mean + std * noise), shape (n_actions, batch, action_dim)
    :param noise: Their standard normal noise, same shape
    :return: Log-probabilities, shape (n_actions, batch)
    """
    n_steps, batch, action_dim = noise.shape
    mean, log_std = heads[..., :action_dim].reshape(-1, action_dim), heads[..., action_dim:].reshape(-1, action_dim)
    distribution = SquashedDiagGaussianDistribution(action_dim)
    distribution.proba_distribution(mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX))
    gaussian_actions = mean + distribution.distribution.scale * noise.reshape(-1, action_dim)
    return distribution.log_prob(actions.reshape(-1, action_dim), gaussian_actions).view(n_steps, batch)


def head_gradient_terms(
    noise: th.Tensor,
    actions: th.Tensor,
    heads: th.Tensor,
    grad_actions: th.Tensor | None,
    grad_log_prob: th.Tensor | None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor, th.Tensor | None]:
    """
    Everything of the heads' and the log-prob's backward pass that does not depend on the recurrent gradient, all
    steps at once: a = tanh(u), u = mean + std * noise, log_prob = sum(-0.5 noise^2 - log_std - c)
    - sum(log(1 - a^2 + eps)) with the noise held fixed.

    :param noise: The rollout's noise, shape (n_actions, batch, action_dim)
    :param actions: Its actions, same shape
    :param heads: Mean | raw log-std of every step, shape (n_actions, batch, 2 * action_dim)
    :param grad_actions: Loss gradient of the actions as returned (batch first), or None
    :param grad_log_prob: Loss gradient of the log-probs as returned (batch first), or None
    :return: 1 - a^2; d raw log-std / d u (noise * std inside the clamp's bounds, where it passes the gradient, as
        PyTorch's clamp); the loss gradient reaching each a_j directly (through its log-prob's tanh correction
        too); the one reaching each raw log-std through the log-prob (None without ``grad_log_prob``). Step first.
    """
    action_dim = noise.shape[2]
    one_minus_a2 = 1 - actions.pow(2)
    raw = heads[..., action_dim:]
    in_bounds = (raw >= LOG_STD_MIN) & (raw <= LOG_STD_MAX)
    grad_raw_per_u = noise * raw.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * in_bounds
    grad_action_direct = grad_actions.transpose(0, 1) if grad_actions is not None else th.zeros_like(actions)
    grad_raw_direct = None
    if grad_log_prob is not None:
        grad_lp = grad_log_prob.t().unsqueeze(2)
        grad_action_direct = grad_action_direct + grad_lp * 2 * actions / (one_minus_a2 + TANH_EPSILON)
        grad_raw_direct = grad_lp * in_bounds
    return one_minus_a2, grad_raw_per_u, grad_action_direct, grad_raw_direct


def _gates(
    h: th.Tensor,
    x: th.Tensor,
    weight_ih: th.Tensor,
    weight_hh: th.Tensor,
    bias_ih: th.Tensor,
    bias_hh: th.Tensor,
    rz: th.Tensor,
    n: th.Tensor,
    hidden_n: th.Tensor,
    weight_hh_bf16: th.Tensor | None = None,
    h_bf16: th.Tensor | None = None,
) -> None:
    """
    One GRU cell's gates, written into ``rz`` (sigmoid r|z), ``n`` (candidate) and ``hidden_n`` (W_hn h + b_hn);
    with ``weight_hh_bf16`` the hidden-side product (the large one) takes bfloat16 inputs, its result float32,
    and ``h`` is first cast into ``h_bf16``, which the backward pass reuses.
    """
    hidden = h.shape[1]
    # Straight into the outputs, no temporaries: this runs once per step
    if weight_hh_bf16 is None or h_bf16 is None:  # both or neither: the node passes them together
        th.addmm(bias_hh[: 2 * hidden], h, weight_hh[: 2 * hidden].t(), out=rz)
        th.addmm(bias_hh[2 * hidden :], h, weight_hh[2 * hidden :].t(), out=hidden_n)
    else:
        hidden_side = th.mm(h_bf16.copy_(h), weight_hh_bf16.t())
        th.add(bias_hh[: 2 * hidden], hidden_side[:, : 2 * hidden], out=rz)
        th.add(bias_hh[2 * hidden :], hidden_side[:, 2 * hidden :], out=hidden_n)
    rz.addmm_(x, weight_ih[: 2 * hidden].t()).add_(bias_ih[: 2 * hidden]).sigmoid_()
    th.addmm(bias_ih[2 * hidden :], x, weight_ih[2 * hidden :].t(), out=n)
    n.addcmul_(rz[:, :hidden], hidden_n).tanh_()


def join_heads(
    weight_mu: th.Tensor, bias_mu: th.Tensor, weight_log_std: th.Tensor, bias_log_std: th.Tensor
) -> tuple[th.Tensor, th.Tensor]:
    """:return: Both heads as one layer (mean | raw log-std), for one product per step"""
    return th.cat([weight_mu, weight_log_std]), th.cat([bias_mu, bias_log_std])


def allocate_steps(h0: th.Tensor, prev_action: th.Tensor, noise: th.Tensor) -> tuple[th.Tensor, ...]:
    """
    The tensors a rollout node fills step by step and keeps for its backward pass, step first.

    :return: hidden states (h0 first), sigmoid gates r|z, candidates n, W_hn h + b_hn, actions (the previous action
        first) and heads (mean | raw log-std)
    """
    n_steps, batch, action_dim = noise.shape
    hidden = h0.shape[1]
    hs = h0.new_empty(n_steps + 1, batch, hidden)
    rz = h0.new_empty(n_steps, batch, 2 * hidden)
    ns = h0.new_empty(n_steps, batch, hidden)
    hidden_ns = h0.new_empty(n_steps, batch, hidden)
    actions = h0.new_empty(n_steps + 1, batch, action_dim)
    heads = h0.new_empty(n_steps, batch, 2 * action_dim)
    hs[0] = h0
    actions[0] = prev_action
    return hs, rz, ns, hidden_ns, actions, heads


def batch_first(actions: th.Tensor, log_prob: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
    """:return: A node's outputs as the actor returns them: actions (batch, n, action_dim), log-probs (batch, n)"""
    return actions[1:].transpose(0, 1).contiguous(), log_prob.t().contiguous()


def input_gradients(
    ctx: th.autograd.function.FunctionCtx,
    grad_h0: th.Tensor,
    grad_prev_action: th.Tensor,
    grad_weight_ih: th.Tensor,
    grad_weight_hh: th.Tensor,
    grad_bias_ih: th.Tensor,
    grad_bias_hh: th.Tensor,
    grad_heads: th.Tensor,
    hs: th.Tensor,
) -> tuple[th.Tensor | None, ...]:
    """
    :return: A node's backward result in the order of its inputs (``bf16, h0, prev_action, noise, *weights``), the
        heads' weight gradients of every step in one product, None where no gradient was asked for
    """
    action_dim, hidden = grad_heads.shape[2] // 2, hs.shape[2]
    grad_heads_rows = grad_heads.view(-1, 2 * action_dim)
    grad_weight_heads = grad_heads_rows.t() @ hs[1:].reshape(-1, hidden)
    grad_bias_heads = grad_heads_rows.sum(dim=0)
    grads = (
        None,
        grad_h0,
        grad_prev_action,
        None,
        grad_weight_ih,
        grad_weight_hh,
        grad_bias_ih,
        grad_bias_hh,
        grad_weight_heads[:action_dim],
        grad_bias_heads[:action_dim],
        grad_weight_heads[action_dim:],
        grad_bias_heads[action_dim:],
    )
    return tuple(grad if need else None for grad, need in zip(grads, ctx.needs_input_grad))  # type: ignore[attr-defined]


class GRURolloutFunction(th.autograd.Function):
    r"""
    J steps of the sequence actor, with the sampled a_j fed back and differentiated through::

        h_j = GRUCell(a_{j-1}, h_{j-1}),   [m_j | l_j] = heads(h_j),   s_j = exp(clamp(l_j, LOG_STD_MIN, LOG_STD_MAX))
        u_j = m_j + s_j * eps_j,           a_j = tanh(u_j)
        log pi_j = sum_d [-eps_j^2 / 2 - log s_j - log(2 pi) / 2] - sum_d log(1 - a_j^2 + 1e-6)

    (SB3's squashed diagonal Gaussian; the noise eps_j is an input, so zero noise is the deterministic
    rollout, mean actions fed back.) The backward pass runs the chain rule from the last step to the first.
    With g_a the loss gradient reaching a_j (directly, and through the GRU input of step j + 1) and g_lp
    the one reaching log pi_j: dL/du_j = (g_a + g_lp * 2 a_j / (1 - a_j^2 + 1e-6)) * (1 - a_j^2);
    dL/dm_j = dL/du_j; dL/dl_j = (dL/du_j * eps_j * s_j - g_lp) inside the clamp's bounds (its gradient
    passes at the bounds, as PyTorch's clamp). dL/dh_j collects heads^T [dL/dm_j | dL/dl_j] and the
    gradient from step j + 1. Through the cell (PyTorch's gate order r, z, n;
    h_j = (1 - z) * n + z * h_{j-1}, n = tanh(W_in a + b_in + r * (W_hn h + b_hn))): dL/dn = g_h (1 - z),
    dL/d(pre-n) = dL/dn (1 - n^2), dL/dz = g_h (h_{j-1} - n), dL/dr = dL/d(pre-n) * (W_hn h + b_hn), each
    sigmoid gate times s (1 - s); the weight gradients are these times the step's inputs, summed over steps.

    Why one node instead of the plain loop over ``nn.GRUCell``: autograd's graph of the loop keeps about
    seven hidden-sized tensors per step in hundreds of small allocations and accumulates the weight
    gradients through separate additions; this node keeps five hidden-sized rows per step in a few
    preallocated tensors, accumulates in place and computes the heads' non-recurrent terms for all steps at
    once, for a faster actor update (docs/performance.md). The tests check it against the plain loop.

    With ``bf16`` the three hidden-sized products of each step (W_hh h forward; W_hh^T g and the W_hh gradient
    backward, the latter for all steps in one product) take bfloat16 inputs and accumulate in float32;
    everything else (gates, heads, noise, log-probs) stays float32.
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
        n_steps, batch, action_dim = noise.shape
        weight_hh_bf16 = weight_hh.bfloat16() if bf16 else None
        hidden = h0.shape[1]
        weight_heads, bias_heads = join_heads(weight_mu, bias_mu, weight_log_std, bias_log_std)
        hs, rz, ns, hidden_ns, actions, heads = allocate_steps(h0, prev_action, noise)
        # With bf16, each step's h as the product's input, kept for the W_hh gradient
        hs_bf16 = h0.new_empty(n_steps, batch, hidden, dtype=th.bfloat16) if bf16 else h0.new_empty(0)
        # Only what feeds the next step runs per step; the log-probs follow for all steps at once
        for j in range(n_steps):
            h = hs[j]
            _gates(
                h,
                actions[j],
                weight_ih,
                weight_hh,
                bias_ih,
                bias_hh,
                rz[j],
                ns[j],
                hidden_ns[j],
                weight_hh_bf16,
                hs_bf16[j] if bf16 else None,
            )
            n, z = ns[j], rz[j, :, hidden:]
            h_new = th.addcmul(n, z, h - n, out=hs[j + 1])  # (1 - z) * n + z * h
            head = th.addmm(bias_heads, h_new, weight_heads.t(), out=heads[j])
            std = head[:, action_dim:].clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
            th.tanh(th.addcmul(head[:, :action_dim], std, noise[j]), out=actions[j + 1])
        log_prob = squashed_log_prob(heads, actions[1:], noise)
        weights = (weight_ih, weight_hh, bias_ih, bias_hh, weight_heads)
        ctx.save_for_backward(noise, *weights, hs, actions, heads, rz, ns, hidden_ns, hs_bf16)
        ctx.bf16 = bf16  # type: ignore[attr-defined]
        return batch_first(actions, log_prob)

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx, grad_actions: th.Tensor | None, grad_log_prob: th.Tensor | None
    ) -> tuple[th.Tensor | None, ...]:
        (
            noise,
            weight_ih,
            weight_hh,
            bias_ih,
            bias_hh,
            weight_heads,
            hs,
            actions,
            heads,
            rz_all,
            ns_all,
            hidden_ns_all,
            hs_bf16,
        ) = ctx.saved_tensors  # type: ignore[attr-defined]
        n_steps, batch, action_dim = noise.shape
        hidden = hs.shape[2]
        one_minus_a2, grad_raw_per_u, grad_action_direct, grad_raw_direct = head_gradient_terms(
            noise, actions[1:], heads, grad_actions, grad_log_prob
        )
        grad_weight_ih, grad_weight_hh = th.zeros_like(weight_ih), th.zeros_like(weight_hh)
        grad_bias_hh = hs.new_zeros(3 * hidden)
        grad_bias_in = hs.new_zeros(hidden)  # the input side's candidate part (its r|z part is the hidden side's)
        grad_heads = hs.new_empty(n_steps, batch, 2 * action_dim)  # d loss / d (mean | raw log-std), every step
        grad_h = hs.new_zeros(batch, hidden)
        grad_next_input = hs.new_zeros(batch, action_dim)  # d loss / d a_j through the GRU input of step j + 1
        bf16 = ctx.bf16  # type: ignore[attr-defined]
        weight_hh_bf16 = weight_hh.bfloat16() if bf16 else None
        # In bf16 the hidden-side gate gradients of every step are kept, cast once for the W_hh^T g product of
        # their step, for one W_hh-gradient product at the end
        grad_gates_bf16 = hs.new_empty(n_steps, batch, 3 * hidden, dtype=th.bfloat16) if bf16 else None
        grad_gates_h = hs.new_empty(batch, 3 * hidden)  # rewritten at every step
        for j in reversed(range(n_steps)):
            grad_u = th.add(grad_next_input, grad_action_direct[j], out=grad_heads[j, :, :action_dim]).mul_(one_minus_a2[j])
            grad_raw = th.mul(grad_u, grad_raw_per_u[j], out=grad_heads[j, :, action_dim:])
            if grad_raw_direct is not None:
                grad_raw.sub_(grad_raw_direct[j])
            grad_h = grad_h.addmm(grad_heads[j], weight_heads)
            # GRU cell of step j: h_new = n + z * (h - n), n = tanh(x_n + r * hidden_n), r|z = sigmoid(...)
            h = hs[j]
            rz, n, hidden_n = rz_all[j], ns_all[j], hidden_ns_all[j]
            r, z = rz[:, :hidden], rz[:, hidden:]
            grad_h_1mz = th.addcmul(grad_h, grad_h, z, value=-1)  # grad_h * (1 - z)
            grad_n_pre = th.addcmul(grad_h_1mz, grad_h_1mz * n, n, value=-1)  # * (1 - n^2)
            # Gradient of the hidden-side gates (h W_hh^T + b_hh); the input side shares its r|z part and
            # its candidate part is grad_n_pre itself (r multiplies only the hidden side)
            grad_rz = grad_gates_h[:, : 2 * hidden]
            th.mul(grad_n_pre, hidden_n, out=grad_rz[:, :hidden])
            th.mul(grad_h, h - n, out=grad_rz[:, hidden:])
            grad_rz.mul_(th.addcmul(rz, rz, rz, value=-1))  # sigmoid' = s (1 - s)
            th.mul(grad_n_pre, r, out=grad_gates_h[:, 2 * hidden :])
            if not bf16:
                grad_weight_hh.addmm_(grad_gates_h.t(), h)
            grad_weight_ih[: 2 * hidden].addmm_(grad_rz.t(), actions[j])
            grad_weight_ih[2 * hidden :].addmm_(grad_n_pre.t(), actions[j])
            grad_bias_hh += grad_gates_h.sum(dim=0)
            grad_bias_in += grad_n_pre.sum(dim=0)
            grad_next_input = th.addmm(grad_n_pre @ weight_ih[2 * hidden :], grad_rz, weight_ih[: 2 * hidden])
            if not bf16:
                grad_h = th.addmm(grad_h - grad_h_1mz, grad_gates_h, weight_hh)  # grad_h * z + ...
            else:
                assert grad_gates_bf16 is not None and weight_hh_bf16 is not None
                grad_h = (grad_h - grad_h_1mz).add_(th.mm(grad_gates_bf16[j].copy_(grad_gates_h), weight_hh_bf16))
        if grad_gates_bf16 is not None:
            grad_weight_hh = th.mm(grad_gates_bf16.view(-1, 3 * hidden).t(), hs_bf16.view(-1, hidden)).float()
        grad_bias_ih = th.cat([grad_bias_hh[: 2 * hidden], grad_bias_in])
        return input_gradients(
            ctx, grad_h, grad_next_input, grad_weight_ih, grad_weight_hh, grad_bias_ih, grad_bias_hh, grad_heads, hs
        )


def gru_rollout(
    gru: nn.GRUCell,
    mu: nn.Linear,
    log_std: nn.Linear,
    h0: th.Tensor,
    prev_action: th.Tensor,
    noise: th.Tensor,
    bf16: bool = False,
) -> tuple[th.Tensor, th.Tensor]:
    """
    :param gru: The actor's GRU cell
    :param mu: Mean head
    :param log_std: Log-std head (clamped to SB3's bounds)
    :param h0: Initial hidden state, shape (batch, hidden)
    :param prev_action: Scaled action before the decision, shape (batch, action_dim)
    :param noise: Standard normal noise, shape (n_actions, batch, action_dim); zeros for the deterministic rollout
    :param bf16: The hidden-side products in bfloat16 (fp32 accumulation), for ``precision="bf16"``
    :return: Scaled actions (batch, n_actions, action_dim) and their log-probs (batch, n_actions)
    """
    return GRURolloutFunction.apply(  # type: ignore[no-any-return]
        bf16,
        h0,
        prev_action,
        noise,
        gru.weight_ih,
        gru.weight_hh,
        gru.bias_ih,
        gru.bias_hh,
        mu.weight,
        mu.bias,
        log_std.weight,
        log_std.bias,
    )
