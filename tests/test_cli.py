"""The training CLI, ``python -m sb3_srl``: what it does with a user's arguments, interruptions and paths."""

import numpy as np
import pytest
from gymnasium import spaces

from sb3_srl import SRL
from sb3_srl.__main__ import main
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
    main(["--timesteps", "5000", "--learning-starts", "50", "--save", str(path)])  # returns: no traceback
    assert "Interrupted after" in capsys.readouterr().out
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
    for path, problem in [
        (tmp_path / "afile" / "m.zip", "a file is in the way of that folder"),
        (tmp_path / "d.zip", "is a folder"),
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
