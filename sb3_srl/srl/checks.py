"""SRL's checks of its arguments, spaces, transitions and saved files: each bad input gets one clear, early error."""

import io
import os
import pathlib
import warnings
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.save_util import json_to_data, open_path

from sb3_srl.common.buffers import check_buffer_spaces
from sb3_srl.common.precision import PRECISIONS
from sb3_srl.common.save_util import check_saved_model, saved_baseline
from sb3_srl.common.utils import check_action_space, check_observation_space, is_positive_int
from sb3_srl.srl.buffers import SequenceReplayBuffer
from sb3_srl.srl.policies import SequencePolicy

#: The longest sequence SRL plans per decision: a decision costs seq_len GRU steps, and a training step 2 x seq_len
MAX_SEQ_LEN = 1024


#: Why SRL refuses SB3's memory-efficient replay buffer
MEMORY_EFFICIENT_BUFFER = (
    "SB3's memory-efficient buffer keeps one array of observations, so the next observation of a transition that "
    "ends an episode is overwritten by the reset observation, and a dynamics model (or SRL's termination model) "
    "would learn a step into the reset state."
)


def _is_bool(value: Any) -> bool:
    return isinstance(value, (bool, np.bool_))


# The arguments SRL checks itself (beside the dynamics model's, which DynamicsModelTrainer checks): what each takes
SRL_ARGS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "seq_len": (lambda v: is_positive_int(v) and v <= MAX_SEQ_LEN, f"an integer in [1, {MAX_SEQ_LEN}]"),
    "policy_delay": (is_positive_int, "an integer >= 1"),
    "batch_size": (is_positive_int, "an integer >= 1"),
    "actor_micro_batch_size": (lambda v: v is None or is_positive_int(v), "None or an integer >= 1"),
    "backprop_through_model": (_is_bool, "True or False"),
    "termination_model": (_is_bool, "True or False"),
    "precision": (lambda v: v in PRECISIONS, f"one of {PRECISIONS}"),
}


def check_srl_args(**kwargs: Any) -> None:
    """
    Check SRL's arguments (any subset, by name), as the constructor and :meth:`SRL.load` take them.

    :param kwargs: any of the arguments in ``SRL_ARGS``, by name; other names are ignored
    :raises ValueError: naming the argument, what it got and what it takes
    """
    for name, value in kwargs.items():
        if name in SRL_ARGS:
            valid, takes = SRL_ARGS[name]
            if not valid(value):
                raise ValueError(f"`{name}` must be {takes}, got {value!r}.")


def check_sac_args(use_sde: bool, n_steps: int, replay_buffer_class: type | None, optimize_memory_usage: bool = False) -> None:
    """
    :param use_sde: SAC's gSDE flag
    :param n_steps: SAC's n-step returns
    :param replay_buffer_class: The replay buffer class asked for, or None
    :param optimize_memory_usage: SAC's memory-efficient replay buffer flag
    :raises ValueError: for gSDE, n_steps > 1 or the memory-efficient buffer, which SRL does not support
    :raises TypeError: for a replay buffer that does not store previous actions
    """
    if use_sde:
        raise ValueError("SRL does not support gSDE (`use_sde=True`): its exploration noise is sampled per action.")
    if n_steps != 1:
        raise ValueError(f"SRL supports only `n_steps=1` (got {n_steps}): the critic learns from single transitions.")
    if optimize_memory_usage:
        raise ValueError(
            f"SRL does not support `optimize_memory_usage=True`: {MEMORY_EFFICIENT_BUFFER} To use less memory, give a "
            "smaller `buffer_size`."
        )
    if replay_buffer_class is not None and not issubclass(replay_buffer_class, SequenceReplayBuffer):
        raise TypeError(
            f"SRL needs a replay buffer that stores previous actions; `replay_buffer_class` must be "
            f"SequenceReplayBuffer or a subclass of it, got {replay_buffer_class.__name__}."
        )


def check_spaces(observation_space: spaces.Space, action_space: spaces.Space) -> None:
    """
    Raise a clear error for spaces SRL does not support.

    :param observation_space: Observation space of the env
    :param action_space: Action space of the env
    """
    check_action_space("SRL", action_space)
    check_observation_space("SRL", observation_space, "its dynamics model predicts a flat state")


def check_replay_buffer(loaded: Any, current: Any, path: Any) -> None:
    """
    :param loaded: The replay buffer :meth:`SRL.load_replay_buffer` read
    :param current: The model's buffer, which it replaces
    :param path: Where it was read from, for the messages
    :raises TypeError: for a buffer that does not store previous actions (SAC's)
    :raises ValueError: for a memory-efficient buffer (``optimize_memory_usage``), or one of other observation or
        action shapes, or of another number of envs
    """
    if not isinstance(loaded, SequenceReplayBuffer):
        raise TypeError(
            f"{path} holds a {type(loaded).__name__}, not a SequenceReplayBuffer: SRL's actor needs the previous "
            "action of every transition, which other buffers do not store. The current buffer is kept; collect new "
            "data with SRL (or load a buffer saved by an SRL model)."
        )
    if loaded.optimize_memory_usage:
        raise ValueError(
            f"{path} was saved with optimize_memory_usage=True, which SRL no longer supports: {MEMORY_EFFICIENT_BUFFER} "
            "Its transitions that end an episode are already overwritten. The current buffer is kept; collect new data."
        )
    check_buffer_spaces(loaded, current, path)


