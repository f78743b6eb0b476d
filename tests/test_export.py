"""The exported actor (ONNX, TorchScript) computes what predict_sequence computes, alone."""

import os
import sys

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from sb3_srl import SRL
from sb3_srl.cli.export import main as export_main
from sb3_srl.export import OnnxSequenceActor, export_actor
from tests.conftest import HANG_TIMEOUT, SMALL
from tests.envs import CadenceEnv

ort = pytest.importorskip("onnxruntime")

SETTINGS = dict(SMALL, batch_size=16, seed=0)


@pytest.fixture(scope="module")
def model():
    srl = SRL("MlpSequencePolicy", CadenceEnv(action_shape=(2, 2)), seq_len=4, learning_starts=30, **SETTINGS)
    srl.learn(120)
    return srl


def cases(model):
    rng = np.random.default_rng(0)
    space = model.action_space
    for batch in (1, 3):
        obs = rng.normal(size=(batch, 3)).astype(np.float32)
        yield obs, None
        yield obs, rng.uniform(space.low, space.high, size=(batch, *space.shape)).astype(np.float32)


def middle(model, batch):
    return np.broadcast_to((model.action_space.low + model.action_space.high) / 2, (batch, *model.action_space.shape))


@pytest.mark.parametrize("n_actions", [None, 1, 7])
def test_onnx_matches_predict_sequence(model, tmp_path, n_actions):
    path = str(tmp_path / "actor.onnx")
    export_actor(model, path, n_actions=n_actions, steps=True)
    k = n_actions or model.seq_len
    runner = OnnxSequenceActor(path)
    first = ort.InferenceSession(str(tmp_path / "actor_first.onnx"))
    following = ort.InferenceSession(str(tmp_path / "actor_next.onnx"))
    for obs, prev in cases(model):
        expected = model.predict_sequence(obs, n_actions=k, prev_action=prev)
        assert expected.shape == (len(obs), k, 2, 2)
        np.testing.assert_allclose(runner(obs, prev), expected, atol=1e-5)
        # the one-step form: the same sequence, one action per tick from the GRU state
        feed_prev = middle(model, len(obs)) if prev is None else prev
        action, hidden = first.run(None, {"observation": obs, "prev_action": np.ascontiguousarray(feed_prev, np.float32)})
        steps = [action]
        for _ in range(k - 1):
            action, hidden = following.run(None, {"hidden": hidden, "prev_action": action})
            steps.append(action)
        np.testing.assert_allclose(np.stack(steps, 1), expected, atol=1e-5)
    assert runner(obs[0]).shape == (k, 2, 2)  # unbatched


def test_torchscript_matches_predict_sequence(model, tmp_path):
    # The format from the name, as the CLI picks it
    paths = export_actor(model, str(tmp_path / "actor.pt"), n_actions=6, steps=True)
    sequence, first, following = (th.jit.load(p) for p in paths)
    for obs, prev in cases(model):
        expected = model.predict_sequence(obs, n_actions=6, prev_action=prev)
        feed_prev = th.tensor(middle(model, len(obs)) if prev is None else prev, dtype=th.float32)
        outputs = sequence(th.as_tensor(obs), feed_prev)
        assert not outputs.requires_grad  # exported for inference: .numpy() works on what it returns
        np.testing.assert_allclose(outputs.numpy(), expected, atol=1e-5)
        action, hidden = first(th.as_tensor(obs), feed_prev)
        steps = [action]
        for _ in range(5):
            action, hidden = following(hidden, action)
            steps.append(action)
        np.testing.assert_allclose(th.stack(steps, 1).numpy(), expected, atol=1e-5)


def test_only_the_actor_is_exported(tmp_path):
    """The file holds the actor's weights (the paper's network sizes), not the critics' or the model's."""
    full = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4)
    path = tmp_path / "actor.onnx"
    export_actor(full, str(path))
    actor_bytes = sum(p.numel() for p in full.actor.parameters()) * 4
    smallest_other = min(sum(p.numel() for p in net.parameters()) * 4 for net in (full.critic, full.dynamics))
    assert 0.8 * actor_bytes < os.path.getsize(path) < min(1.05 * actor_bytes, actor_bytes + smallest_other)


