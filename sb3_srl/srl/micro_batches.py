"""The actor update in micro-batches: the gradient of one pass over a minibatch, with the memory of a part of it."""

from collections.abc import Callable

import torch as th

from sb3_srl.srl.buffers import SequenceReplayBufferSamples


def split_samples(samples: SequenceReplayBufferSamples, rows: int) -> list[SequenceReplayBufferSamples]:
    """
    :param samples: A minibatch
    :param rows: Rows per part
    :return: The minibatch as consecutive parts of ``rows`` rows (the last may have fewer); views, no copies
    """
    parts = [None if column is None else column.split(rows) for column in samples]
    n_parts = len(parts[0])  # type: ignore[arg-type]
    return [
        SequenceReplayBufferSamples(*(None if column is None else column[k] for column in parts))  # type: ignore[arg-type]
        for k in range(n_parts)
    ]


def backward_in_parts(
    loss_fn: Callable[[SequenceReplayBufferSamples], tuple[th.Tensor, th.Tensor]],
    samples: SequenceReplayBufferSamples,
    rows: int,
) -> tuple[th.Tensor, th.Tensor]:
    """
    Back-propagate a loss that is a mean over the rows, part by part: each part's loss weighted by its share of the
    rows, so that the gradients accumulated sum to those of the whole minibatch.

    :param loss_fn: ``loss_fn(part)``: the loss, a mean over the part's rows, and per-row values to keep (log-probs)
    :param samples: The minibatch
    :param rows: Rows per part
    :return: The minibatch's loss and its per-row values, detached
    """
    batch = samples.observations.shape[0]
    total, kept = th.zeros((), device=samples.observations.device), []
    for part in split_samples(samples, rows):
        part_loss, part_values = loss_fn(part)
        part_loss = part_loss * (part_values.shape[0] / batch)
        part_loss.backward()
        total += part_loss.detach()
        kept.append(part_values.detach())
    return total, th.cat(kept)
