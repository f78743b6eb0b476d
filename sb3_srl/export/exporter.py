"""Export a trained SRL model's deterministic actor to ONNX or TorchScript, alone: no critic, no dynamics model."""

import copy
import importlib.util
import json
import os
import warnings
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces

from sb3_srl.common.utils import check_positive_int, check_writable_folder, load_vec_normalize
from sb3_srl.export.graphs import FirstStepGraph, NextStepGraph, SequenceGraph, _ActorGraph
from sb3_srl.srl import SRL
from sb3_srl.srl.checks import MAX_SEQ_LEN

FORMATS = ("onnx", "torchscript")


def _vec_normalize_stats(vec_normalize: Any, observation_space: spaces.Space) -> dict[str, Any]:
    """
    :param vec_normalize: None, a VecNormalize, or the path of its pickle (``VecNormalize.save``)
    :param observation_space: The model's, whose shape its statistics must have
    :return: The keyword arguments that bake its observation statistics into a graph
    """
    if vec_normalize is None:
        return {}
    vec_normalize = load_vec_normalize(vec_normalize, observation_space)
    if not vec_normalize.norm_obs:
        return {}
    return dict(
        obs_mean=vec_normalize.obs_rms.mean,
        obs_var=vec_normalize.obs_rms.var,
        clip_obs=vec_normalize.clip_obs,
        epsilon=vec_normalize.epsilon,
    )


def resolve_format(path: str, fmt: str | None) -> str:
    """
    :param path: The output file
    :param fmt: ``"onnx"``, ``"torchscript"``, or None to pick it from ``path``
    :return: The format: ``fmt`` where given, otherwise ONNX for a ``.onnx`` name and TorchScript for any other
    """
    if fmt is not None:
        return fmt
    return "onnx" if os.path.splitext(path)[1].lower() == ".onnx" else "torchscript"


def check_export_args(path: str, n_actions: int | None, fmt: str, seq_len: int) -> int:
    """
    The checks of :func:`export_actor`'s arguments, before anything is traced or written.

    :param path: The output file
    :param n_actions: K, or None for ``seq_len``
    :param fmt: ``"onnx"`` or ``"torchscript"``
    :param seq_len: The model's seq_len
    :return: K
    :raises ValueError: for an unknown format, a file name of the other format, a K out of range, or a folder that
        cannot be written
    :raises ImportError: for ONNX without the onnx package (torch's own error comes after the trace)
    """
    if fmt not in FORMATS:
        raise ValueError(f"Unknown format {fmt!r}: use one of {FORMATS}.")
    if fmt == "onnx" and importlib.util.find_spec("onnx") is None:
        raise ImportError("Exporting to ONNX needs onnx: pip install 'sb3-srl[export]' (or write TorchScript: actor.pt).")
    is_onnx = os.path.splitext(path)[1].lower() == ".onnx"
    if fmt == "onnx" and not is_onnx:
        raise ValueError(f"An ONNX graph goes to a .onnx file, got {path!r}: name it so, or export as torchscript.")
    if fmt == "torchscript" and is_onnx:
        raise ValueError(f"{path!r} names an ONNX file, but the format is torchscript: name it .pt, or export as onnx.")
    n_actions = seq_len if n_actions is None else check_positive_int("n_actions", n_actions)
    if n_actions > MAX_SEQ_LEN:
        raise ValueError(
            f"`n_actions` must be at most {MAX_SEQ_LEN} (the graph holds one GRU step per action), got {n_actions}."
        )
    if os.path.isdir(path):
        example = os.path.join(path, "actor.onnx" if fmt == "onnx" else "actor.pt")
        raise ValueError(f"{path} is a folder: give the file to write, e.g. {example}.")
    check_writable_folder(os.path.dirname(os.path.abspath(path)), "the output")
    return n_actions


def _check_model(model: Any) -> None:
    # Not "has predict_sequence": TempoRL and GPM have one too, and no SRL actor to export
    if not isinstance(model, SRL):
        raise TypeError(
            f"Only SRL models have a sequence actor to export, got {type(model).__name__}. For SB3's other "
            "algorithms, see SB3's export guide (https://stable-baselines3.readthedocs.io/en/master/guide/export.html)."
        )


