"""
setuptools glue: ships ``sb3_srl_zoo.pth`` (the RL Zoo hook, see zoo_plugin/__init__.py) at the root of
site-packages, for regular (``pip install .``) and editable (``pip install -e .``) installs alike.
"""

import os
from pathlib import Path
from typing import Any

from setuptools import setup
from setuptools.command.build_py import build_py
from setuptools.command.editable_wheel import editable_wheel

PTH = os.path.join("zoo_plugin", "sb3_srl_zoo.pth")
PTH_NAME = os.path.basename(PTH)


class BuildPyWithPth(build_py):
    """Regular installs: the .pth goes to the root of the build, hence of the wheel."""

    def run(self) -> None:
        super().run()
        self.copy_file(PTH, os.path.join(self.build_lib, PTH_NAME), preserve_mode=0)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        return [*super().get_outputs(include_bytecode), os.path.join(self.build_lib, PTH_NAME)]

    def get_output_mapping(self) -> dict[str, str]:
        return {**super().get_output_mapping(), os.path.join(self.build_lib, PTH_NAME): PTH}


class _StrategyWithPth:
    """Wraps setuptools' editable strategy to add the .pth to the editable wheel."""

    def __init__(self, strategy: Any):
        self._strategy = strategy

    def __call__(self, wheel: Any, files: list[str], mapping: dict[str, str]) -> None:
        self._strategy(wheel, files, mapping)
        wheel.writestr(PTH_NAME, Path(PTH).read_text())

    def __enter__(self) -> "_StrategyWithPth":
        self._strategy.__enter__()
        return self

    def __exit__(self, *args: Any) -> None:
        self._strategy.__exit__(*args)


class EditableWheelWithPth(editable_wheel):
    """Editable installs: setuptools leaves build_py's extra files out, so add the .pth here."""

    def _select_strategy(self, *args: Any, **kwargs: Any) -> Any:
        return _StrategyWithPth(super()._select_strategy(*args, **kwargs))


setup(cmdclass={"build_py": BuildPyWithPth, "editable_wheel": EditableWheelWithPth})
