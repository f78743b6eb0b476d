"""The README tells the truth about how to test, and its main command runs."""

import configparser
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_TIMEOUT

ROOT = Path(__file__).resolve().parents[1]


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = re.findall(r"^(python -m pip install -e \"\.\[tests\]\" && python -m pytest tests -n auto)$", readme, re.M)
    assert commands, "README has no test command"
    ci_lines = [line for line in (ROOT / ".ci" / "run").read_text().splitlines() if line and not line.startswith("#")]
    assert ci_lines[-1] == commands[0]


@pytest.mark.slow
def test_main_command_runs():
    out = subprocess.run(
        [sys.executable, "-m", "sb3_srl", "--timesteps", "300", "--learning-starts", "100", "--eval-episodes", "1"],
        capture_output=True,
        text=True,
        timeout=HANG_TIMEOUT,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    assert re.search(r"SRL-4 on Pendulum-v1: 300 steps", out.stdout)
    assert re.search(r"mean return over 1 episodes, one decision every 4 steps: -?\d+\.\d", out.stdout)


@pytest.mark.slow
def test_mypy_with_sb3s_settings():
    """The type checker over the package and the zoo plugin, with SB3's settings (pyproject.toml's [tool.mypy])."""
    out = subprocess.run(
        [sys.executable, "-m", "mypy", "sb3_srl", "zoo_plugin"], capture_output=True, text=True, cwd=ROOT, timeout=HANG_TIMEOUT
    )
    assert out.returncode == 0, out.stdout + out.stderr


def test_ruff_lint_and_format():
    for args in (["check", "."], ["format", "--check", "."]):
        out = subprocess.run([sys.executable, "-m", "ruff", *args], capture_output=True, text=True, cwd=ROOT)
        assert out.returncode == 0, out.stdout + out.stderr


def test_setup_cfg_lists_every_package():
    """A package missing from setup.cfg's explicit list is left out of a wheel (an editable install hides it)."""
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    listed = set(config["options"]["packages"].split())
    found = {str(p.parent.relative_to(ROOT)).replace("/", ".") for p in (ROOT / "sb3_srl").rglob("__init__.py")}
    assert found <= listed, f"add to setup.cfg's packages: {sorted(found - listed)}"