def _example_inputs(graph: _ActorGraph, obs_dim: int, batch: int = 2) -> tuple[th.Tensor, th.Tensor]:
    observation = th.zeros(batch, obs_dim)
    prev_action = (graph.low + graph.half_range).expand(batch, -1).reshape(batch, *graph.action_shape).clone()
    return observation, prev_action


def _write(
    graph: _ActorGraph,
    inputs: tuple[th.Tensor, ...],
    input_names: list[str],
    output_names: list[str],
    path: str,
    fmt: str,
    metadata: dict[str, Any],
) -> str:
    graph.eval()
    if fmt == "torchscript":
        module = th.jit.trace(graph, inputs)
        th.jit.save(module, path, _extra_files={"sb3_srl.json": json.dumps(metadata)})
        return path
    dynamic = {name: {0: "batch"} for name in [*input_names, *output_names]}
    # The TorchScript-based exporter on purpose: it keeps the batch dynamic for these small fixed-K graphs,
    # where torch.export specialises a batch of one; its deprecation notice would only confuse users
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        th.onnx.export(
            graph, inputs, path, input_names=input_names, output_names=output_names, dynamic_axes=dynamic, dynamo=False
        )
    try:
        import onnx
    except ImportError:  # the metadata is a convenience for the runner; the graph is complete without it
        return path
    proto = onnx.load(path)
    for key, value in metadata.items():
        proto.metadata_props.add(key=key, value=json.dumps(value))
    onnx.save(proto, path)
    return path


def export_actor(
    model: Any,
    path: str,
    n_actions: int | None = None,
    fmt: str | None = None,
    vec_normalize: Any = None,
    steps: bool = False,
) -> list[str]:
    """
    Export the model's actor acting deterministically (mean actions fed back), with the tanh squashing, the
    rescaling to the action bounds and, if given, VecNormalize's
    observation normalisation inside the graph. The batch size is dynamic.

    :param model: A trained SRL model
    :param path: Output file of the sequence graph ``(observation, prev_action) -> actions``
    :param n_actions: K, the actions per call, fixed in the graph (default: the model's ``seq_len``)
    :param fmt: ``"onnx"`` or ``"torchscript"`` (default: from ``path``, ONNX for ``.onnx`` and TorchScript for any
        other name, as the CLI picks it)
    :param vec_normalize: A VecNormalize (or the path of its pickle) the model was trained with, to bake in
    :param steps: Also write the one-step graphs next to ``path``: ``*_first`` ``(observation, prev_action) ->
        (action, hidden)`` and ``*_next`` ``(hidden, prev_action) -> (action, hidden)``
    :return: The files written
    """
    _check_model(model)
    fmt = resolve_format(path, fmt)
    n_actions = check_export_args(path, n_actions, fmt, model.seq_len)
    # For inference: outputs that carry no autograd graph (TorchScript's would otherwise require grad)
    actor = copy.deepcopy(model.policy.actor).cpu().float().requires_grad_(False)
    stats = _vec_normalize_stats(vec_normalize, model.observation_space)
    obs_dim = int(np.prod(model.observation_space.shape))
    action_space = model.action_space
    metadata = {
        "n_actions": n_actions,
        "obs_dim": obs_dim,
        "action_shape": list(action_space.shape),
        "action_low": action_space.low.tolist(),
        "action_high": action_space.high.tolist(),
        "hidden_size": actor.gru_hidden_size,
        "seq_len": model.seq_len,
        "vec_normalize": bool(stats),
    }
    sequence = SequenceGraph(actor, action_space, n_actions, **stats)
    written = [
        _write(sequence, _example_inputs(sequence, obs_dim), ["observation", "prev_action"], ["actions"], path, fmt, metadata)
    ]
    if steps:
        stem, ext = os.path.splitext(path)
        first = FirstStepGraph(actor, action_space, **stats)
        observation, prev_action = _example_inputs(first, obs_dim)
        written.append(
            _write(
                first,
                (observation, prev_action),
                ["observation", "prev_action"],
                ["action", "hidden"],
                f"{stem}_first{ext}",
                fmt,
                metadata,
            )
        )
        following = NextStepGraph(actor, action_space, **stats)
        hidden = th.zeros(observation.shape[0], actor.gru_hidden_size)
        written.append(
            _write(
                following,
                (hidden, prev_action),
                ["hidden", "prev_action"],
                ["action", "hidden_out"],
                f"{stem}_next{ext}",
                fmt,
                metadata,
            )
        )
    return written
