"""The reproduction grid on Ray (``reproduce.py run --ray``): the same runs and JSONs as the local pool, faults, resume."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_TIMEOUT

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = str(ROOT / "benchmarks" / "reproduce.py")
# Two runs that train and one that fails at construction (policy_delay 0), a few hundred primitive steps each
GRID = ["run", "--env", "Pendulum-v1", "--algos", "srl", "sac", "--js", "1", "2", "--seeds", "0", "--budget", "300"]
GRID += ["--learning-starts", "100", "--eval-freq", "150", "--eval-episodes", "1", "--fas-episodes", "1"]
GRID += ["--srl-kwargs", '{"policy_delay": 0}']


def test_ray_without_the_extra_names_the_install_command(tmp_path):
    code = (
        "import runpy, sys; sys.modules['ray'] = None; "  # as where Ray is not installed
        f"sys.argv = [{SCRIPT!r}, *{GRID!r}, '--out', {str(tmp_path)!r}, '--ray']; "
        f"runpy.run_path({SCRIPT!r}, run_name='__main__')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.returncode != 0 and 'pip install "sb3-srl[ray]"' in out.stderr
    assert not list(tmp_path.glob("*.json"))


@pytest.mark.slow
def test_the_grid_on_a_local_ray_instance_matches_the_local_pool(tmp_path):
    pytest.importorskip("ray", reason='Ray is not installed: pip install "sb3-srl[ray]"')
    results = {}
    for way, extra in [("pool", ["--jobs", "2"]), ("ray", ["--ray"])]:
        out = tmp_path / way
        run = subprocess.run(
            [sys.executable, SCRIPT, *GRID, "--out", str(out), *extra], capture_output=True, text=True, timeout=HANG_TIMEOUT
        )
        # The failing run is reported by name with its error, the others finish, the exit status counts the failures
        assert run.returncode == 1, run.stderr[-3000:]
        log = (out / "progress.log").read_text()
        assert "FAILED srl-2-term-s0: ValueError" in log and "`policy_delay` must be an integer >= 1" in log
        assert sorted(p.name for p in out.glob("*.json")) == ["sac-1-s0.json", "sac-2-s0.json"]
        assert (out / "models" / "sac-2-s0" / "final_model.zip").is_file()
        assert (out / "models" / "sac-2-s0" / "best_model.zip").is_file()
        results[way] = {p.name: json.loads(p.read_text()) for p in out.glob("*.json")}
    # The same code path, so the same runs: equal returns and learning curves, whichever way they ran
    for name, record in results["pool"].items():
        ray_record = results["ray"][name]
        assert ray_record["mean_returns_final"] == record["mean_returns_final"]
        assert ray_record["curve"] == record["curve"] and ray_record["config"] == record["config"]
        assert "reproduce.py" in ray_record["command"] and "--ray" in ray_record["command"]
    # Started again, the finished runs are skipped; only the failing one is tried again (and fails again)
    again = subprocess.run(
        [sys.executable, SCRIPT, *GRID, "--out", str(tmp_path / "ray"), "--ray"],
        capture_output=True,
        text=True,
        timeout=HANG_TIMEOUT,
    )
    assert "3 runs, 2 already finished, 1 to do" in again.stdout and again.returncode == 1


# A stand-in for reproduce.py's train_and_evaluate: records the priority its Ray worker ran at
NICENESS_GRID = """
import dataclasses, json, os, sys
sys.path.insert(0, {benchmarks!r})
from grid import GridProgress, run_ray

@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    out: str
    checkpoint_dir: str | None = None

def train(spec, command=None):
    path = os.path.join(spec.out, spec.name + ".json")
    with open(path, "w") as f:
        json.dump({{"niceness": os.nice(0)}}, f)
    return [path]

out = {out!r}
progress = lambda slots: GridProgress(1, slots, os.path.join(out, "progress.log"), "grid")
failed = run_ray(train, [Spec("a", out)], None, progress)
print("failed", failed)
"""


@pytest.mark.slow
def test_a_local_ray_instance_runs_at_the_priority_of_a_local_pool(tmp_path):
    # Ray's default worker niceness (15) starves the runs beside any busy process (docs/performance.md)
    pytest.importorskip("ray", reason='Ray is not installed: pip install "sb3-srl[ray]"')
    code = NICENESS_GRID.format(benchmarks=str(ROOT / "benchmarks"), out=str(tmp_path))
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert "failed 0" in run.stdout, run.stderr[-3000:]
    assert json.loads((tmp_path / "a.json").read_text()) == {"niceness": os.nice(0)}
