"""TempoRL's and GPM's ``load``: SB3's, with a clear error for a file of another algorithm and for an env id."""

import io
import pathlib
from typing import Any, TypeVar

import torch as th
from stable_baselines3.common.type_aliases import GymEnv

from sb3_srl.common.save_util import check_baseline_load

SelfCheckedLoad = TypeVar("SelfCheckedLoad", bound="CheckedLoad")


class CheckedLoad:
    """
    Mixed into TempoRL and GPM before SAC: SB3's ``load`` of another algorithm's file fails with a ``KeyError`` on
    a network it lacks (``'policy.optimizer'``), and of an env id with a message about OpenAI Gym.
    """

    @classmethod
    def load(
        cls: type[SelfCheckedLoad],
        path: str | pathlib.Path | io.BufferedIOBase,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfCheckedLoad:
        """
        SB3's ``load``, after checking that the file was saved by this class and that ``env`` is an env.

        :param path: path to the file (or a file-like) where to load the agent from
        :param env: the new environment to run the loaded model on (can be None if you only need prediction)
        :param device: Device on which the code should run
        :param custom_objects: Dictionary of objects to replace upon loading (see SB3's ``load``)
        :param print_system_info: Whether to print system info from the saved model
        :param force_reset: Force call to ``reset()`` before training to avoid unexpected behavior
        :param kwargs: extra arguments to change the model when loading
        :return: new model instance with loaded parameters
        """
        check_baseline_load(cls.__name__, path, env, custom_objects)
        return super().load(path, env, device, custom_objects, print_system_info, force_reset, **kwargs)  # type: ignore[misc]