def test_vec_normalize_statistics_are_baked_in(tmp_path):
    venv = VecNormalize(DummyVecEnv([CadenceEnv]), norm_reward=False)
    srl = SRL("MlpSequencePolicy", venv, seq_len=3, learning_starts=30, **SETTINGS)
    srl.learn(80)
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    export_actor(srl, str(tmp_path / "actor.onnx"), vec_normalize=str(tmp_path / "vecnormalize.pkl"))
    raw = np.array([[0.0, 4.0, 2.0], [0.0, 1.0, 5.0]], np.float32)
    expected = srl.predict_sequence(venv.normalize_obs(raw))
    np.testing.assert_allclose(OnnxSequenceActor(str(tmp_path / "actor.onnx"))(raw), expected, atol=1e-5)
    # the CLI refuses a model with statistics beside it unless they are given
    srl.save(tmp_path / "model.zip")
    assert export_main([str(tmp_path / "model.zip"), "--out", str(tmp_path / "cli.onnx")]) == 2
    args = [
        str(tmp_path / "model.zip"),
        "--out",
        str(tmp_path / "cli.onnx"),
        "--vecnormalize",
        str(tmp_path / "vecnormalize.pkl"),
    ]
    assert export_main(args) == 0


def test_bad_input(model, tmp_path, capsys):
    sac = SAC("MlpPolicy", CadenceEnv(), policy_kwargs=dict(net_arch=[8]))
    sac.save(tmp_path / "sac.zip")
    with pytest.raises(TypeError, match="Only SRL models"):
        export_actor(sac, str(tmp_path / "x.onnx"))
    from sb3_srl import GPM, TempoRL

    for baseline in (TempoRL, GPM):  # they have predict_sequence, and no SRL actor
        with pytest.raises(TypeError, match=f"Only SRL models have a sequence actor to export, got {baseline.__name__}"):
            export_actor(baseline("MlpPolicy", CadenceEnv(), policy_kwargs=dict(net_arch=[8])), str(tmp_path / "x.onnx"))
    with pytest.raises(ValueError, match="`n_actions` must be an integer >= 1"):
        export_actor(model, str(tmp_path / "x.onnx"), n_actions=0)
    with pytest.raises(ValueError, match="Unknown format"):
        export_actor(model, str(tmp_path / "x.onnx"), fmt="tflite")
    with pytest.raises(ValueError, match=r"An ONNX graph goes to a \.onnx file"):
        export_actor(model, str(tmp_path / "x.pt"), fmt="onnx")
    (tmp_path / "junk.zip").write_bytes(b"junk")
    for argv, message in [
        ([str(tmp_path / "sac.zip")], "is not an SRL model"),
        ([str(tmp_path / "junk.zip")], "is not a saved model"),
        ([f"srl:{tmp_path / 'sac.zip'}"], f"does not exist (give the path alone: {tmp_path / 'sac.zip'})"),
        ([str(tmp_path / "sac.zip"), "--n-actions", "0"], "`n_actions` must be an integer >= 1"),
    ]:
        assert export_main([*argv, "--out", str(tmp_path / "x.onnx")]) == 2
        assert message in capsys.readouterr().err
    model.save(tmp_path / "srl.zip")
    for argv, message in [
        ([str(tmp_path / "srl.zip"), "--n-actions", "100000"], "`n_actions` must be at most 1024"),
        ([str(tmp_path / "sac.zip")], "not an SRL model: its policy is SACPolicy"),
    ]:
        assert export_main([*argv, "--out", str(tmp_path / "x.onnx")]) == 2
        assert message in capsys.readouterr().err
    path = str(tmp_path / "actor.onnx")
    export_actor(model, path)
    runner = OnnxSequenceActor(path)
    with pytest.raises(ValueError, match=r"`observation` must have shape \(3,\) or \(batch, 3\)"):
        runner(np.zeros((2, 4), np.float32))
    with pytest.raises(TypeError, match="`observation` must be floating point"):
        runner(np.zeros((2, 3), np.int64))
    with pytest.raises(ValueError, match="NaN"):
        runner(np.full((1, 3), np.nan, np.float32))
    with pytest.raises(ValueError, match="one action of shape"):
        runner(np.zeros((2, 3), np.float32), np.zeros((2, 3), np.float32))
    # The checks predict_sequence makes: a previous action that is finite and within the bounds
    for bad in (np.full((2, 2, 2), np.nan, np.float32), np.full((2, 2, 2), 50.0, np.float32)):
        with pytest.raises(ValueError, match="`prev_action` must be finite and within the action bounds"):
            runner(np.zeros((2, 3), np.float32), bad)
    assert runner(np.zeros((2, 3), np.float32), np.full((2, 2, 2), 3.0, np.float32)).shape == (2, 4, 2, 2)
    # A folder as the output: said, before anything is written
    assert export_main([str(tmp_path / "srl.zip"), "--out", str(tmp_path)]) == 2
    assert "is a folder: give the file to write" in capsys.readouterr().err
    (tmp_path / "junk.pkl").write_bytes(b"junk")
    # statistics of another env's observations: said, not a torch error inside the trace
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    VecNormalize(make_vec_env("MountainCarContinuous-v0")).save(str(tmp_path / "other.pkl"))
    srl, onnx = str(tmp_path / "srl.zip"), str(tmp_path / "a.onnx")
    for argv, message in [
        ([srl, "--out", "/proc/a.onnx"], "cannot be written"),
        (
            [srl, "--out", str(tmp_path / "a.onnx"), "--vecnormalize", str(tmp_path / "missing.pkl")],
            "Cannot read the VecNormalize",
        ),
        (
            [srl, "--out", str(tmp_path / "a.onnx"), "--vecnormalize", str(tmp_path / "junk.pkl")],
            "is not a saved VecNormalize",
        ),
        (
            [srl, "--out", onnx, "--vecnormalize", str(tmp_path / "other.pkl")],
            "The VecNormalize statistics have observation shape (2,), the model's observations (3,)",
        ),
        ([srl, "--out", str(tmp_path / "actor.txt"), "--format", "onnx"], "An ONNX graph goes to a .onnx file"),
        ([srl, "--out", onnx, "--format", "torchscript"], "names an ONNX file"),
    ]:
        assert export_main(argv) == 2, argv
        assert message in capsys.readouterr().err, message
    # K out of range is refused before the long trace is announced
    assert export_main([srl, "--out", str(tmp_path / "x.onnx"), "--n-actions", "5000"]) == 2
    assert "Tracing" not in capsys.readouterr().out
    # The one-step graphs are not the sequence graph the runner takes
    export_actor(model, str(tmp_path / "steps.onnx"), steps=True)
    with pytest.raises(ValueError, match=r"is a one-step graph \(its outputs are \['action', 'hidden'\]"):
        OnnxSequenceActor(str(tmp_path / "steps_first.onnx"))
    # Without --format, the file name decides: .pt is TorchScript
    assert export_main([srl, "--out", str(tmp_path / "actor.pt")]) == 0
    assert (tmp_path / "actor.pt").read_bytes()[:2] == b"PK"  # TorchScript's zip, not an ONNX protobuf


