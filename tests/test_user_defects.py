"""What a user trips over: each defect found by trying the package as a new user (and a hostile tester) would."""

import io
import pathlib
import subprocess
import sys
import warnings

import numpy as np
import pytest
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import SRL, SequenceVecWrapper, evaluate_fas
from tests.envs import CadenceEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]
TINY = dict(policy_kwargs=dict(net_arch=[8], gru_hidden_size=8), dynamics_net_arch=(8,), batch_size=16, seed=0)


def test_multi_dimensional_actions_keep_the_env_shape(tmp_path):
    """Box actions of shape (2, 2): trained past learning_starts, acting, sequences, the wrapper and FAS."""
    env = CadenceEnv(action_shape=(2, 2))
    model = SRL("MlpSequencePolicy", env, seq_len=3, learning_starts=20, **TINY)
    model.learn(120)  # CadenceEnv asserts the shape of every action it gets
    assert model.actor.action_dim == 4 and model.replay_buffer.actions.shape[-1] == 4
    obs = np.zeros(3, np.float32)
    action, state = model.predict(obs, deterministic=True)
    assert action.shape == (2, 2) and env.action_space.contains(action)
    actions, _ = model.predict(np.zeros((2, 3), np.float32), deterministic=True)
    assert actions.shape == (2, 2, 2)
    sequence = model.predict_sequence(np.zeros((2, 3), np.float32), n_actions=5, prev_action=actions)
    assert sequence.shape == (2, 5, 2, 2)
    assert model.predict_sequence(obs).shape == (3, 2, 2)  # unbatched: no env axis, as SB3's predict
    wrapper = SequenceVecWrapper(DummyVecEnv([lambda: CadenceEnv(action_shape=(2, 2))]), steps_per_decision=3)
    wrapper.reset()
    _, _, _, infos = wrapper.step(model.predict_sequence(np.zeros((1, 3), np.float32), 3))
    assert infos[0]["primitive_actions"].shape == (3, 2, 2)
    result = evaluate_fas(
        model, CadenceEnv(action_shape=(2, 2)), asls=(1, 2, 4), n_eval_episodes=2, offset=100.0, max_reward=100.0
    )
    assert np.isfinite(result.fas)
    model.save(tmp_path / "m.zip")
    np.testing.assert_allclose(SRL.load(tmp_path / "m.zip").predict_sequence(obs), model.predict_sequence(obs), atol=1e-6)


def test_load_overrides_are_checked_and_a_new_seq_len_is_announced():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4, learning_starts=10, **TINY)
    model.learn(30)
    buffer = io.BytesIO()
    model.save(buffer)
    for name, value in [("seq_len", 0), ("policy_delay", 0), ("seq_len", 2.5), ("actor_micro_batch_size", -1)]:
        buffer.seek(0)
        with pytest.raises(ValueError, match=f"`{name}` must be an integer >= 1"):
            SRL.load(buffer, **{name: value})
    buffer.seek(0)
    with pytest.warns(UserWarning, match="trained with seq_len=4 as seq_len=8"):
        loaded = SRL.load(buffer, seq_len=8)
    assert loaded.seq_len == 8 and loaded.predict_sequence(np.zeros((1, 3), np.float32)).shape == (1, 8, 2)
    buffer.seek(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the saved seq_len, given again: no warning
        assert SRL.load(buffer, seq_len=4).seq_len == 4
    buffer.seek(0)
    with pytest.raises(ValueError, match="not switch the actor average on or off"):
        SRL.load(buffer, actor_ema_tau=0.01)


def test_nan_and_out_of_range_inputs_to_predict_are_refused():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY)
    bad = np.array([0.0, np.nan, 1.0], np.float32)
    with pytest.raises(ValueError, match="`observation` holds NaN"):
        model.predict(bad)
    with pytest.raises(ValueError, match="`observation` holds NaN"):
        model.predict_sequence(bad)
    obs = np.zeros(3, np.float32)
    with pytest.raises(ValueError, match="`prev_action` must be finite and within the action bounds"):
        model.predict_sequence(obs, prev_action=np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="`prev_action` must be finite and within the action bounds"):
        model.predict_sequence(obs, prev_action=np.array([5.0, 0.0]))  # the bounds are [-2, 3]
    with pytest.raises(ValueError, match="`prev_action` has shape"):
        model.predict_sequence(obs, prev_action=np.zeros(3))
    assert model.predict_sequence(obs, prev_action=np.array([3.0, -2.0])).shape == (3, 2)  # the bounds themselves


def test_sac_replay_buffer_is_refused_and_the_current_one_kept(tmp_path):
    sac = SAC("MlpPolicy", CadenceEnv(), learning_starts=10, batch_size=16, policy_kwargs=dict(net_arch=[8]))
    sac.learn(20)
    sac.save_replay_buffer(tmp_path / "sac_buffer.pkl")
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=10, **TINY)
    model.learn(20)
    current = model.replay_buffer
    with pytest.raises(TypeError, match="not a SequenceReplayBuffer"):
        model.load_replay_buffer(tmp_path / "sac_buffer.pkl")
    assert model.replay_buffer is current and current.size() == 20
    model.learn(10, reset_num_timesteps=False)
    # a buffer SRL saved loads fine
    model.save_replay_buffer(tmp_path / "srl_buffer.pkl")
    model.load_replay_buffer(tmp_path / "srl_buffer.pkl")
    assert model.replay_buffer.size() == 30


@pytest.mark.parametrize("arch", [(0,), (16, -1), (8.5,)])
def test_non_positive_dynamics_layers_are_refused(arch):
    with pytest.raises(ValueError, match="hidden layer sizes must be integers >= 1"):
        SRL("MlpSequencePolicy", CadenceEnv(), dynamics_net_arch=arch)


INTERRUPTED_RUN = """
from stable_baselines3.common.callbacks import BaseCallback
from sb3_srl import SRL
from tests.envs import CadenceEnv


class Interrupt(BaseCallback):
    def _on_step(self):
        if self.num_timesteps >= 10:
            raise KeyboardInterrupt
        return True


tiny = dict(net_arch=[8], gru_hidden_size=8)
model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=5, policy_kwargs=tiny)
model.learn(100, callback=Interrupt(), progress_bar=True)  # the interrupt ends the program, as Ctrl-C would
"""


def test_progress_bar_is_closed_when_learn_is_interrupted():
    """After Ctrl-C in learn() nothing is left open for interpreter exit (no "Exception ignored in tqdm.__del__")."""
    run = subprocess.run([sys.executable, "-c", INTERRUPTED_RUN], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert run.returncode != 0 and "KeyboardInterrupt" in run.stderr, run.stderr[-2000:]
    assert "Exception ignored" not in run.stderr, run.stderr[-2000:]


def test_ctrl_c_in_the_training_cli_saves_what_was_trained(tmp_path, monkeypatch, capsys):
    from sb3_srl.__main__ import main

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
