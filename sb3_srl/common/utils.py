"""Argument checks and loaders shared by the algorithm, the FAS stack, the baselines, export and the CLIs."""

import argparse
import ast
import importlib
import os
import pathlib
import pickle
import re
import signal
import threading
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np


def is_positive_int(value: Any) -> bool:
    """:return: Whether ``value`` is an integer >= 1 (Python or NumPy, not a bool)."""
    return bool(not isinstance(value, bool) and isinstance(value, (int, np.integer)) and value >= 1)


def check_positive_int(name: str, value: Any, hint: str = "") -> int:
    """
    :param name: The argument's name, for the error message
    :param value: Its value
    :param hint: What the argument means, added to the error message
    :return: ``value`` as an int, after checking it is an integer >= 1 (not a bool)
    :raises ValueError: naming the argument and what it got
    """
    if not is_positive_int(value):
        raise ValueError(f"`{name}` must be an integer >= 1{f' ({hint})' if hint else ''}, got {value!r}.")
    return int(value)


def check_layer_sizes(name: str, sizes: Any) -> list[int]:
    """
    :param name: The argument, for the message
    :param sizes: Hidden layer sizes, as SB3's ``net_arch`` lists them
    :return: The sizes as a list of ints (empty: a linear network)
    :raises ValueError: for anything but a sequence of integers >= 1
    """
    listed = list(sizes) if hasattr(sizes, "__iter__") and not isinstance(sizes, (str, bytes)) else None
    if listed is None or not all(is_positive_int(n) for n in listed):
        raise ValueError(f"`{name}` must be a list of hidden layer sizes, integers >= 1 (e.g. [256, 256]), got {sizes!r}.")
    return [int(n) for n in listed]


def check_finite_input(name: str, value: Any) -> None:
    """
    :param name: The argument's name, for the error message
    :param value: An observation or action array
    :raises ValueError: naming the argument, where it holds NaN or inf
    """
    array = np.asarray(value)
    if array.dtype.kind in "fc" and not np.all(np.isfinite(array)):
        raise ValueError(
            f"`{name}` holds NaN or inf values: {np.array2string(array, threshold=20)}. "
            "Check the env or the observation pipeline."
        )


def check_not_gymnasium_vector_env(env: Any, user: str) -> None:
    """
    :param env: The env a user passed
    :param user: Who takes it, for the error message (``"SRL"``, ``"FAS evaluation"``)
    :raises TypeError: for Gymnasium's own vector env, which SB3 does not take, with how to make SB3's VecEnv instead
    """
    if isinstance(env, gym.vector.VectorEnv):
        raise TypeError(
            f"{user}, like SB3, takes SB3's VecEnv, not Gymnasium's vector env ({type(env).__name__}). Make the envs "
            "with stable_baselines3.common.env_util.make_vec_env(env_id, n_envs=N), or wrap the env functions in "
            "DummyVecEnv or SubprocVecEnv."
        )


#: The package extra that installs what a family of Gymnasium envs needs, by the word its error names
_ENV_EXTRAS = {"box2d": "box2d", "mujoco": "mujoco"}


def make_env_or_explain(env: Any, user: str, verbose: int = 0) -> Any:
    """
    :param env: An env, or the Gymnasium id of one
    :param user: The algorithm that takes it, for the messages (``"SRL"``)
    :param verbose: SB3's verbosity
    :return: SB3's ``maybe_make_env(env)``
    :raises ImportError: where the env's physics engine is not installed, with the command that installs it
    :raises ValueError: for an env id Gymnasium does not know
    :raises TypeError: for Gymnasium's own vector env, which SB3 does not take
    """
    from stable_baselines3.common.base_class import maybe_make_env

    # Its batched spaces would otherwise fail the space checks with advice that does not apply
    check_not_gymnasium_vector_env(env, user)
    try:
        return maybe_make_env(env, verbose)
    except gym.error.DependencyNotInstalled as error:
        extra = next((extra for word, extra in _ENV_EXTRAS.items() if word in str(error).lower()), None)
        fix = f'pip install "sb3-srl[{extra}]"' if extra else "install the package the message names"
        raise ImportError(f"{env!r} needs a physics engine that is not installed ({error}). Install it: {fix}.") from error
    except gym.error.Error as error:
        # NameNotFound, VersionNotFound, ...: Gymnasium's message already suggests the ids it knows
        raise ValueError(f"Cannot make the env {env!r}: {error}") from error


