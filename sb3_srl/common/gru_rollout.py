"""The training-time GRU rollout of the sequence actor as one autograd node with a hand-written backward pass."""

import math

import torch as th
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN
from torch import nn

# Same epsilon as SB3's TanhBijector, so log-probs match SAC's
TANH_EPS = 1e-6
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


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
) -> None:
    """One GRU cell's gates, written into ``rz`` (sigmoid r|z), ``n`` (candidate) and ``hidden_n`` (W_hn h + b_hn)."""
    hidden = h.shape[1]
    # Straight into the outputs, no temporaries: this runs once per step, twice with recompute
    th.addmm(bias_hh[: 2 * hidden], h, weight_hh[: 2 * hidden].t(), out=rz)
    rz.addmm_(x, weight_ih[: 2 * hidden].t()).add_(bias_ih[: 2 * hidden]).sigmoid_()
    th.addmm(bias_hh[2 * hidden :], h, weight_hh[2 * hidden :].t(), out=hidden_n)
    th.addmm(bias_ih[2 * hidden :], x, weight_ih[2 * hidden :].t(), out=n)
    n.addcmul_(rz[:, :hidden], hidden_n).tanh_()


class GRURolloutFunction(th.autograd.Function):
    """
    J steps of ``h_j = GRUCell(a_{j-1}, h_{j-1})``, ``a_j = tanh(mu(h_j) + exp(clamp(log_std(h_j))) * noise_j)``
    and the squashed-Gaussian log-probability of each a_j, with the sampled a_j fed back (and differentiated
    through), exactly as the step-by-step loop of :meth:`~sb3_srl.srl.policies.SequenceActor.rollout`.

    Why one node: autograd's graph of the loop holds about seven hidden-sized tensors per step (among them
    the 3 * hidden gate matrix) in hundreds of small allocations, and accumulates the weight gradients
    step by step through separate additions. This node keeps five hidden-sized rows per step (h, r and z,
    n, the candidate's hidden part) in a few preallocated tensors and accumulates the weight gradients in
    place. Per step it runs only what the next step needs; the log-probs, and the parts of the heads'
    gradient that do not depend on the recurrence, are computed for all steps at once (on action-sized
    tensors a kernel's cost is its call, not its arithmetic). With ``recompute`` it keeps only h and
    recomputes the gates of each step in the backward pass (one more forward product per step: less
    memory, a slower backward). PyTorch's gate order (r, z, n) and clamp semantics (gradient passes at the
    bounds) are kept.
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
        recompute: bool,
    ) -> tuple[th.Tensor, th.Tensor]:
        n_steps, batch, action_dim = noise.shape
        hidden = h0.shape[1]
        # Both heads in one product per step: mean | raw log-std
        weight_heads = th.cat([weight_mu, weight_log_std])
        bias_heads = th.cat([bias_mu, bias_log_std])
        hs = h0.new_empty(n_steps + 1, batch, hidden)
        # The gates of every step for the backward pass, or of one step at a time when it recomputes them
        kept = 1 if recompute else n_steps
        rz = h0.new_empty(kept, batch, 2 * hidden)
        ns = h0.new_empty(kept, batch, hidden)
        hidden_ns = h0.new_empty(kept, batch, hidden)
        actions = h0.new_empty(n_steps + 1, batch, action_dim)
        heads = h0.new_empty(n_steps, batch, 2 * action_dim)
        hs[0] = h0
        actions[0] = prev_action
        # Only what feeds the next step runs per step; the log-probs follow for all steps at once
        for j in range(n_steps):
            h, k = hs[j], 0 if recompute else j
            _gates(h, actions[j], weight_ih, weight_hh, bias_ih, bias_hh, rz[k], ns[k], hidden_ns[k])
            n, z = ns[k], rz[k, :, hidden:]
            h_new = th.addcmul(n, z, h - n, out=hs[j + 1])  # (1 - z) * n + z * h
            head = th.addmm(bias_heads, h_new, weight_heads.t(), out=heads[j])
            std = head[:, action_dim:].clamp(LOG_STD_MIN, LOG_STD_MAX).exp()
            th.tanh(th.addcmul(head[:, :action_dim], std, noise[j]), out=actions[j + 1])
        log_std = heads[..., action_dim:].clamp(LOG_STD_MIN, LOG_STD_MAX)
        gaussian = (-0.5 * noise.pow(2) - log_std - HALF_LOG_2PI).sum(dim=2)
        log_prob = gaussian - th.log(1 - actions[1:].pow(2) + TANH_EPS).sum(dim=2)
        ctx.recompute = recompute  # type: ignore[attr-defined]
        gates = () if recompute else (rz, ns, hidden_ns)
        weights = (weight_ih, weight_hh, bias_ih, bias_hh, weight_heads)
        ctx.save_for_backward(noise, *weights, hs, actions, heads, *gates)
        # Batch first, as the actor returns them
        return actions[1:].transpose(0, 1).contiguous(), log_prob.t().contiguous()

    @staticmethod
    def backward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx, grad_actions: th.Tensor | None, grad_log_prob: th.Tensor | None
    ) -> tuple[th.Tensor | None, ...]:
        noise, weight_ih, weight_hh, bias_ih, bias_hh, weight_heads, hs, actions, heads, *gates = ctx.saved_tensors  # type: ignore[attr-defined]
        recompute = ctx.recompute  # type: ignore[attr-defined]
        n_steps, batch, action_dim = noise.shape
        hidden = hs.shape[2]
        # Everything of the heads and the log-prob that does not depend on the recurrent gradient, all steps
        # at once. a = tanh(u), u = mean + std * noise, log_prob = sum(-0.5 noise^2 - log_std - c)
        # - sum(log(1 - a^2 + eps)) with the noise held fixed
        sampled = actions[1:]
        one_minus_a2 = 1 - sampled.pow(2)
        raw = heads[..., action_dim:]
        in_bounds = (raw >= LOG_STD_MIN) & (raw <= LOG_STD_MAX)  # the clamp passes the gradient at the bounds
        grad_raw_per_u = noise * raw.clamp(LOG_STD_MIN, LOG_STD_MAX).exp() * in_bounds
        grad_action_direct = grad_actions.transpose(0, 1) if grad_actions is not None else th.zeros_like(sampled)
        grad_raw_direct = None
        if grad_log_prob is not None:
            grad_lp = grad_log_prob.t().unsqueeze(2)
            grad_action_direct = grad_action_direct + grad_lp * 2 * sampled / (one_minus_a2 + TANH_EPS)
            grad_raw_direct = grad_lp * in_bounds
        if recompute:  # one step's gates at a time
            gates = [hs.new_empty(1, batch, 2 * hidden), hs.new_empty(1, batch, hidden), hs.new_empty(1, batch, hidden)]
        rz_all, ns_all, hidden_ns_all = gates
        grad_weight_ih, grad_weight_hh = th.zeros_like(weight_ih), th.zeros_like(weight_hh)
        grad_bias_hh = hs.new_zeros(3 * hidden)
        grad_bias_in = hs.new_zeros(hidden)  # the input side's candidate part (its r|z part is the hidden side's)
        grad_heads = hs.new_empty(n_steps, batch, 2 * action_dim)  # d loss / d (mean | raw log-std), every step
        grad_h = hs.new_zeros(batch, hidden)
        grad_next_input = hs.new_zeros(batch, action_dim)  # d loss / d a_j through the GRU input of step j + 1
        grad_gates_h = hs.new_empty(batch, 3 * hidden)  # rewritten at every step
        for j in reversed(range(n_steps)):
            grad_u = th.add(grad_next_input, grad_action_direct[j], out=grad_heads[j, :, :action_dim]).mul_(one_minus_a2[j])
            grad_raw = th.mul(grad_u, grad_raw_per_u[j], out=grad_heads[j, :, action_dim:])
            if grad_raw_direct is not None:
                grad_raw.sub_(grad_raw_direct[j])
            grad_h = grad_h.addmm(grad_heads[j], weight_heads)
            # GRU cell of step j: h_new = n + z * (h - n), n = tanh(x_n + r * hidden_n), r|z = sigmoid(...)
            h, k = hs[j], 0 if recompute else j
            rz, n, hidden_n = rz_all[k], ns_all[k], hidden_ns_all[k]
            if recompute:
                _gates(h, actions[j], weight_ih, weight_hh, bias_ih, bias_hh, rz, n, hidden_n)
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
            grad_weight_hh.addmm_(grad_gates_h.t(), h)
            grad_weight_ih[: 2 * hidden].addmm_(grad_rz.t(), actions[j])
            grad_weight_ih[2 * hidden :].addmm_(grad_n_pre.t(), actions[j])
            grad_bias_hh += grad_gates_h.sum(dim=0)
            grad_bias_in += grad_n_pre.sum(dim=0)
            grad_next_input = th.addmm(grad_n_pre @ weight_ih[2 * hidden :], grad_rz, weight_ih[: 2 * hidden])
            grad_h = th.addmm(grad_h - grad_h_1mz, grad_gates_h, weight_hh)  # grad_h * z + ...
        # The heads' weights, every step in one product
        grad_heads_rows = grad_heads.view(-1, 2 * action_dim)
        grad_weight_heads = grad_heads_rows.t() @ hs[1:].reshape(-1, hidden)
        grad_bias_heads = grad_heads_rows.sum(dim=0)
        needs = ctx.needs_input_grad  # type: ignore[attr-defined]
        grads = (
            grad_h,
            grad_next_input,
            None,
            grad_weight_ih,
            grad_weight_hh,
            th.cat([grad_bias_hh[: 2 * hidden], grad_bias_in]),
            grad_bias_hh,
            grad_weight_heads[:action_dim],
            grad_bias_heads[:action_dim],
            grad_weight_heads[action_dim:],
            grad_bias_heads[action_dim:],
            None,
        )
        return tuple(grad if need else None for grad, need in zip(grads, needs))


def sample_sequence(
    gru: nn.GRUCell,
    mu: nn.Linear,
    log_std: nn.Linear,
    h0: th.Tensor,
    prev_action: th.Tensor,
    noise: th.Tensor,
    recompute: bool = False,
) -> tuple[th.Tensor, th.Tensor]:
    """
    :param gru: The actor's GRU cell
    :param mu: Mean head
    :param log_std: Log-std head (clamped to SB3's bounds)
    :param h0: Initial hidden state, shape (batch, hidden)
    :param prev_action: Scaled action before the decision, shape (batch, action_dim)
    :param noise: Standard normal noise, shape (n_actions, batch, action_dim)
    :param recompute: Keep only the hidden states for the backward pass and recompute the gates there
    :return: Scaled sampled actions (batch, n_actions, action_dim) and their log-probs (batch, n_actions)
    """
    return GRURolloutFunction.apply(  # type: ignore[no-any-return]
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
        recompute,
    )
