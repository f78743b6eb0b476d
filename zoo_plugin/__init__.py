"""
RL Zoo plugin for sb3-srl: registers SRL with rl-zoo3 at the moment rl-zoo3's modules are imported.

rl-zoo3 has no plugin API: ``python -m rl_zoo3.train --algo srl`` checks ``--algo`` against its ``ALGOS``
dict before it imports anything of ours. The installed ``sb3_srl_zoo.pth`` calls :func:`install` at
interpreter start, which only puts a small import hook on ``sys.meta_path`` (standard library only: no
torch, no sb3_srl). The hook does nothing until ``rl_zoo3.utils``, ``rl_zoo3.hyperparams_opt`` or
``rl_zoo3.exp_manager`` is imported; right after each of them runs, it adds SRL to it
(see :mod:`zoo_plugin.registration`). Programs that never import rl_zoo3 are unaffected.

Where the hook is absent (e.g. ``python -S``, or an install that skipped the .pth), use
``python -m sb3_srl.zoo train|enjoy ...`` instead.
"""

import importlib.abc
import importlib.machinery
import sys
from types import ModuleType
from typing import Any

#: The zoo modules we extend, and the name of the function in zoo_plugin.registration that extends each
PATCHED_MODULES = {
    "rl_zoo3.utils": "patch_utils",
    "rl_zoo3.hyperparams_opt": "patch_hyperparams_opt",
    "rl_zoo3.exp_manager": "patch_exp_manager",
}


class _PatchingLoader(importlib.abc.Loader):
    """Runs the real loader, then the registration function; everything else is delegated."""

    def __init__(self, loader: importlib.abc.Loader, patch_name: str):
        self._loader = loader
        self._patch_name = patch_name

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self._loader.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self._loader.exec_module(module)
        from zoo_plugin import registration

        getattr(registration, self._patch_name)(module)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._loader, name)


class ZooImportHook(importlib.abc.MetaPathFinder):
    """Meta path finder that wraps the loaders of :data:`PATCHED_MODULES` and of nothing else."""

    def find_spec(self, fullname: str, path: Any, target: Any = None) -> importlib.machinery.ModuleSpec | None:
        patch_name = PATCHED_MODULES.get(fullname)
        if patch_name is None:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None and spec.loader is not None:
                spec.loader = _PatchingLoader(spec.loader, patch_name)
                return spec
        return None


def install() -> None:
    """Put the import hook on ``sys.meta_path`` (once). Called by ``sb3_srl_zoo.pth``."""
    if not any(isinstance(finder, ZooImportHook) for finder in sys.meta_path):
        sys.meta_path.insert(0, ZooImportHook())
