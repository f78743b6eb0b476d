"""What the RL Zoo hook adds to rl-zoo3's modules (imported only once rl-zoo3 itself is being imported)."""

import os
from importlib import resources
from types import ModuleType
from typing import Any

ALGO = "srl"


def default_config(algo: str) -> str:
    """:return: Path of the packaged ``hyperparams/{algo}.yml`` (``srl`` or ``sac``)."""
    return str(resources.files("zoo_plugin.hyperparams") / f"{algo}.yml")


def packaged_config(config: str | None) -> str | None:
    """
    :param config: The ``-conf`` file given to the zoo
    :return: It, or the packaged YAML of that name where no such file exists (``-conf hyperparams/sac.yml``
        works after ``pip install``, from any folder, not only from a clone's root)
    """
    if config is None or os.path.isfile(config):
        return config
    name = os.path.basename(config)
    packaged = resources.files("zoo_plugin.hyperparams") / name
    if name.endswith((".yml", ".yaml")) and packaged.is_file():
        print(f"{config} not found here: using the packaged {packaged}")
        return str(packaged)
    return config


def patch_utils(module: ModuleType) -> None:
    """Add the package's algorithms to ``rl_zoo3.utils.ALGOS`` (the dict train, enjoy and the experiment manager share)."""
    from sb3_srl.common.registry import algorithm_classes

    for name, cls in algorithm_classes().items():
        module.ALGOS.setdefault(name, cls)


def patch_hyperparams_opt(module: ModuleType) -> None:
    """Register the Optuna search space and converter of each of the package's algorithms."""
    from sb3_srl.common.registry import ALGORITHMS
    from zoo_plugin import hyperparams_opt

    for algo in (algorithm.name for algorithm in ALGORITHMS):
        module.HYPERPARAMS_SAMPLER.setdefault(algo, getattr(hyperparams_opt, f"sample_{algo}_params"))
        module.HYPERPARAMS_CONVERTER.setdefault(algo, getattr(hyperparams_opt, f"convert_{algo}_params"))


def patch_exp_manager(module: ModuleType) -> None:
    """
    Make the experiment manager find ``hyperparams/srl.yml`` without ``-conf`` (and the packaged YAMLs by name,
    see :func:`packaged_config`), keep a saved model's ``seq_len`` when training continues (``-i``) unless
    ``-params seq_len:N`` asks for another, and point FASEvalCallbacks attached by a YAML (which cannot know
    the run's folder) at the experiment's folder.
    """
    manager = module.ExperimentManager
    if getattr(manager, "_sb3_srl_patched", False):
        return
    original_init, original_learn = manager.__init__, manager.learn

    def __init__(self: Any, args: Any, algo: str, *rest: Any, **kwargs: Any) -> None:
        original_init(self, args, algo, *rest, **kwargs)
        if algo == ALGO and kwargs.get("config") is None and getattr(args, "conf_file", None) is None:
            self.config = default_config(ALGO)
        self.config = packaged_config(self.config)

    def learn(self: Any, model: Any) -> None:
        from sb3_srl import FASEvalCallback

        for callback in self.callbacks:
            if isinstance(callback, FASEvalCallback) and callback.save_path is None:
                callback.save_path = self.save_path
        original_learn(self, model)

    original_load = manager._load_pretrained_agent

    def _load_pretrained_agent(self: Any, hyperparams: dict[str, Any], env: Any) -> Any:
        if self.algo == ALGO and "seq_len" in hyperparams and "seq_len" not in (self.custom_hyperparams or {}):
            # The YAML's seq_len is not a request to change the saved one (SRL.load warns when asked to)
            del hyperparams["seq_len"]
        return original_load(self, hyperparams, env)

    manager.__init__, manager.learn, manager._load_pretrained_agent = __init__, learn, _load_pretrained_agent
    manager._sb3_srl_patched = True


def register() -> None:
    """Import rl-zoo3 and make sure SRL is registered, hook or no hook (used by ``python -m sb3_srl.zoo``)."""
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    patch_utils(rl_zoo3.utils)
    patch_hyperparams_opt(rl_zoo3.hyperparams_opt)
    patch_exp_manager(rl_zoo3.exp_manager)
