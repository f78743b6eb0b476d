"""Running an exported sequence actor with onnxruntime, with the input checks a controller needs."""

import json
from typing import Any

import numpy as np


class OnnxSequenceActor:
    """
    An exported sequence graph (``python -m sb3_srl.export``) in onnxruntime: ``actor(observation, prev_action)``
    gives the K actions of a decision in env units, shape (batch, K, *action_shape); an unbatched observation
    gives (K, *action_shape).

    :param path: The ``.onnx`` file of the sequence graph
    :param threads: onnxruntime's intra-op threads (1 suits a batch of one on a small CPU)
    """

    def __init__(self, path: str, threads: int = 1):
        try:
            import onnxruntime as ort
        except ImportError as error:
            raise ImportError("Running exported actors needs onnxruntime: pip install 'sb3-srl[export]'") from error
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        self.session = ort.InferenceSession(path, options, providers=["CPUExecutionProvider"])
        meta = {key: json.loads(value) for key, value in self.session.get_modelmeta().custom_metadata_map.items()}
        if "obs_dim" not in meta:
            raise ValueError(f"{path} was not written by sb3_srl.export (it carries no sb3_srl metadata).")
        outputs = [output.name for output in self.session.get_outputs()]
        if outputs != ["actions"]:
            raise ValueError(
                f"{path} is a one-step graph (its outputs are {outputs}, written by --steps as *_first and *_next): "
                "OnnxSequenceActor runs the sequence graph, the file --out named."
            )
        self.n_actions: int = meta["n_actions"]
        self.obs_dim: int = meta["obs_dim"]
        self.action_shape: tuple[int, ...] = tuple(meta["action_shape"])
        self.low = np.asarray(meta["action_low"], dtype=np.float32)
        self.high = np.asarray(meta["action_high"], dtype=np.float32)

    def __call__(self, observation: Any, prev_action: Any = None) -> np.ndarray:
        """
        :param observation: (obs_dim,) or (batch, obs_dim), floating point
        :param prev_action: The action executed just before, env units, (*action_shape) or (batch, *action_shape);
            None at an episode start (the middle of the bounds, the GRU's zero action)
        :return: (batch, K, *action_shape), or (K, *action_shape) for an unbatched observation
        """
        obs = np.asarray(observation)
        if obs.dtype.kind != "f":
            raise TypeError(f"`observation` must be floating point (float32), got dtype {obs.dtype}.")
        unbatched = obs.ndim == 1
        obs = obs.reshape(1, -1) if unbatched else obs
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(
                f"`observation` must have shape ({self.obs_dim},) or (batch, {self.obs_dim}), got {np.shape(observation)}."
            )
        if not np.all(np.isfinite(obs)):
            raise ValueError("`observation` holds NaN or inf values.")
        batch = obs.shape[0]
        if prev_action is None:
            prev = np.broadcast_to((self.low + self.high) / 2, (batch, *self.action_shape))
        else:
            prev = np.asarray(prev_action)
            if prev.dtype.kind != "f":
                raise TypeError(f"`prev_action` must be floating point (float32), got dtype {prev.dtype}.")
            if prev.size != batch * int(np.prod(self.action_shape)):
                raise ValueError(
                    f"`prev_action` must hold one action of shape {self.action_shape} per observation, got {prev.shape}."
                )
            prev = prev.reshape(batch, *self.action_shape)
            # As predict_sequence: the action executed before, within the bounds (a hair of float32 slack)
            slack = 1e-4 * (self.high - self.low)
            if not np.all(np.isfinite(prev)) or np.any(prev < self.low - slack) or np.any(prev > self.high + slack):
                raise ValueError(
                    f"`prev_action` must be finite and within the action bounds [{self.low.min()}, {self.high.max()}] (env "
                    f"units: the action executed just before this decision, or None at an episode start); got {prev.tolist()}."
                )
        feeds = {"observation": obs.astype(np.float32), "prev_action": np.ascontiguousarray(prev, dtype=np.float32)}
        actions = self.session.run(["actions"], feeds)[0]
        return actions[0] if unbatched else actions
