"""Bad input gets a clear, early error."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import SRL
from tests.envs import CadenceEnv, NanEnv

TINY = dict(policy_kwargs=dict(net_arch=[8], gru_hidden_size=8), dynamics_net_arch=(8,))


class SpacesEnv(gym.Env):
    def __init__(self, observation_space, action_space):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed=None, options=None):
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


FLAT = spaces.Box(-1, 1, (3,), np.float32)
ACT = spaces.Box(-1, 1, (2,), np.float32)


@pytest.mark.parametrize(
    "observation_space, action_space, match",
    [
        (FLAT, spaces.Discrete(3), "continuous \\(Box\\) action space"),
        (FLAT, spaces.MultiDiscrete([2, 2]), "continuous \\(Box\\) action space"),
        (FLAT, spaces.Box(-np.inf, np.inf, (2,), np.float32), "bounded action space"),
        (FLAT, spaces.Box(np.array([-1.0, -1.0], np.float32), np.array([1.0, np.inf], np.float32)), "bounded action space"),
        (spaces.Dict({"a": FLAT}), ACT, "Dict observation spaces yet"),
        (spaces.Box(0, 255, (32, 32, 3), np.uint8), ACT, "image observations are not supported yet"),
        (spaces.Discrete(4), ACT, "flat \\(1-d\\) Box observations"),
    ],
)
def test_unsupported_spaces(observation_space, action_space, match):
    with pytest.raises((TypeError, ValueError), match=match):
        SRL("MlpSequencePolicy", SpacesEnv(observation_space, action_space))


@pytest.mark.parametrize("name", ["seq_len", "policy_delay", "actor_micro_batch_size"])
@pytest.mark.parametrize("value", [0, -1, 2.5, "4", True, None])
def test_bad_integers(name, value):
    if name == "actor_micro_batch_size" and value is None:
        assert SRL("MlpSequencePolicy", CadenceEnv(), actor_micro_batch_size=None, **TINY).actor_micro_batch_size is None
        return
    with pytest.raises(ValueError, match=f"`{name}` must be an integer >= 1"):
        SRL("MlpSequencePolicy", CadenceEnv(), **{name: value})


def test_numpy_integer_seq_len_is_fine():
    assert SRL("MlpSequencePolicy", CadenceEnv(), seq_len=np.int64(3), **TINY).seq_len == 3


def test_unsupported_options():
    with pytest.raises(ValueError, match="gSDE"):
        SRL("MlpSequencePolicy", CadenceEnv(), use_sde=True)
    with pytest.raises(ValueError, match="n_steps=1"):
        SRL("MlpSequencePolicy", CadenceEnv(), n_steps=3)
    with pytest.raises(TypeError, match="SequenceReplayBuffer"):
        SRL("MlpSequencePolicy", CadenceEnv(), replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match="tau"):
        SRL("MlpSequencePolicy", CadenceEnv(), dynamics_tau=0.0)
    with pytest.raises(ValueError, match="gru_hidden_size"):
        SRL("MlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(gru_hidden_size=0))
    with pytest.raises(ValueError, match="actor_ema_tau"):
        SRL("MlpSequencePolicy", CadenceEnv(), actor_ema_tau=0.0)
    with pytest.raises(ValueError, match="`backprop_through_model` must be True or False"):
        SRL("MlpSequencePolicy", CadenceEnv(), backprop_through_model="yes")
    with pytest.raises(ValueError, match="actor_ema_tau"):
        SRL("MlpSequencePolicy", CadenceEnv(), actor_ema_tau=0.01, policy_kwargs=dict(actor_ema=False))


def test_train_seq_len_shorter_than_seq_len(tmp_path):
    with pytest.raises(ValueError, match="`train_seq_len` must be an integer >= 1"):
        SRL("MlpSequencePolicy", CadenceEnv(), train_seq_len=0)
    with pytest.raises(ValueError, match=r"`train_seq_len` \(3\) must be >= `seq_len` \(4\)"):
        SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4, train_seq_len=3)
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=2, train_seq_len=4, **TINY)
    model.save(tmp_path / "model.zip")
    # A load override of either must agree with the saved value of the other
    with pytest.raises(ValueError, match=r"`train_seq_len` \(4\) must be >= `seq_len` \(6\)"):
        SRL.load(tmp_path / "model.zip", seq_len=6)
    with pytest.raises(ValueError, match=r"`train_seq_len` \(1\) must be >= `seq_len` \(2\)"):
        SRL.load(tmp_path / "model.zip", train_seq_len=1)
    assert SRL.load(tmp_path / "model.zip").train_seq_len == 4


def test_bad_prediction_state_and_n_actions():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4, **TINY)
    _, state = model.predict(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="state"):
        model.predict(np.zeros((3, 3), np.float32), state=state)
    with pytest.raises(ValueError, match="n_actions"):
        model.predict_sequence(np.zeros(3, np.float32), n_actions=0)


@pytest.mark.parametrize("where, what", [("obs", "observation"), ("reward", "reward")])
def test_non_finite_values_during_training(where, what):
    env = DummyVecEnv([lambda: NanEnv(bad_step=7, where=where)])
    model = SRL("MlpSequencePolicy", env, learning_starts=3, batch_size=2, **TINY)
    with pytest.raises(ValueError, match=f"non-finite \\(NaN or inf\\) {what} in env 0 at step 7"):
        model.learn(20)
    buffer = model.replay_buffer
    assert buffer.pos == 6, "the bad step must not be written to the buffer"
    assert np.all(np.isfinite(buffer.observations)) and np.all(np.isfinite(buffer.next_observations))
    assert np.all(np.isfinite(buffer.rewards))