def check_load(
    path: str | pathlib.Path | io.BufferedIOBase, custom_objects: dict[str, Any] | None, kwargs: dict[str, Any]
) -> dict[str, Any]:
    """
    What :meth:`SRL.load` checks before SB3 loads the file: the file is an SRL model, and the overrides (``kwargs``
    and ``custom_objects``) are valid SRL arguments; it reads the attributes and the members' names, not the weights.

    :param path: The saved model (``.zip`` added where missing, as SB3 does), or a file-like, left at its start
    :param custom_objects: Replacements for saved attributes, as for SB3's ``load``
    :param kwargs: The load-time overrides
    :return: Overrides for SB3's ``load`` to apply too: ``optimize_memory_usage=False`` (with a warning) for a model
        saved with it before SRL refused it, whose weights are sound but whose buffer would not be
    :raises ValueError: for a bad override, a file that is not a zip, a model of another algorithm, one whose dynamics
        model is missing, or an override that switches the termination model; each message says what to do
    :raises TypeError: for a ``replay_buffer_class`` override that does not store previous actions
    """
    overrides = {**(custom_objects or {}), **kwargs}
    check_srl_args(**overrides)
    check_sac_args(
        use_sde=bool(overrides.get("use_sde", False)),
        n_steps=overrides.get("n_steps", 1),
        replay_buffer_class=overrides.get("replay_buffer_class"),
        optimize_memory_usage=bool(overrides.get("optimize_memory_usage", False)),
    )
    check_saved_model(path)
    file = open_path(path, "r", suffix="zip")
    try:
        with zipfile.ZipFile(file) as archive:
            members = {os.path.splitext(name)[0] for name in archive.namelist()}
            data = json_to_data(archive.read("data").decode(), custom_objects) if "data" in members else {}
    except zipfile.BadZipFile as error:
        raise ValueError(f"{path} is not a saved model (not a zip file, or corrupt).") from error
    finally:
        if isinstance(path, (str, pathlib.Path)):
            file.close()
        else:
            path.seek(0)
    policy_class = data.get("policy_class")
    baseline = saved_baseline(data)
    if baseline is not None:
        algorithm, prefix = baseline
        raise ValueError(
            f"{path} is a {algorithm} model, not an SRL model: load it with sb3_srl.{algorithm}.load; "
            f"python -m sb3_srl.fas evaluates it as {prefix}:PATH, and python -m sb3_srl.export exports SRL models only."
        )
    if not (isinstance(policy_class, type) and issubclass(policy_class, SequencePolicy)):
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise ValueError(
            f"{path} is not an SRL model: its policy is {name}. Load it with the class that trained it (a model with "
            "SACPolicy: stable_baselines3.SAC.load); python -m sb3_srl.fas evaluates it as ALGO:PATH (sac:PATH for SAC), "
            "and python -m sb3_srl.export exports SRL models only."
        )
    missing = [name for name in ("dynamics_trainer.dynamics", "dynamics_trainer.dynamics_target") if name not in members]
    if missing:
        raise ValueError(
            f"{path} has SRL's policy but not its dynamics model ({', '.join(missing)} missing): the file was not "
            "written by SRL.save, or it was cut short. Save the model again with SRL.save."
        )
    saved_termination = data.get("termination_model")
    if "termination_model" in overrides and bool(overrides["termination_model"]) != saved_termination:
        raise ValueError(
            f"This model was saved with termination_model={saved_termination}; a load override cannot switch the "
            "termination model on or off (the saved networks differ). Leave it out."
        )
    if "seq_len" in overrides and int(overrides["seq_len"]) != data.get("seq_len"):
        warnings.warn(
            f"Loading an SRL model trained with seq_len={data.get('seq_len')} as seq_len={overrides['seq_len']}: it now "
            f"plans {overrides['seq_len']} actions per decision with networks trained for {data.get('seq_len')}, and "
            f"training on trains SRL-{overrides['seq_len']} from these weights (a different run). Leave seq_len out to "
            "keep the saved one.",
            stacklevel=3,
        )
    if data.get("optimize_memory_usage") and "optimize_memory_usage" not in overrides:
        warnings.warn(
            f"{path} was saved with optimize_memory_usage=True, which SRL no longer supports ({MEMORY_EFFICIENT_BUFFER}) "
            "It loads with SB3's standard replay buffer.",
            stacklevel=3,
        )
        return {"optimize_memory_usage": False}
    return {}