def check_action_space(user: str, action_space: gym.Space) -> None:
    """
    :param user: The algorithm, for the message (``"SRL"``)
    :param action_space: The env's action space
    :raises TypeError: for an action space that is not a Box
    :raises ValueError: for unbounded bounds, or a dimension without a range (``low == high``): squashed into
        [low, high] by tanh and scaled by ``high - low``, either gives NaN actions deep in training
    """
    if not isinstance(action_space, gym.spaces.Box):
        raise TypeError(
            f"{user} needs a continuous (Box) action space, got {action_space}. "
            "For discrete actions use a discrete-action algorithm such as DQN or PPO."
        )
    if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
        raise ValueError(
            f"{user} needs a bounded action space (it squashes actions with tanh into [low, high]), got {action_space}. "
            "Give the env finite action bounds, e.g. with gymnasium.wrappers.ClipAction or RescaleAction."
        )
    dims = np.flatnonzero(action_space.high.ravel() <= action_space.low.ravel()).tolist()
    if dims:
        raise ValueError(
            f"{user} needs every action dimension to have low < high (it scales actions into [low, high]); dimension(s) "
            f"{dims} of {action_space} have none. Remove the dimension from the action space, or give it a range."
        )


def check_observation_space(user: str, observation_space: gym.Space, why: str, images: bool = False) -> None:
    """
    :param user: The algorithm, for the message (``"SRL"``)
    :param observation_space: The env's observation space
    :param why: Why it needs a flat state, for the message
    :param images: Whether Box observations of any shape (images among them) are taken, as SB3's MlpPolicy does
    :raises TypeError: for a Dict space (SB3 would ask for a ``MultiInputPolicy``, which these algorithms do not
        have), a space that is not a Box, and, unless ``images``, a Box that is not flat or is an image
    """
    from stable_baselines3.common.preprocessing import is_image_space

    if isinstance(observation_space, gym.spaces.Dict):
        raise TypeError(
            f"{user} does not support Dict observation spaces ({why}). Flatten them with "
            "gymnasium.wrappers.FlattenObservation."
        )
    flat = isinstance(observation_space, gym.spaces.Box) and len(observation_space.shape) == 1
    if images and isinstance(observation_space, gym.spaces.Box):
        return
    if not flat or is_image_space(observation_space):
        raise TypeError(
            f"{user} supports flat (1-d) Box observations only ({why}), got {observation_space}; image observations "
            "are not supported. Use a flat state vector or flatten the observation (gymnasium.wrappers.FlattenObservation)."
        )


def check_finite_transition(
    new_obs: np.ndarray, reward: np.ndarray, dones: np.ndarray, infos: list[dict[str, Any]], step: int
) -> None:
    """
    :param new_obs: The env's observations after a step, shape (n_envs, ...)
    :param reward: Its rewards, shape (n_envs,)
    :param dones: Its episode ends, shape (n_envs,)
    :param infos: Its infos (the terminal observations of the envs that ended)
    :param step: The model's ``num_timesteps``, for the message
    :raises ValueError: naming the first non-finite value and the env, before anything of the step is stored (SRL,
        TempoRL and GPM call it on every step, as their networks would turn one such value into NaN weights)
    """
    bad = [("reward", i) for i in np.flatnonzero(~np.isfinite(reward))]
    bad += [("observation", i) for i in np.flatnonzero(~np.isfinite(new_obs.reshape(len(reward), -1)).all(axis=1))]
    for i in np.flatnonzero(dones):
        terminal = infos[i].get("terminal_observation")
        if terminal is not None and not np.all(np.isfinite(terminal)):
            bad.append(("terminal observation", i))
    if bad:
        what, env_idx = bad[0]
        raise ValueError(
            f"The env returned a non-finite (NaN or inf) {what} in env {env_idx} at step {step}. "
            "Nothing of this step was written to the replay buffer. Fix the environment "
            "(VecCheckNan from stable_baselines3.common.vec_env finds the action that caused it)."
        )


