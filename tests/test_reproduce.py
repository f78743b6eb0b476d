"""
The reproduction harness's resumable runs (benchmarks/checkpoints.py), the lock that gives each run to one process,
and the configuration its records keep.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch as th

from sb3_srl import SRL
from sb3_srl.baselines import MixedPrecisionSAC
from tests.conftest import HANG_TIMEOUT, SMALL
from tests.envs import CadenceEnv

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import checkpoints  # noqa: E402
import grid  # noqa: E402
import reproduce  # noqa: E402


def trained(steps=60):
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=20, batch_size=8, seed=0, **SMALL)
    return model.learn(steps)


def test_a_checkpoint_resumes_where_training_stopped(tmp_path):
    model = trained()
    state = {"primitive_steps": model.num_timesteps, "curve": [{"step": 30, "return_at_j": -1.0}], "best": [-1.0, 30]}
    (tmp_path / "best_model.zip").write_bytes(b"the best so far")
    folder = checkpoints.save_checkpoint(str(tmp_path / "ck"), model, state, str(tmp_path / "best_model.zip"))
    assert os.path.basename(folder) == "step-60"
    assert (Path(folder) / "best_model.zip").read_bytes() == b"the best so far"
    path, loaded_state = checkpoints.latest_checkpoint(str(tmp_path / "ck"))
    assert path == folder and loaded_state == state
    resumed = SRL.load(os.path.join(path, "model.zip"), env=CadenceEnv())
    resumed.load_replay_buffer(os.path.join(path, "replay_buffer.pkl"))
    # The counters, the data and the entropy coefficient are where training stopped
    assert (resumed.num_timesteps, resumed._n_updates) == (model.num_timesteps, model._n_updates)
    assert resumed.replay_buffer.size() == model.replay_buffer.size() == 60
    assert th.equal(resumed.log_ent_coef, model.log_ent_coef)
    for ours, theirs in zip(resumed.policy.parameters(), model.policy.parameters()):
        assert th.equal(ours, theirs)
    # ... and training goes on from there, with the budget counted from the start
    resumed.learn(90 - resumed.num_timesteps, reset_num_timesteps=False)
    assert resumed.num_timesteps == 90 and resumed._n_updates == model._n_updates + 30
    assert resumed.replay_buffer.size() == 90


def test_a_checkpoint_cut_mid_write_is_ignored_for_the_previous_one(tmp_path):
    model = trained()
    folder = str(tmp_path / "ck")
    checkpoints.save_checkpoint(folder, model, {"primitive_steps": 60}, None)
    # A save killed before its rename, and a folder that lost a file (a disk that filled up, a hand edit)
    (tmp_path / "ck" / "step-80.tmp").mkdir()
    (tmp_path / "ck" / "step-80.tmp" / "model.zip").write_bytes(b"half a zip")
    checkpoints.save_checkpoint(folder, model, {"primitive_steps": 70}, None)
    assert sorted(os.listdir(folder)) == ["step-70"]  # a complete save removes the older ones and leftovers
    (tmp_path / "ck" / "step-60").mkdir()
    for name in checkpoints.FILES:
        (tmp_path / "ck" / "step-60" / name).write_text("{}")
    os.remove(tmp_path / "ck" / "step-70" / "replay_buffer.pkl")
    (tmp_path / "ck" / "step-90.tmp").mkdir()
    with pytest.warns(UserWarning, match=r"Skipping the checkpoint .*step-70 \(files missing\)"):
        path, state = checkpoints.latest_checkpoint(folder)
    assert os.path.basename(path) == "step-60" and state == {}
    assert checkpoints.latest_checkpoint(str(tmp_path / "none")) is None


def tiny_spec(out, seed=0):
    return reproduce.RunSpec(
        env_id="Pendulum-v1",
        algo="sac",
        j=1,
        seed=seed,
        budget=300,
        learning_starts=100,
        eval_freq=150,
        eval_episodes=1,
        fas_episodes=1,
        planning=False,
        out=str(out),
    )


def test_a_run_is_held_by_one_process_and_a_dead_holder_leaves_no_lock(tmp_path):
    folder = str(tmp_path / "run")
    with checkpoints.run_lock(folder):
        with pytest.raises(checkpoints.RunInProgress, match=r"another process is training this run \(it holds .*\.lock\)"):
            with checkpoints.run_lock(folder):
                pass
    with checkpoints.run_lock(folder):  # released when the holder is done
        pass
    code = (
        f"import sys, time; sys.path.insert(0, {str(ROOT / 'benchmarks')!r}); import checkpoints\n"
        f"with checkpoints.run_lock({folder!r}):\n    print('held', flush=True); time.sleep({HANG_TIMEOUT})"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline() == "held\n"
        with pytest.raises(checkpoints.RunInProgress):
            with checkpoints.run_lock(folder):
                pass
    finally:
        holder.kill()  # as a node lost or a kill -9: no chance to clean up
        holder.wait()
    with checkpoints.run_lock(folder):
        pass


def test_a_run_held_or_finished_elsewhere_is_not_trained_again(tmp_path):
    spec = tiny_spec(tmp_path)
    with checkpoints.run_lock(os.path.dirname(spec.checkpoints)):
        with pytest.raises(checkpoints.RunInProgress):
            reproduce.train_and_evaluate(spec)
    assert not os.path.exists(spec.path()) and not os.path.exists(spec.checkpoints)
    # Another process finished it while this one waited for it: its JSON is kept, nothing trains
    Path(spec.path()).write_text('{"written by": "the other process"}')
    assert reproduce.train_and_evaluate(spec) == [spec.path()]
    assert json.loads(Path(spec.path()).read_text()) == {"written by": "the other process"}
    assert not os.path.exists(os.path.join(spec.out, "models", spec.name, "final_model.zip"))


def test_the_grid_skips_a_run_another_process_holds_and_goes_on(tmp_path):
    held, finished = tiny_spec(tmp_path, seed=0), tiny_spec(tmp_path, seed=1)
    Path(finished.path()).write_text("{}")
    progress = grid.GridProgress({held.name: 300, finished.name: 300}, 1, str(tmp_path / "progress.log"), "test")
    with checkpoints.run_lock(os.path.dirname(held.checkpoints)):
        failed = grid.run_local(reproduce.train_and_evaluate, [held, finished], 1, progress)
    assert (failed, progress.skipped, progress.done) == (0, 1, 1)
    log = (tmp_path / "progress.log").read_text()
    assert "skipped sac-1-s0: another process is training this run" in log and "done sac-1-s1: sac-1-s1.json" in log
    assert not os.path.exists(held.path())


class RecordingQueue:
    """A run's progress channel that keeps what the run puts, or fails as a queue whose driver is gone."""

    def __init__(self, broken=False):
        self.items, self.broken = [], broken

    def put(self, item):
        if self.broken:
            raise ConnectionRefusedError("the driver is gone")
        self.items.append(item)


