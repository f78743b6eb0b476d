"""What the RL Zoo hook adds to rl-zoo3's modules (imported only once rl-zoo3 itself is being imported)."""

from importlib import resources
from types import ModuleType
from typing import Any

ALGO = "srl"


def default_config(algo: str) -> str:
    """:return: Path of the packaged ``hyperparams/{algo}.yml`` (``srl`` or ``sac``)."""
    return str(resources.files("zoo_plugin.hyperparams") / f"{algo}.yml")


def patch_utils(module: ModuleType) -> None:
    """Add SRL to ``rl_zoo3.utils.ALGOS`` (the dict train, enjoy and the experiment manager share)."""
    from sb3_srl import SRL

    module.ALGOS.setdefault(ALGO, SRL)


def patch_hyperparams_opt(module: ModuleType) -> None:
    """Register SRL's Optuna search space and converter."""
    from zoo_plugin.hyperparams_opt import convert_srl_params, sample_srl_params

    module.HYPERPARAMS_SAMPLER.setdefault(ALGO, sample_srl_params)
    module.HYPERPARAMS_CONVERTER.setdefault(ALGO, convert_srl_params)


def patch_exp_manager(module: ModuleType) -> None:
    """
    Make the experiment manager find ``hyperparams/srl.yml`` without ``-conf``, and point FASEvalCallbacks
    attached by a YAML (which cannot know the run's folder) at the experiment's folder.
    """
    manager = module.ExperimentManager
    if getattr(manager, "_sb3_srl_patched", False):
        return
    original_init, original_learn = manager.__init__, manager.learn

    def __init__(self: Any, args: Any, algo: str, *rest: Any, **kwargs: Any) -> None:
        original_init(self, args, algo, *rest, **kwargs)
        if algo == ALGO and kwargs.get("config") is None and getattr(args, "conf_file", None) is None:
            self.config = default_config(ALGO)

    def learn(self: Any, model: Any) -> None:
        from sb3_srl import FASEvalCallback

        for callback in self.callbacks:
            if isinstance(callback, FASEvalCallback) and callback.save_path is None:
                callback.save_path = self.save_path
        original_learn(self, model)

    manager.__init__, manager.learn = __init__, learn
    manager._sb3_srl_patched = True


def register() -> None:
    """Import rl-zoo3 and make sure SRL is registered, hook or no hook (used by ``python -m sb3_srl.zoo``)."""
    import rl_zoo3.exp_manager
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    patch_utils(rl_zoo3.utils)
    patch_hyperparams_opt(rl_zoo3.hyperparams_opt)
    patch_exp_manager(rl_zoo3.exp_manager)