def check_finite_reset(observations: np.ndarray) -> None:
    """
    :param observations: The envs' observations after the reset that starts ``learn()``, shape (n_envs, ...)
    :raises ValueError: as :func:`check_finite_transition`, at step 0
    """
    n_envs = len(observations)
    check_finite_transition(observations, np.zeros(n_envs), np.zeros(n_envs, dtype=bool), [{}] * n_envs, 0)


def policy_from_name(user: str, aliases: dict[str, type], policy_name: str, base: str, observations: str) -> type:
    """
    The ``_get_policy_from_name`` of an algorithm with its own policy aliases: SB3's message for an unknown name
    ("Policy MultiInputPolicy unknown") names neither the algorithm's policies nor what to do instead.

    :param user: The algorithm, for the message
    :param aliases: Its ``policy_aliases``
    :param policy_name: The policy named in the constructor
    :param base: The policy class a custom policy subclasses, for the message
    :param observations: What it takes instead of Dict (and image) observations, for the message
    :return: The policy class
    :raises ValueError: for a name the algorithm has no policy of
    """
    if policy_name not in aliases:
        raise ValueError(
            f"{user} has no policy {policy_name!r}; its policies are {', '.join(map(repr, aliases))}, or a {base} "
            f"subclass. {observations}"
        )
    return aliases[policy_name]


def check_policy_class(user: str, policy_class: Any, base: type, alias: str) -> None:
    """
    SB3 builds any policy class it is given; one of another family fails later, inside training, on a method it
    lacks (``'SACPolicy' object has no attribute 'generate'``).

    :param user: The algorithm, for the message
    :param policy_class: The policy class it is about to build
    :param base: The class its policies derive from
    :param alias: The name of its default policy, for the message
    :raises TypeError: for a class that does not derive from ``base``
    """
    if not (isinstance(policy_class, type) and issubclass(policy_class, base)):
        name = getattr(policy_class, "__name__", repr(policy_class))
        raise TypeError(
            f"{user} builds a {base.__name__} (or a subclass of it), got {name}: pass {alias!r}, or subclass {base.__name__} "
            "for a custom policy."
        )


def check_env_id(env_id: str, name: str = "--env") -> None:
    """
    Check a Gymnasium id as ``gymnasium.make`` reads it, without making the env: ``"module:EnvName-v0"`` imports
    ``module`` first (which registers the env), as ``make`` does.

    :param env_id: The id
    :param name: The argument that gave it, for the message
    :raises ValueError: in one line with the fix, where the module cannot be imported or Gymnasium does not know the id
    """
    module, _, env_name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as error:
            raise ValueError(
                f"{name} {env_id!r}: cannot import {module!r}, the module before the ':' that registers the env ({error})."
            ) from None
    try:
        gym.spec(env_name)
    except gym.error.Error as error:
        raise ValueError(
            f'unknown env {env_id!r} ({error}). Check the id (python -c "import gymnasium; gymnasium.pprint_registry()" '
            f"lists them) or register your env, e.g. {name} my_package.envs:MyEnv-v0 (imports my_package.envs first)."
        ) from None


