"""The actor's critic term, min over the twin critics of Q(s, a), scored in chunks to bound its memory."""

import torch as th
from stable_baselines3.common.policies import ContinuousCritic

# Rows of (state, action) pairs per critic call. 256 rows x 256 units is 256 KB per activation: measured on
# SRL-16 (batch 256, benchmarks/actor_memory.py), 1,024-row chunks raised the run's peak RSS by 13-29 MB
# (glibc keeps the larger blocks) for an actor update between 3% slower and 10% faster; see docs/performance.md
CHUNK_ROWS = 256


def _min_q(critic: ContinuousCritic, states: th.Tensor, actions: th.Tensor) -> th.Tensor:
    return th.min(th.cat(critic(states, actions), dim=1), dim=1).values


class ChunkedMinQ(th.autograd.Function):
    """
    ``min_k Q_k(s, a)`` per row, differentiable with respect to the actions only.

    The forward pass scores the rows chunk by chunk and takes dQ/da of each chunk right away, so no
    critic graph outlives its chunk; the backward pass only scales the stored dQ/da. The critic's weights
    get no gradient (the actor loss must not train the critic), whether or not they require one, and the
    states get none either (they come from the dynamics model under ``no_grad``).
    """

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: th.autograd.function.FunctionCtx,
        actions: th.Tensor,
        states: th.Tensor,
        critic: ContinuousCritic,
        chunk_rows: int,
    ) -> th.Tensor:
        values, grads = [], []
        for start in range(0, actions.shape[0], chunk_rows):
            with th.enable_grad():
                chunk_actions = actions[start : start + chunk_rows].detach().requires_grad_(True)
                min_q = _min_q(critic, states[start : start + chunk_rows], chunk_actions)
                (grad,) = th.autograd.grad(min_q.sum(), chunk_actions)
            values.append(min_q.detach())
            grads.append(grad)
        ctx.save_for_backward(th.cat(grads))
        return th.cat(values)

    @staticmethod
    def backward(ctx: th.autograd.function.FunctionCtx, grad_min_q: th.Tensor) -> tuple[th.Tensor | None, ...]:  # type: ignore[override]
        (grad_actions,) = ctx.saved_tensors  # type: ignore[attr-defined]
        return grad_min_q.unsqueeze(1) * grad_actions, None, None, None


def min_q_values(critic: ContinuousCritic, states: th.Tensor, actions: th.Tensor, chunk_rows: int | None = None) -> th.Tensor:
    """
    :param critic: The twin critic
    :param states: States, shape (rows, *obs_shape), no gradient needed
    :param actions: Scaled actions, shape (rows, action_dim)
    :param chunk_rows: Rows per critic call (default: the module's ``CHUNK_ROWS``)
    :return: ``min_k Q_k(s, a)``, shape (rows,); differentiable with respect to ``actions`` when they require grad
    """
    if not (th.is_grad_enabled() and actions.requires_grad):
        return _min_q(critic, states, actions)
    return ChunkedMinQ.apply(actions, states, critic, CHUNK_ROWS if chunk_rows is None else chunk_rows)  # type: ignore[no-any-return]
