"""A GRU cell step with a hand-written backward pass that keeps less memory for the actor's rollout."""

import torch as th
from torch import nn


class GRUCellFunction(th.autograd.Function):
    """
    ``nn.GRUCell``'s maths (PyTorch's gate order r, z, n) as one autograd node.

    Autograd's graph of the composite cell keeps about seven hidden-sized tensors per step for the backward
    pass (among them the full 3 * hidden gate matrix); this node keeps four: r and z, n, and the hidden
    part of the candidate gate. The actor unrolls the cell ``seq_len`` times per actor update, so this is
    most of the rollout's memory.
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx,
        x: th.Tensor,
        h: th.Tensor,
        weight_ih: th.Tensor,
        weight_hh: th.Tensor,
        bias_ih: th.Tensor,
        bias_hh: th.Tensor,
    ) -> th.Tensor:
        hidden = h.shape[1]
        gates_x = th.addmm(bias_ih, x, weight_ih.t())
        # The candidate's hidden part is its own product so that it is saved without the r and z columns
        gates_h_rz = th.addmm(bias_hh[: 2 * hidden], h, weight_hh[: 2 * hidden].t())
        hidden_n = th.addmm(bias_hh[2 * hidden :], h, weight_hh[2 * hidden :].t())
        rz = (gates_x[:, : 2 * hidden] + gates_h_rz).sigmoid_()
        r, z = rz[:, :hidden], rz[:, hidden:]
        n = th.addcmul(gates_x[:, 2 * hidden :], r, hidden_n).tanh_()
        h_new = th.addcmul(n, z, h - n)  # (1 - z) * n + z * h
        ctx.save_for_backward(x, h, weight_ih, weight_hh, rz, n, hidden_n)
        return h_new

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad_h_new: th.Tensor) -> tuple[th.Tensor | None, ...]:  # type: ignore[override]
        x, h, weight_ih, weight_hh, rz, n, hidden_n = ctx.saved_tensors  # type: ignore[attr-defined]
        hidden = h.shape[1]
        r, z = rz[:, :hidden], rz[:, hidden:]
        grad_n_pre = grad_h_new * (1 - z) * (1 - n * n)
        grad_rz_pre = th.cat([grad_n_pre * hidden_n, grad_h_new * (h - n)], dim=1) * rz * (1 - rz)
        grad_gates_x = th.cat([grad_rz_pre, grad_n_pre], dim=1)
        grad_gates_h = th.cat([grad_rz_pre, grad_n_pre * r], dim=1)
        needs = ctx.needs_input_grad  # type: ignore[attr-defined]
        grad_x = grad_gates_x @ weight_ih if needs[0] else None
        grad_h = th.addmm(grad_h_new * z, grad_gates_h, weight_hh) if needs[1] else None
        grad_weight_ih = grad_gates_x.t() @ x if needs[2] else None
        grad_weight_hh = grad_gates_h.t() @ h if needs[3] else None
        grad_bias_ih = grad_gates_x.sum(dim=0) if needs[4] else None
        grad_bias_hh = grad_gates_h.sum(dim=0) if needs[5] else None
        return grad_x, grad_h, grad_weight_ih, grad_weight_hh, grad_bias_ih, grad_bias_hh


def gru_cell(cell: nn.GRUCell, x: th.Tensor, h: th.Tensor) -> th.Tensor:
    """
    One step of ``cell``: the lean autograd node when a gradient may be needed, the cell itself otherwise.

    :param cell: The GRU cell (with biases)
    :param x: Input, shape (batch, input_size)
    :param h: Hidden state, shape (batch, hidden_size)
    :return: The next hidden state
    """
    if not th.is_grad_enabled() or cell.bias_ih is None:
        return cell(x, h)
    return GRUCellFunction.apply(x, h, cell.weight_ih, cell.weight_hh, cell.bias_ih, cell.bias_hh)  # type: ignore[no-any-return]