def check_single_vec_env(env: Any, user: str) -> None:
    """
    :param env: The env a user passed
    :param user: Who takes it, for the message (``"evaluate_own_repeats"``)
    :raises TypeError: unless ``env`` is an SB3 VecEnv
    :raises ValueError: where it holds more than one env, which such an evaluation would not follow
    """
    from stable_baselines3.common.vec_env import VecEnv

    fix = 'make one with stable_baselines3.common.env_util.make_vec_env("EnvId-v0", n_envs=1)'
    if not isinstance(env, VecEnv):
        raise TypeError(f"{user} takes a VecEnv of one env, got {type(env).__name__}: {fix}.")
    if env.num_envs != 1:
        raise ValueError(f"{user} takes a VecEnv of one env, got one of {env.num_envs}: {fix}.")


def sigterm_as_interrupt() -> None:
    """
    Make SIGTERM what Ctrl-C is (a ``KeyboardInterrupt``), so that a CLI stopped by a scheduler or ``timeout`` keeps
    what it did as it does for Ctrl-C. Python can set handlers only in the main thread; elsewhere this does nothing.
    """
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, signal.default_int_handler)


def help_text(docstring: str) -> str:
    """
    :param docstring: A CLI module's reST docstring
    :return: It as a terminal shows it: inline literals without their double backquotes, a literal block's ``::`` as
        ``:``
    """
    text = re.sub(r"``(.+?)``", r"\1", docstring.strip())
    return re.sub(r"::$", ":", text, flags=re.MULTILINE)