@pytest.mark.slow
def test_a_run_reports_its_steps_and_evaluations_and_trains_on_without_its_queue(tmp_path):
    spec, channel = tiny_spec(tmp_path / "reported"), RecordingQueue()
    assert reproduce.train_and_evaluate(spec, report=channel) == [spec.path()]
    steps = [(item["step"], item["evaluation"] is not None) for item in channel.items]
    assert steps == [(0, False), (150, True), (300, True)] and not any(item["resumed"] for item in channel.items)
    curve = json.loads(Path(spec.path()).read_text())["curve"]
    assert [item["evaluation"]["return"] for item in channel.items[1:]] == [point["return_at_j"] for point in curve]
    # A lost progress channel costs the bar, not the run
    spec = tiny_spec(tmp_path / "lost")
    with pytest.warns(UserWarning, match="sac-1-s0: its progress no longer reaches the grid's bar"):
        assert reproduce.train_and_evaluate(spec, report=RecordingQueue(broken=True)) == [spec.path()]


@pytest.mark.slow
def test_a_run_trains_with_the_torch_threads_asked_for(tmp_path):
    argv = [sys.executable, str(ROOT / "benchmarks" / "reproduce.py"), "run", "--out", str(tmp_path)]
    argv += "--env Pendulum-v1 --algos sac --js 1 --seeds 0 --budget 300 --learning-starts 100 --eval-freq 150".split()
    argv += "--eval-episodes 1 --fas-episodes 1 --jobs 1".split()
    refused = subprocess.run([*argv, "--threads", "0"], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert refused.returncode == 2 and "argument --threads: expected an integer >= 1, got 0" in refused.stderr
    # One more than the cores: neither the old fixed setting (1) nor torch's default (the cores)
    threads = (os.cpu_count() or 1) + 1
    run = subprocess.run([*argv, "--threads", str(threads)], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((tmp_path / "sac-1-s0.json").read_text())["torch_threads"] == threads


@pytest.mark.parametrize(
    "argv, message",
    [
        ("--env Pendulm-v1", "unknown env 'Pendulm-v1'"),
        ("--env no_such_module:MyEnv-v0", "cannot import 'no_such_module', the module before the ':'"),
        ("--budget 0", "argument --budget: expected an integer >= 1, got 0"),
        ("--js 4 0", "argument --js: expected an integer >= 1, got 0"),
        ("--seeds -1", "argument --seeds: expected an integer >= 0, got -1"),
        ("--eval-freq 0", "argument --eval-freq: expected an integer >= 1, got 0"),
        ("--checkpoint-every -5", "argument --checkpoint-every: expected an integer >= 0, got -5"),
        ("--srl-kwargs [2]", "--srl-kwargs takes a JSON object of SRL arguments"),
        ('--srl-kwargs {"polcy_delay":2}', "polcy_delay is not an argument of SRL; those it takes: action_noise,"),
        ('--srl-kwargs {"learning_starts":5}', "learning_starts is set by --learning-starts, not in --srl-kwargs"),
        ("--env-kwargs g", "argument --env-kwargs: 'g' is not KEY:VALUE"),
        ("--env-kwargs bogus:1", "cannot make Pendulum-v1 with keyword arguments {'bogus': 1}"),
        ("--env-kwargs g:abc", "Pendulum-v1 made with keyword arguments {'g': 'abc'} fails on its first step (TypeError"),
        ("--out /proc/sb3_srl_results", "--out '/proc/sb3_srl_results' cannot be created"),
        ("--checkpoint-dir /proc/sb3_srl_checkpoints", "--checkpoint-dir '/proc/sb3_srl_checkpoints' cannot be created"),
    ],
)
def test_bad_run_arguments_are_usage_errors_before_any_run(tmp_path, monkeypatch, capsys, argv, message):
    """Each would otherwise fail every run of the grid alike, or (a budget of 0) run the paper's budget instead."""
    monkeypatch.setattr(reproduce, "run", lambda args: pytest.fail("a run started"))
    monkeypatch.setattr(sys, "argv", ["reproduce.py", "run", "--out", str(tmp_path), *argv.split()])
    with pytest.raises(SystemExit) as exit_info:
        reproduce.main()
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.parametrize("command", ["run", "summary"])
def test_without_matplotlib_the_grid_says_so_before_any_run(tmp_path, monkeypatch, capsys, command):
    """The summary's plots come after the last run: without the plots extra, a grid would end in a traceback."""
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else find_spec(name, *a))
    monkeypatch.setattr(reproduce, "run", lambda args: pytest.fail("a run started"))
    monkeypatch.setattr(sys, "argv", ["reproduce.py", command, "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as exit_info:
        reproduce.main()
    assert exit_info.value.code == 2
    assert "the summary's plots need matplotlib: pip install 'sb3-srl[plots]'" in capsys.readouterr().err


def test_the_summary_skips_a_file_that_is_no_runs_record_and_names_it(tmp_path):
    spec = tiny_spec(tmp_path)
    reproduce.train_and_evaluate(spec)
    (tmp_path / "broken.json").write_text('{"env_id": ')
    (tmp_path / "foreign.json").write_text('{"name": "another tool"}')
    with pytest.warns(UserWarning) as warned:
        reproduce.summary(reproduce.argparse.Namespace(out=str(tmp_path)))
    messages = " ".join(str(w.message) for w in warned)
    assert "broken.json: not a readable JSON file" in messages and "foreign.json: not a run's record" in messages
    assert "| SAC | 1 | 1 |" in (tmp_path / "summary.md").read_text()


def test_a_budget_without_evaluations_or_a_missing_summary_folder_is_refused_before_any_run(tmp_path, monkeypatch):
    monkeypatch.setattr(reproduce, "run_local", lambda *a, **k: pytest.fail("a run started"))
    monkeypatch.setattr(reproduce.signal, "signal", lambda *a: None)  # main's SIGTERM handler, not for pytest's process
    argv = "run --env Pendulum-v1 --algos srl --js 4 --seeds 0 --budget 100 --eval-freq 1000".split()
    monkeypatch.setattr(sys, "argv", ["reproduce.py", *argv, "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="--eval-freq 1000 is more than the budget of 100 steps: no evaluation would run"):
        reproduce.main()
    monkeypatch.setattr(sys, "argv", ["reproduce.py", "summary", "--out", str(tmp_path / "none")])
    with pytest.raises(SystemExit, match="no such folder"):
        reproduce.main()


def test_records_keep_the_resolved_configuration():
    srl = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **SMALL)  # two action dimensions
    config = reproduce.resolved_config(srl)
    json.dumps(config)  # all of it JSON
    # Every constructor argument, the defaults included, with the value the model holds
    assert config["termination_model"] is True and config["backprop_through_model"] is False
    assert config["seq_len"] == 3 and config["target_entropy"] == -2.0 and config["train_freq"] == [1, "step"]
    assert config["policy"] == "sb3_srl.srl.policies.SequencePolicy" and config["stats_window_size"] == 100
    assert config["replay_buffer_class"] == "sb3_srl.srl.buffers.SequenceReplayBuffer"
    sac = MixedPrecisionSAC("MlpPolicy", CadenceEnv(), policy_kwargs=dict(net_arch=[8]))
    sac_config = reproduce.resolved_config(sac)
    # The subclass's own argument and all of SB3 SAC's, which it takes through **kwargs
    assert sac_config["precision"] == "fp32" and sac_config["ent_coef"] == "auto" and sac_config["batch_size"] == 256
    assert "termination_model" not in sac_config
    # The summary's rows read it: a record whose command line gave nothing still says which loss it ran
    record = dict(algo="srl", j=3, srl_kwargs={}, config=config)
    assert reproduce.run_tag(record) == "-term" and reproduce.label(record) == "SRL-3, termination model"
    assert reproduce.run_tag(dict(record, config=dict(config, termination_model=False))) == ""
    assert reproduce.git_commit() is None or len(reproduce.git_commit().removesuffix("-dirty")) == 40


@pytest.mark.slow
def test_a_killed_run_resumes_from_its_checkpoint_and_finishes_the_budget(tmp_path):
    out, ck = tmp_path / "results", tmp_path / "checkpoints"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "reproduce.py"), "run", "--env", "Pendulum-v1", "--algos", "srl"]
    cmd += ["--js", "2", "--seeds", "0", "--budget", "900", "--learning-starts", "100", "--eval-freq", "300"]
    cmd += ["--eval-episodes", "1", "--fas-episodes", "1", "--jobs", "1", "--out", str(out), "--checkpoint-every", "300"]
    cmd += ["--checkpoint-dir", str(ck)]
    run_checkpoints = ck / "srl-2-term-s0" / "checkpoints"
    first = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + HANG_TIMEOUT
    while not (
        run_checkpoints.is_dir() and any(p.name.startswith("step-") and p.suffix != ".tmp" for p in run_checkpoints.iterdir())
    ):
        assert first.poll() is None and time.monotonic() < deadline, "the run ended before its first checkpoint"
        time.sleep(0.2)
    first.send_signal(signal.SIGTERM)  # what a scheduler sends
    _, err = first.communicate(timeout=HANG_TIMEOUT)
    assert first.returncode == 130, err[-2000:]
    assert "the same command resumes the unfinished runs" in err
    assert not (out / "srl-2-term-s0.json").exists()
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert second.returncode == 0, second.stderr[-3000:]
    assert "srl-2-term-s0 resumes from its checkpoint at " in second.stdout
    record = json.loads((out / "srl-2-term-s0.json").read_text())
    # It resumed at a checkpoint, the learning curve goes on from there, and the budget is the full one
    assert len(record["resumed_at"]) == 1 and record["resumed_at"][0] in (300, 600)
    assert f"srl-2-term-s0: resumed at {record['resumed_at'][0]} of 900 steps" in (out / "progress.log").read_text()
    assert [point["step"] for point in record["curve"]] == [300, 600, 900]
    assert [sitting["from_step"] for sitting in record["sittings"]] == [0, record["resumed_at"][0]]
    assert record["config"]["termination_model"] is True and record["checkpoint_every"] == 300
    final = SRL.load(out / "models" / "srl-2-term-s0" / "final_model.zip")
    assert final.num_timesteps == 900
    assert (out / "models" / "srl-2-term-s0" / "best_model.zip").is_file()
    assert not (ck / "srl-2-term-s0" / "checkpoints").exists()  # deleted once the run finished


def test_a_run_stopped_during_its_final_evaluations_keeps_its_training(tmp_path, monkeypatch):
    """A SIGTERM (a KeyboardInterrupt here) in the FAS of a trained run: the next sitting only evaluates."""
    import sb3_srl

    spec = reproduce.RunSpec(**{**vars(tiny_spec(tmp_path)), "checkpoint_every": 150})
    evaluate_fas = sb3_srl.evaluate_fas

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(sb3_srl, "evaluate_fas", stopped)
    with pytest.raises(KeyboardInterrupt):
        reproduce.train_and_evaluate(spec)
    folder, state = checkpoints.latest_checkpoint(spec.checkpoints)
    assert os.path.basename(folder) == "step-300" and state["primitive_steps"] == 300
    monkeypatch.setattr(sb3_srl, "evaluate_fas", evaluate_fas)
    monkeypatch.setattr(MixedPrecisionSAC, "learn", lambda *a, **k: pytest.fail("the trained run was trained again"))
    assert reproduce.train_and_evaluate(spec) == [spec.path()]
    record = json.loads(Path(spec.path()).read_text())
    assert record["resumed_at"] == [300] and [point["step"] for point in record["curve"]] == [150, 300]
    assert record["train_wall_clock_s"] == state["train_wall_clock_s"]
    assert MixedPrecisionSAC.load(os.path.join(spec.out, "models", spec.name, "final_model.zip")).num_timesteps == 300
    assert not os.path.exists(spec.checkpoints)


def test_env_kwargs_make_every_env_of_a_run_and_are_recorded(tmp_path, monkeypatch):
    import sb3_srl

    spec = reproduce.RunSpec(**{**vars(tiny_spec(tmp_path)), "env_kwargs": {"g": 4.0}})
    made = []
    make_env = reproduce.RunSpec.make_env

    def recording(self, seed):
        env = make_env(self, seed)
        made.append(env.get_attr("g")[0])
        return env

    evaluate_fas, fas_envs = sb3_srl.evaluate_fas, []

    def evaluating(model, env, **kwargs):
        fas_envs.append(env.get_attr("g")[0])
        return evaluate_fas(model, env, **kwargs)

    monkeypatch.setattr(reproduce.RunSpec, "make_env", recording)
    monkeypatch.setattr(sb3_srl, "evaluate_fas", evaluating)
    reproduce.train_and_evaluate(spec)
    # Training, the learning curve's evaluations, and the FAS of the final model and of the best checkpoint
    assert made == [4.0] * 4 and fas_envs == [4.0, 4.0]
    assert json.loads(Path(spec.path()).read_text())["env_kwargs"] == {"g": 4.0}
    # The same folder run again with other arguments: refused, not taken for finished
    monkeypatch.setattr(reproduce, "run_local", lambda *a, **k: pytest.fail("a run started"))
    monkeypatch.setattr(reproduce.signal, "signal", lambda *a: None)
    argv = "run --env Pendulum-v1 --algos sac --js 1 --seeds 0 --budget 300 --eval-freq 150".split()
    monkeypatch.setattr(sys, "argv", ["reproduce.py", *argv, "--learning-starts", "100", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match=r"sac-1-s0.json was trained with env keyword arguments \{'g': 4.0\}, not \{\}"):
        reproduce.main()


def test_records_name_the_cpu_and_whether_bf16_is_native():
    from sb3_srl.common.precision import _cpu_has_bf16

    machine = reproduce.machine()
    assert f"{os.cpu_count()} cores" in machine
    assert ("bf16 native" in machine) == _cpu_has_bf16() and ("bf16 emulated" in machine) != _cpu_has_bf16()
    assert not machine.startswith(",")  # a CPU name comes first
