"""
Reading saved models without loading them: their ``data`` as raw JSON, the policy and the baseline it names, and
the baselines' check before SB3's ``load`` (SB3's own ``save_util`` reads and writes the files).
"""

import io
import json
import os
import re
import zipfile
from typing import Any

from sb3_srl.common.registry import ALGORITHMS

#: The modules that moved in 0.3, and where they are now
MOVED_IN_0_3 = {"sb3_srl.baselines.gpm": "sb3_srl.gpm", "sb3_srl.baselines.temporl": "sb3_srl.temporl"}


def moved_module(module: str | None) -> str | None:
    """:return: The 0.3 home of ``module`` (a class's module in a 0.2 file), or None where it did not move"""
    for old, new in MOVED_IN_0_3.items():
        if module is not None and (module == old or module.startswith(old + ".")):
            return new + module[len(old) :]
    return None


def check_moved_classes(path: Any, data: dict[str, Any], custom_objects: dict[str, Any] | None) -> None:
    """
    :param path: The saved model, for the message
    :param data: Its ``data`` as raw JSON (:func:`saved_data`)
    :param custom_objects: The replacements given to ``load`` (a replaced attribute is not read)
    :raises ValueError: in one line, for a class a 0.2 file names at its 0.2 module, with the fix
    """
    for name, value in data.items():
        module = value.get("__module__") if isinstance(value, dict) else None
        new = moved_module(module)
        if new is not None and name not in (custom_objects or {}):
            cls = saved_class_name(value) or name
            raise ValueError(
                f"{path} was saved by sb3-srl 0.2, whose {name} ({cls}) lived in {module}; 0.3 moved it to {new}. "
                f"Load it with custom_objects={{{name!r}: {new}.{cls}}} and save it again (or load it with sb3-srl 0.2)."
            )


def saved_baseline(data: dict[str, Any]) -> tuple[str, str] | None:
    """
    The package's baselines save SAC's policy class (TempoRL) or a subclass of SRL's (GPM): their own arguments
    tell their files apart.

    :param data: The ``data`` of a saved model, as SB3 reads it or as raw JSON
    :return: The baseline's class name and FAS CLI prefix (``("GPM", "gpm")``), or None for any other model
    """
    return next(
        (
            (algorithm.class_name, algorithm.name)
            for algorithm in ALGORITHMS
            if algorithm.saved_attribute is not None and algorithm.saved_attribute in data
        ),
        None,
    )


def saved_data(path: str | os.PathLike | io.BufferedIOBase) -> dict[str, Any]:
    """
    :param path: A saved SB3 model (``.zip`` added where missing, as SB3's ``load`` does), or a file-like, left at
        its start
    :return: Its ``data`` as raw JSON, without loading its classes (empty where unreadable)
    """
    if isinstance(path, (str, os.PathLike)) and not os.path.exists(path) and os.path.exists(f"{path}.zip"):
        path = f"{path}.zip"
    try:
        with zipfile.ZipFile(path) as archive:  # type: ignore[arg-type]
            data = json.loads(archive.read("data"))
    except (KeyError, OSError, ValueError, zipfile.BadZipFile):
        data = {}
    finally:
        if isinstance(path, io.IOBase):
            path.seek(0)
    return data if isinstance(data, dict) else {}