def _int_arg(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
    return value


def positive_int_arg(text: str) -> int:
    """argparse ``type`` of the CLIs: an integer >= 1 (else argparse's usage error, exit status 2)"""
    return _int_arg(text, 1)


def non_negative_int_arg(text: str) -> int:
    """argparse ``type`` of the CLIs: an integer >= 0 (else argparse's usage error, exit status 2)"""
    return _int_arg(text, 0)


def env_kwarg_arg(text: str) -> tuple[str, Any]:
    """
    argparse type of ``--env-kwargs``: ``KEY:VALUE``, the value a Python literal (``g:5.0``, ``frame_skip:2``,
    ``continuous:True``) or else a string (``xml_file:/path/to/hopper.xml``), as RL Zoo's ``--env-kwargs`` reads it.
    """
    key, sep, value = text.partition(":")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY:VALUE (e.g. g:5.0)")
    try:
        return key, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return key, value


def add_env_kwargs_argument(parser: argparse.ArgumentParser, help: str) -> None:
    """
    The ``--env-kwargs KEY:VALUE ...`` option of the package's command lines, parsed by :func:`env_kwarg_arg`.

    :param parser: The parser (or sub-command parser) to add it to
    :param help: What the arguments are used for in this command
    """
    parser.add_argument("--env-kwargs", type=env_kwarg_arg, nargs="+", default=None, metavar="KEY:VALUE", help=help)


def make_env_with_kwargs(
    env_id: str, env_kwargs: dict[str, Any], wrapper: Callable[[gym.Env], gym.Env] | None = None
) -> gym.Env:
    """
    One env made with keyword arguments for ``gymnasium.make``; with arguments, reset and stepped once, so that one the
    env does not take, or a value of the wrong type (``g:abc``), is refused before any work rather than mid-evaluation.

    :param env_id: Gymnasium id
    :param env_kwargs: Keyword arguments for ``gymnasium.make``
    :param wrapper: Applied to the env after it is made (an RL Zoo run's ``env_wrapper``)
    :return: The env (the caller closes it)
    :raises ValueError: in one line, naming the arguments and what the env said of them
    """
    try:
        env = gym.make(env_id, **env_kwargs)
    except TypeError as error:  # what gymnasium.make raises for a keyword argument the env does not take
        raise ValueError(f"cannot make {env_id} with keyword arguments {env_kwargs}: {error}.") from None
    if wrapper is not None:
        env = wrapper(env)
    if env_kwargs:
        try:
            env.reset(seed=0)
            env.step(env.action_space.sample())
        except Exception as error:  # whatever the env raises for a value it cannot use: said as the arguments' fault
            env.close()
            raise ValueError(
                f"{env_id} made with keyword arguments {env_kwargs} fails on its first step ({type(error).__name__}: "
                f"{error}); check each value's type (KEY:VALUE reads VALUE as a Python literal, e.g. g:5.0)."
            ) from None
    return env


def check_writable_folder(folder: str, name: str) -> None:
    """
    Create ``folder`` if needed and make sure a file can be written there, before any work whose result goes there.

    :param folder: The folder
    :param name: The argument that gave it, for the message (e.g. ``"--out"``)
    :raises ValueError: in one line, where the folder cannot be created or written, with the fix
    """
    try:
        os.makedirs(folder, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise ValueError(f"{name} {folder!r}: a file is in the way of that folder; give a folder path.") from None
    except OSError as error:
        raise ValueError(f"{name} {folder!r} cannot be created ({error.strerror}); give a folder you can write.") from None
    probe = os.path.join(folder, ".sb3_srl_write_test")
    try:
        with open(probe, "w"):
            pass
        os.remove(probe)
    except OSError as error:
        raise ValueError(f"{name} {folder!r} cannot be written ({error.strerror}); give a folder you can write.") from None


def load_vec_normalize(vec_normalize: Any, observation_space: gym.spaces.Space | None = None) -> Any:
    """
    :param vec_normalize: A VecNormalize, or the path of its pickle (``VecNormalize.save``)
    :param observation_space: The model's observation space, whose shapes normalised statistics must have (for a
        Dict space, those of the keys it normalises)
    :return: The VecNormalize (from a path: without an env, enough for ``normalize_obs``)
    :raises ValueError: in one line, where the file cannot be read or holds something else, or where its
        observation statistics are not of the shapes of ``observation_space``
    :raises TypeError: where ``vec_normalize`` is neither
    """
    if isinstance(vec_normalize, (str, pathlib.Path)):
        path = vec_normalize
        try:
            with open(path, "rb") as f:
                vec_normalize = pickle.load(f)
        except OSError as error:
            raise ValueError(f"Cannot read the VecNormalize file {str(path)!r} ({error.strerror}).") from None
        except Exception as error:  # unpickling raises whatever the bytes make it raise
            raise ValueError(
                f"{str(path)!r} is not a saved VecNormalize (VecNormalize.save writes one): {type(error).__name__}: {error}"
            ) from None
        if not hasattr(vec_normalize, "obs_rms"):
            raise ValueError(f"{str(path)!r} is not a saved VecNormalize (VecNormalize.save writes one).")
    if not hasattr(vec_normalize, "obs_rms"):
        raise TypeError(
            f"`vec_normalize` must be a VecNormalize or the path of its saved pickle, got {type(vec_normalize).__name__}."
        )
    if observation_space is not None and vec_normalize.norm_obs:
        shapes, expected = _statistics_shapes(vec_normalize.obs_rms, observation_space)
        if shapes != expected:
            raise ValueError(
                f"The VecNormalize statistics have observation shape {shapes}, the model's observations {expected}: "
                "give the VecNormalize saved with this model."
            )
    return vec_normalize


def _statistics_shapes(obs_rms: Any, observation_space: gym.spaces.Space) -> tuple[Any, Any]:
    """:return: The shapes of VecNormalize's observation statistics, and those of ``observation_space`` they must equal"""
    dict_stats = isinstance(obs_rms, dict)
    shapes = {key: np.shape(rms.mean) for key, rms in obs_rms.items()} if dict_stats else np.shape(obs_rms.mean)
    if not isinstance(observation_space, gym.spaces.Dict):
        return shapes, observation_space.shape
    # VecNormalize keeps statistics for the keys it normalises only
    keys = obs_rms.keys() if dict_stats else observation_space.spaces.keys()
    return shapes, {key: observation_space[key].shape if key in observation_space.spaces else None for key in keys}
