"""The training CLI, ``python -m sb3_srl``: what it does with a user's arguments, interruptions and paths."""

import importlib
import json
import re
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from gymnasium import spaces

from sb3_srl import SRL
from sb3_srl.cli.train import main
from tests.conftest import HANG_TIMEOUT
from tests.envs import CadenceEnv


def test_ctrl_c_in_the_training_cli_saves_what_was_trained(tmp_path, monkeypatch, capsys):
    calls = []
    train = SRL.train

    def interrupted_train(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 20:
            raise KeyboardInterrupt
        return train(self, *args, **kwargs)

    monkeypatch.setattr(SRL, "train", interrupted_train)
    path = tmp_path / "x.zip"
    # returns, with no traceback and a non-zero status: the run did not finish
    assert main(["--timesteps", "5000", "--learning-starts", "50", "--save", str(path)]) == 130
    assert f"the model trained so far is saved to {path}" in capsys.readouterr().out
    saved = SRL.load(path)
    assert saved.num_timesteps == 50 + 20 and saved._n_updates == 19


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--timesteps", "-5"], "--timesteps: expected an integer >= 1, got -5"),
        (["--eval-episodes", "0"], "--eval-episodes: expected an integer >= 1, got 0"),
        (["--threads", "0"], "--threads: expected an integer >= 1, got 0"),
        (["--learning-starts", "-1"], "--learning-starts: expected an integer >= 0, got -1"),
        (["--seq-len", "100000"], "`seq_len` must be an integer in [1, 1024]"),
        (["--seed", "-1"], "--seed: expected an integer >= 0, got -1"),
        (["--env", "Nope-v0"], "Cannot make the env 'Nope-v0'"),
        (["--device", "bogus"], "--device 'bogus'"),
        (["--timesteps", "500"], "--learning-starts 1000 is not below --timesteps 500: SRL would only take random actions"),
    ],
)
def test_bad_arguments_are_usage_errors(argv, message, capsys, monkeypatch):
    monkeypatch.setattr(SRL, "learn", lambda *a, **k: pytest.fail("trained with a bad argument"))
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2 and message in capsys.readouterr().err


def test_a_save_path_that_cannot_be_written_fails_before_training(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(SRL, "learn", lambda *a, **k: pytest.fail("trained although the model could not be saved"))
    (tmp_path / "afile").write_text("")
    (tmp_path / "d.zip").mkdir()
    (tmp_path / "existing_dir").mkdir()
    for path, problem in [
        (tmp_path / "afile" / "m.zip", "a file is in the way of that folder"),
        (tmp_path / "d.zip", "is a folder"),
        (tmp_path / "existing_dir", "is a folder"),  # not silently existing_dir.zip beside it
    ]:
        with pytest.raises(SystemExit) as exit_info:
            main(["--save", str(path)])
        assert exit_info.value.code == 2 and problem in capsys.readouterr().err


def test_a_failed_save_falls_back_to_the_working_directory(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    save = SRL.save

    def fail_once(self, path, *args, **kwargs):
        if "fallback" not in str(path) and str(path).endswith("target.zip"):
            raise PermissionError(13, "Permission denied")
        return save(self, path, *args, **kwargs)

    monkeypatch.setattr(SRL, "save", fail_once)
    main(["--timesteps", "60", "--learning-starts", "30", "--eval-episodes", "1", "--save", str(tmp_path / "target.zip")])
    err = capsys.readouterr().err
    assert "could not save to" in err and "saved the model to" in err
    fallback = next(tmp_path.glob("srl_model_*.zip"))
    assert SRL.load(fallback).num_timesteps == 60


def test_a_zero_width_action_bound_is_refused_at_construction():
    env = CadenceEnv()
    env.action_space = spaces.Box(np.array([-1.0, 0.5], np.float32), np.array([1.0, 0.5], np.float32))
    with pytest.raises(ValueError, match=r"dimension\(s\) \[1\] of Box.*have none"):
        SRL("MlpSequencePolicy", env)


def test_the_cli_says_where_it_saved(tmp_path, capsys):
    assert main(["--timesteps", "60", "--learning-starts", "30", "--eval-episodes", "1", "--save", str(tmp_path / "m")]) == 0
    assert f"Saved the model to {tmp_path / 'm.zip'}" in capsys.readouterr().out
    assert SRL.load(tmp_path / "m.zip").num_timesteps == 60


def test_the_help_names_the_command(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    assert capsys.readouterr().out.startswith("usage: python -m sb3_srl ")


@pytest.mark.parametrize("module", ["sb3_srl.cli.train", "sb3_srl.cli.fas", "sb3_srl.cli.export", "sb3_srl.cli.zoo"])
def test_the_help_is_plain_text(module, capsys):
    # The CLIs' descriptions are their reST docstrings: the terminal shows them without the markup
    cli = importlib.import_module(module)
    with pytest.raises(SystemExit):
        cli.main([] if module == "sb3_srl.cli.zoo" else ["--help"])
    shown = capsys.readouterr()
    text = shown.out + shown.err
    first_line = cli.__doc__.strip().splitlines()[0].replace("``", "")
    assert (
        " ".join(first_line.split()[:6]) in " ".join(text.split())
        and "``" not in text
        and not re.search(r"::$", text, re.MULTILINE)
    ), text


class Output:
    """What a subprocess writes to a pipe, read as it comes (a progress bar writes no newline)."""

    def __init__(self, stream):
        self.text = ""
        threading.Thread(target=self._read, args=(stream,), daemon=True).start()

    def _read(self, stream):
        for char in iter(lambda: stream.read(1), ""):
            self.text += char

    def wait_for(self, pattern: str, process) -> None:
        deadline = time.monotonic() + HANG_TIMEOUT
        while re.search(pattern, self.text) is None:
            assert process.poll() is None and time.monotonic() < deadline, self.text[-2000:]
            time.sleep(0.1)


@pytest.mark.slow
@pytest.mark.parametrize("cli", ["train", "fas"])
def test_sigterm_is_an_interrupt_that_keeps_the_work(tmp_path, cli):
    """Schedulers and `timeout` send SIGTERM: the CLIs keep what they did, as for Ctrl-C, and exit 130."""
    model = tmp_path / "m.zip"
    if cli == "fas":
        SRL("MlpSequencePolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], gru_hidden_size=8)).save(model)
        command = ["-m", "sb3_srl.fas", str(model), "--env", "Pendulum-v1", "--n-eval-episodes", "3"]
        command += ["--out", str(tmp_path / "d")]
    else:
        command = ["-m", "sb3_srl", "--timesteps", "100000", "--learning-starts", "0", "--save", str(model)]
    process = subprocess.Popen([sys.executable, *command], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = Output(process.stdout), Output(process.stderr)
    # Once it has done some work: the FAS CLI's first ASL, the training CLI's first steps
    if cli == "fas":
        err.wait_for(r" [1-9]\d*/16 ", process)
    else:
        out.wait_for("Training SRL-4 on Pendulum-v1", process)
        time.sleep(5)
    process.send_signal(signal.SIGTERM)
    process.wait(timeout=HANG_TIMEOUT)
    time.sleep(0.5)  # the readers' last characters
    assert process.returncode == 130, err.text[-2000:]
    if cli == "fas":
        results = json.loads((tmp_path / "d" / "results.json").read_text())
        assert results["partial"] and results["models"][0]["asls"][:1] == [1]
    else:
        assert "the model trained so far is saved to" in out.text and SRL.load(model).num_timesteps > 0
