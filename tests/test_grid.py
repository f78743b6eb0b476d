"""The reproduction grid on Ray (``reproduce.py run --ray``): the same runs and JSONs as the local pool, faults, resume."""

import itertools
import json
import os
import queue
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import HANG_TIMEOUT

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import grid  # noqa: E402
from checkpoints import RunInProgress  # noqa: E402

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


def test_the_bar_counts_primitive_steps_and_the_log_tells_each_evaluation(tmp_path):
    progress = grid.GridProgress({"a": 1000, "b": 1000, "c": 500}, 2, str(tmp_path / "progress.log"), "test")
    bar = progress.bar
    # Whenever the bar is drawn, its steps since the start are this grid's own: never a negative rate
    drawn, say = [], progress.say
    progress.say = lambda message: (drawn.append(bar.n - bar.initial), say(message))
    runs = queue.Queue()
    runs.put(grid.progress_message("a", 400, resumed=True))
    runs.put(grid.progress_message("b", 300, evaluation={"return at J=4": -130.4, "at ASL 1": -121.6}))
    runs.put(grid.progress_message("unknown", 50))  # not this grid's: ignored
    progress.drain(runs)
    assert runs.empty() and (bar.n, bar.total) == (700, 2500)
    # Steps from an earlier sitting are done, but not this grid's work: they stay out of its rate and ETA
    assert bar.initial == 400 and min(drawn) >= 0
    progress.finished("a", [str(tmp_path / "a.json")])
    progress.report(grid.progress_message("a", 900))  # told after its end: the bar never goes back
    assert bar.n == 1300
    # A run that fails or that another process trains leaves the steps it will not train out of the total
    progress.finished("b", None, ValueError("NaN"))
    progress.finished("c", None, RunInProgress("another process is training this run"))
    assert bar.n == bar.total == 1300
    assert (progress.done, progress.failed, progress.skipped) == (1, 1, 1)
    assert "left 0" in bar.postfix
    progress.close()
    log = (tmp_path / "progress.log").read_text()
    assert "a: resumed at 400 of 1,000 steps" in log
    assert "b: 300 of 1,000 steps, return at J=4 -130, at ASL 1 -122" in log
    assert "done a: a.json" in log and "FAILED b: ValueError('NaN')" in log and "skipped c: another process" in log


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
        # Each evaluation of the learning curve reaches the driver's log, from a Ray worker as from the pool
        for name in ("sac-1-s0", "sac-2-s0"):
            assert f"{name}: 150 of 300 steps, return" in log and f"{name}: 300 of 300 steps" in log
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


# A stand-in for reproduce.py's train_and_evaluate: records the priority its Ray worker ran at, when it ran, and
# reports progress as a run does
STAND_IN_GRID = """
import dataclasses, json, os, sys, time
sys.path.insert(0, {benchmarks!r})
from grid import GridProgress, progress_message, run_ray

@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    out: str
    checkpoint_dir: str | None = None
    torch_threads: int = 1

def train(spec, command=None, report=None):
    start = time.time()
    for step in range(1, {reports} + 1):
        report.put(progress_message(spec.name, step))
        time.sleep(0.02)
    path = os.path.join(spec.out, spec.name + ".json")
    with open(path, "w") as f:
        json.dump({{"niceness": os.nice(0), "start": start, "end": time.time()}}, f)
    return [path]

out, names = {out!r}, {names!r}
progress = lambda slots: GridProgress(dict.fromkeys(names, {reports}), slots, os.path.join(out, "progress.log"), "grid")
failed = run_ray(train, [Spec(name, out, torch_threads={threads}) for name in names], None, progress)
print("failed", failed)
"""


def stand_in_grid(out, names=("a",), reports=1, threads=1, env=None):
    code = STAND_IN_GRID.format(
        benchmarks=str(ROOT / "benchmarks"), out=str(out), names=list(names), reports=reports, threads=threads
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_TIMEOUT, env=env)
    assert "failed 0" in run.stdout, run.stderr[-3000:]
    return {name: json.loads((out / f"{name}.json").read_text()) for name in names}


@pytest.mark.slow
def test_a_local_ray_instance_runs_at_the_priority_of_a_local_pool(tmp_path):
    # Ray's default worker niceness (15) starves the runs beside any busy process (docs/performance.md)
    pytest.importorskip("ray", reason='Ray is not installed: pip install "sb3-srl[ray]"')
    assert stand_in_grid(tmp_path)["a"]["niceness"] == os.nice(0)


@pytest.mark.slow
def test_ray_alone_starts_its_own_instance_whatever_cluster_the_machine_names(tmp_path):
    """``RAY_ADDRESS`` (as an earlier ``ray start`` leaves its address to ``ray.init``) names a cluster that is gone."""
    pytest.importorskip("ray", reason='Ray is not installed: pip install "sb3-srl[ray]"')
    stand_in_grid(tmp_path, env={**os.environ, "RAY_ADDRESS": "127.0.0.1:9"})


@pytest.mark.slow
def test_ray_runs_one_run_per_cpu_while_the_runs_report_progress(tmp_path):
    """A run waiting on its progress report gave its CPU back, and Ray started the next run beside it."""
    pytest.importorskip("ray", reason='Ray is not installed: pip install "sb3-srl[ray]"')
    from ray._private.utils import get_num_cpus

    # Each run asks for every CPU of the local instance: no two may overlap
    runs = stand_in_grid(tmp_path, names=("a", "b", "c"), reports=150, threads=get_num_cpus())
    spans = sorted((run["start"], run["end"]) for run in runs.values())
    assert all(end <= next_start for (_, end), (next_start, _) in itertools.pairwise(spans)), spans
    log = (tmp_path / "progress.log").read_text()
    assert all(f"done {name}: {name}.json" in log for name in runs)