def test_onnx_without_the_export_extra_names_it_before_loading(tmp_path, monkeypatch, capsys):
    import importlib.util

    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "onnx" else find_spec(name, *a))
    monkeypatch.setattr(SRL, "load", lambda *a, **k: pytest.fail("loaded a model for an export that cannot run"))
    assert export_main([str(tmp_path / "srl.zip"), "--out", str(tmp_path / "actor.onnx")]) == 2
    assert "Exporting to ONNX needs onnx: pip install 'sb3-srl[export]' (or write TorchScript" in capsys.readouterr().err


def test_import_sb3_srl_does_not_import_the_exporters():
    import subprocess

    code = "import sys, sb3_srl, sb3_srl.export; print('onnx' in sys.modules or 'onnxruntime' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert out.stdout.strip() == "False", out.stderr


def damaged_copy(source, target, drop=None, data=None):
    """A copy of a saved model without the entry ``drop``, or with ``data`` as its ``data`` entry."""
    import zipfile

    with zipfile.ZipFile(source) as original, zipfile.ZipFile(target, "w") as copy:
        for item in original.infolist():
            if item.filename == drop:
                continue
            copy.writestr(item, data if (item.filename == "data" and data is not None) else original.read(item.filename))
    return target


@pytest.mark.parametrize(
    "drop, data, message",
    [
        ("data", None, r"has no `data` entry \(the model's attributes\): the file is damaged"),
        (None, b"{not json", r"its `data` entry is not JSON \(Expecting property name"),
        ("policy.pth", None, r"has no `policy.pth` entry \(the policy's weights\): the file is damaged"),
    ],
)
def test_a_damaged_zip_is_one_line_naming_the_file_and_what_is_broken(tmp_path, capsys, drop, data, message):
    """SB3 says 'its policy is None', a bare JSON error, or KeyError: 'policy.optimizer'."""
    import re

    from sb3_srl import TempoRL
    from sb3_srl.cli.fas import main as fas_main

    SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **SMALL).save(tmp_path / "srl.zip")
    TempoRL("MlpPolicy", CadenceEnv(), skip_net_arch=[8], policy_kwargs=dict(net_arch=[8])).save(tmp_path / "temporl.zip")
    for algo, cls in (("srl", SRL), ("temporl", TempoRL)):
        damaged = str(damaged_copy(tmp_path / f"{algo}.zip", tmp_path / f"damaged_{algo}.zip", drop, data))
        with pytest.raises(ValueError, match=re.escape(damaged) + ".*" + message):
            cls.load(damaged)
    damaged = str(tmp_path / "damaged_srl.zip")
    capsys.readouterr()
    assert export_main([damaged, "--out", str(tmp_path / "x.onnx")]) == 2
    assert re.search(re.escape(damaged) + ".*" + message, capsys.readouterr().err)
    assert fas_main([damaged, "--env", "Pendulum-v1", "--asls", "1", "2", "--no-plot", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert re.search(re.escape(damaged) + ".*" + message, err) and "Traceback" not in err