def check_saved_model(path: str | os.PathLike | io.BufferedIOBase) -> None:
    """
    What SB3's ``save`` always writes, checked before a ``load``: SB3 itself reports a zip without its ``data`` as a
    model without a policy, a ``data`` that is not JSON as a bare JSON error naming no file, and one without its
    ``policy.pth`` as ``KeyError: 'policy.optimizer'``.

    :param path: A saved model (``.zip`` added where missing, as SB3's ``load`` does), or a file-like, left at its
        start; a path that does not exist is left to the caller's own error
    :raises ValueError: in one line naming the file and what is missing or broken
    """
    if isinstance(path, (str, os.PathLike)) and not os.path.exists(path) and os.path.exists(f"{path}.zip"):
        path = f"{path}.zip"
    if isinstance(path, (str, os.PathLike)) and not os.path.isfile(path):
        return
    damaged = "the file is damaged, or was not written by an SB3 model's save(); save the model again"
    try:
        with zipfile.ZipFile(path) as archive:  # type: ignore[arg-type]
            names = set(archive.namelist())
            if "data" not in names:
                raise ValueError(f"{path} has no `data` entry (the model's attributes): {damaged}.")
            try:
                data = json.loads(archive.read("data"))
            except ValueError as error:
                raise ValueError(f"{path}: its `data` entry is not JSON ({error}): {damaged}.") from None
            if not isinstance(data, dict):
                raise ValueError(f"{path}: its `data` entry is not a JSON object: {damaged}.")
            if "policy.pth" not in names:
                raise ValueError(f"{path} has no `policy.pth` entry (the policy's weights): {damaged}.")
    except zipfile.BadZipFile:
        raise ValueError(f"{path} is not a saved model (not a zip file, or corrupt).") from None
    finally:
        if isinstance(path, io.IOBase):
            path.seek(0)


def saved_policy_name(data: dict[str, Any]) -> str | None:
    """
    :param data: A saved model's ``data`` as raw JSON (:func:`saved_data`)
    :return: The class name of the policy it holds (None where unknown)
    """
    return saved_class_name(data.get("policy_class", {}))


def saved_class_name(value: Any) -> str | None:
    """
    :param value: A class as SB3 writes it into ``data`` (raw JSON)
    :return: The class's name (None where unknown)
    """
    # SB3 writes a class's members as text; its constructor's reads "<function SequencePolicy.__init__ at ...>"
    match = re.match(r"<function (\w+)\.__init__", str(value.get("__init__", ""))) if isinstance(value, dict) else None
    return match.group(1) if match else None


def check_load_env(env: Any) -> None:
    """
    :param env: The env given to ``load``
    :param custom_objects: The replacements given to ``load``
    :raises TypeError: for an env id: SB3's ``load`` wraps it as an Env and fails with a message about OpenAI Gym
    """
    if isinstance(env, str):
        raise TypeError(
            f"`env` must be an environment (a gymnasium Env or a VecEnv), got the env id {env!r}: load does not make "
            f"envs from ids, as SAC.load does not. Pass gymnasium.make({env!r}) or make_vec_env({env!r})."
        )


def check_baseline_load(
    algorithm: str, path: str | os.PathLike | io.BufferedIOBase, env: Any, custom_objects: dict[str, Any] | None = None
) -> None:
    """
    What the baselines' ``load`` checks before SB3's: SB3 fails on another algorithm's file with a ``KeyError`` on
    a network it lacks (``'policy.optimizer'``), and on an env id with a message about OpenAI Gym.

    :param algorithm: The class loading the file (``"TempoRL"``)
    :param path: The saved model
    :param env: The env given to ``load``
    :raises TypeError: for an env id
    :raises ValueError: for a file saved by another algorithm, naming it where it is one of the package's, and for a
        0.2 file that names a class where 0.2 kept it
    """
    check_load_env(env)
    check_saved_model(path)
    data = saved_data(path)
    check_moved_classes(path, data, custom_objects)
    if not data:
        return  # not a readable model: SB3's own error says so
    baseline = saved_baseline(data)
    if baseline is not None and baseline[0] == algorithm:
        return
    if baseline is not None:
        what, fix = f"it is a {baseline[0]} model", f"sb3_srl.{baseline[0]}.load"
    else:
        policy = saved_policy_name(data) or "unknown"
        what = f"it was saved by another algorithm (its policy is {policy})"
        fix = "sb3_srl.SRL.load" if policy.endswith("SequencePolicy") else "the class that trained it (SAC.load, ...)"
    raise ValueError(f"{path} is not a {algorithm} model: {what}. Load it with {fix}.")
