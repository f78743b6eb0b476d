"""The SRL algorithm: shapes, decision cadence, save/load, determinism, logging, and bad input to each."""

import copy
import io
import os
import pathlib
import pickle
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_srl import SRL, MlpSequencePolicy, SequenceVecWrapper, evaluate_fas
from tests.conftest import HANG_TIMEOUT, SMALL, TINY
from tests.envs import CadenceEnv, NanEnv, SpacesEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]


def make_cadence_vec_env(n_envs: int = 3, action_dim: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda i=i: CadenceEnv(env_id=i, action_dim=action_dim) for i in range(n_envs)])


def test_shapes_and_dtypes():
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=3, learning_starts=0, batch_size=16, seed=0, **SMALL)
    obs = model.get_env().reset()
    action, state = model.predict(obs)
    assert action.shape == (1, 1) and action.dtype == np.float32
    queue, remaining, prev = state
    assert queue.shape == (1, 3, 1) and remaining.tolist() == [2] and prev.shape == (1, 1)
    single_action, _ = model.predict(obs[0])
    assert single_action.shape == (1,)
    for k in (1, 3, 7):
        seq = model.predict_sequence(obs, n_actions=k)
        assert seq.shape == (1, k, 1) and seq.dtype == np.float32
        assert np.all(seq >= -2.0) and np.all(seq <= 2.0)
    assert model.predict_sequence(obs[0], 5).shape == (5, 1)
    # deterministic sequences are reproducible, stochastic ones are not
    np.testing.assert_array_equal(model.predict_sequence(obs, 6), model.predict_sequence(obs, 6))
    assert not np.allclose(
        model.predict_sequence(obs, 6, deterministic=False), model.predict_sequence(obs, 6, deterministic=False)
    )
    # the first actions of a longer deterministic unroll are the shorter unroll
    np.testing.assert_allclose(model.predict_sequence(obs, 9)[:, :3], model.predict_sequence(obs, 3), atol=1e-6)

    obs_t = th.as_tensor(obs)
    actions, log_prob = model.actor.rollout(obs_t, th.zeros(1, 1), 4, with_log_prob=True)
    assert actions.shape == (1, 4, 1) and log_prob.shape == (1, 4)
    assert actions.dtype == th.float32 and log_prob.dtype == th.float32

    model.learn(64)
    assert model.replay_buffer.prev_actions.shape == model.replay_buffer.actions.shape


def test_num_timesteps_and_monitor_count_primitive_steps():
    env = make_vec_env(lambda: CadenceEnv(env_id=1), n_envs=2)
    model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=10, batch_size=8, **SMALL)
    model.learn(40)
    assert model.num_timesteps == 40
    lengths = sorted({int(info["l"]) for info in model.ep_info_buffer})
    assert lengths and set(lengths) <= {CadenceEnv(1).episode_length(e) for e in range(6)}


@pytest.mark.parametrize("seq_len", [1, 4])
def test_decision_cadence_and_no_leak_across_episodes(seq_len):
    env = make_cadence_vec_env(3)
    model = SRL("MlpSequencePolicy", env, seq_len=seq_len, learning_starts=0, batch_size=8, seed=1, **SMALL)
    planned = {}  # (env_id, episode, t) -> planned sequence in env units
    calls = []
    plan = model._plan_exploration  # what exploration consults at each decision

    def spy(obs, prev_action):
        out = plan(obs, prev_action)
        calls.append(len(obs))
        for row, seq, prev in zip(
            obs.cpu().numpy(), model.policy.unscale_action(out.cpu().numpy()), prev_action.cpu().numpy()
        ):
            key = tuple(int(v) for v in (row[0], row[2], row[1]))
            assert key not in planned
            planned[key] = (seq, prev)
        return out

    model._plan_exploration = spy
    model.learn(90)
    n_decisions = 0
    for env_id in range(3):
        log = env.envs[env_id].log
        assert len(log) == 30
        for episode, t, action in log:
            start = t - t % seq_len
            # the policy was consulted exactly at t = 0, J, 2J, ... of each episode ...
            assert (env_id, episode, start) in planned
            seq, prev = planned[(env_id, episode, start)]
            # ... and every executed action is the matching action of that episode's own sequence
            np.testing.assert_allclose(action, seq[t % seq_len], rtol=1e-5, atol=1e-5)
            if t == 0:
                np.testing.assert_array_equal(prev, 0.0)
            n_decisions += t % seq_len == 0
    assert len(planned) == n_decisions == sum(calls)


def test_save_load_round_trip(tmp_path):
    settings = dict(seq_len=4, learning_starts=50, batch_size=32, seed=3, actor_micro_batch_size=16)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", **settings, **SMALL)
    model.learn(150)
    obs = np.array([[0.3, -0.9, 1.5], [1.0, 0.0, 0.0]], dtype=np.float32)
    path = tmp_path / "srl.zip"
    model.save(path)
    model.save_replay_buffer(tmp_path / "buffer.pkl")

    loaded = SRL.load(path)  # no env needed
    assert loaded.seq_len == 4 and loaded.policy_delay == 4 and loaded.actor_micro_batch_size == 16
    np.testing.assert_array_equal(model.predict_sequence(obs, 10), loaded.predict_sequence(obs, 10))
    for name in ("dynamics", "dynamics_target"):
        for a, b in zip(
            getattr(model.dynamics_trainer, name).parameters(), getattr(loaded.dynamics_trainer, name).parameters()
        ):
            th.testing.assert_close(a, b, rtol=0, atol=0)
    for a, b in zip(model.critic_target.parameters(), loaded.critic_target.parameters()):
        th.testing.assert_close(a, b, rtol=0, atol=0)
    th.testing.assert_close(model.log_ent_coef, loaded.log_ent_coef)
    assert loaded.dynamics_trainer.optimizer.state_dict()["state"], "the model's optimizer state was lost"
    assert str(loaded.dynamics_trainer.optimizer.state_dict()["state"][0]["step"]) == str(
        model.dynamics_trainer.optimizer.state_dict()["state"][0]["step"]
    )

    loaded.set_env(make_vec_env("Pendulum-v1", n_envs=1))
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    np.testing.assert_array_equal(loaded.replay_buffer.prev_actions, model.replay_buffer.prev_actions)
    before = [p.clone() for p in loaded.dynamics.parameters()]
    loaded.learn(40, reset_num_timesteps=False)
    assert loaded.num_timesteps == 190
    assert any(not th.equal(a, b) for a, b in zip(before, loaded.dynamics.parameters())), "training did not continue"


def test_a_trained_model_can_be_copied_and_pickled(tmp_path):
    """As SAC can: learn() keeps no reference to its callbacks, which hold learn()'s globals (modules, not picklable)."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=50, batch_size=16, seed=0, **TINY)
    model.learn(80, callback=CheckpointCallback(1000, str(tmp_path)))
    obs = model.get_env().reset()
    copied = copy.deepcopy(model)
    np.testing.assert_array_equal(copied.predict_sequence(obs, 6), model.predict_sequence(obs, 6))
    unpickled = pickle.loads(pickle.dumps(model))
    np.testing.assert_array_equal(unpickled.predict_sequence(obs, 6), model.predict_sequence(obs, 6))
    copied.learn(20, reset_num_timesteps=False)
    assert copied.num_timesteps == 100 and model.num_timesteps == 80


def test_load_on_cpu_from_other_device(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", device="cpu", **SMALL)
    model.save(tmp_path / "m.zip")
    loaded = SRL.load(tmp_path / "m.zip", device="cpu")
    assert loaded.device.type == "cpu" and next(loaded.dynamics.parameters()).device.type == "cpu"


def run_for_determinism(seed):
    model = SRL(
        "MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=30, batch_size=16, seed=seed, device="cpu", **SMALL
    )
    model.set_logger(configure(None, []))
    losses = []
    train = model.train

    def recording_train(gradient_steps, batch_size):
        train(gradient_steps, batch_size)
        losses.append(dict(model.logger.name_to_value))

    model.train = recording_train
    model.learn(100)
    return model.replay_buffer.actions[: model.replay_buffer.pos].copy(), losses


def test_determinism():
    actions_a, losses_a = run_for_determinism(7)
    actions_b, losses_b = run_for_determinism(7)
    actions_c, _ = run_for_determinism(8)
    np.testing.assert_array_equal(actions_a, actions_b)
    assert losses_a == losses_b and len(losses_a) == 70
    assert not np.array_equal(actions_a, actions_c)


def test_evaluate_policy_and_subproc_vec_env():
    env = SubprocVecEnv([lambda: gym.make("Pendulum-v1") for _ in range(2)])
    try:
        model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=20, batch_size=16, **SMALL)
        model.learn(60)
        assert model.num_timesteps == 60
        mean, std = evaluate_policy(model, env, n_eval_episodes=2)
        assert np.isfinite(mean) and -2000 < mean <= 0
    finally:
        env.close()


def test_logging_tensorboard_and_progress_bar(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=100, batch_size=16, tensorboard_log=str(tmp_path), **SMALL)
    model.learn(400, progress_bar=True, log_interval=1)
    assert any("events.out.tfevents" in f for _, _, files in os.walk(tmp_path) for f in files)
    csv_model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=100, batch_size=16, **SMALL)
    csv_model.set_logger(configure(str(tmp_path / "csv"), ["csv"]))
    csv_model.learn(600, log_interval=1)
    header = (tmp_path / "csv" / "progress.csv").read_text().splitlines()[0].split(",")
    for key in (
        "train/actor_loss",
        "train/critic_loss",
        "train/dynamics_loss",
        "train/ent_coef",
        "train/ent_coef_loss",
        "rollout/ep_rew_mean",
        "rollout/ep_len_mean",
        "time/fps",
        "time/total_timesteps",
    ):
        assert key in header, key


def test_policy_kwargs_shape_the_networks():
    from torch import nn

    model = SRL(
        "MlpSequencePolicy",
        "Pendulum-v1",
        policy_kwargs=dict(net_arch=dict(pi=[32, 16], qf=[24]), gru_hidden_size=12, activation_fn=nn.Tanh, n_critics=3),
        dynamics_net_arch=(20, 10),
    )
    encoder = [m for m in model.actor.encoder if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in encoder] == [(3, 32), (32, 16), (16, 12)]
    assert any(isinstance(m, nn.Tanh) for m in model.actor.encoder)
    assert model.actor.gru.hidden_size == 12 and model.actor.gru.input_size == 1
    assert len(model.critic.q_networks) == 3 and model.critic.q_networks[0][0].out_features == 24
    dynamics = [m for m in model.dynamics.net if isinstance(m, nn.Linear)]
    assert [(m.in_features, m.out_features) for m in dynamics] == [(4, 20), (20, 10), (10, 3)]


def test_srl_termination_model_save_load(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", termination_model=True, learning_starts=10, batch_size=8, **SMALL)
    model.learn(20)
    model.save(tmp_path / "m.zip")
    loaded = SRL.load(tmp_path / "m.zip")
    assert loaded.termination_model and loaded.dynamics_trainer.termination is not None
    for a, b in zip(model.dynamics_trainer.termination.parameters(), loaded.dynamics_trainer.termination.parameters()):
        assert th.equal(a.cpu(), b.cpu())
    with pytest.raises(ValueError, match="cannot switch the termination model"):
        SRL.load(tmp_path / "m.zip", termination_model=False)
    with pytest.raises(ValueError, match="`termination_model` must be True or False"):
        SRL("MlpSequencePolicy", "Pendulum-v1", termination_model="yes")


def test_termination_model_is_the_default(tmp_path):
    """The default saves and loads its classifier; the paper's loss saves none."""
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY)
    assert model.termination_model and model.dynamics_trainer.termination is not None
    model.save(tmp_path / "default.zip")
    assert SRL.load(tmp_path / "default.zip").dynamics_trainer.termination is not None
    paper = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, termination_model=False, **TINY)
    paper.save(tmp_path / "paper.zip")
    loaded = SRL.load(tmp_path / "paper.zip")
    assert not loaded.termination_model and loaded.dynamics_trainer.termination is None
    with pytest.raises(ValueError, match=r"saved with termination_model=False.*cannot switch"):
        SRL.load(tmp_path / "paper.zip", termination_model=True)


def test_a_model_saved_with_training_kernels_loads_and_ignores_it(tmp_path):
    """Versions with C++ training kernels saved the choice; it never changed the maths."""
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY)
    model.training_kernels = "fused"
    model.save(tmp_path / "kernels.zip")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        loaded = SRL.load(tmp_path / "kernels.zip")
    assert not hasattr(loaded, "training_kernels")
    obs = np.zeros(3, np.float32)
    np.testing.assert_array_equal(loaded.predict_sequence(obs), model.predict_sequence(obs))


def test_adam_is_fused_unless_the_optimizer_is_chosen():
    """PyTorch's fused Adam by default (the same update, fewer passes); a user's optimizer_kwargs are kept as given."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seed=0)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.dynamics_trainer.optimizer]
    assert all(optimizer.defaults["fused"] for optimizer in optimizers)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-5)), seed=0)
    assert not model.critic.optimizer.defaults["fused"] and model.critic.optimizer.defaults["eps"] == 1e-5
    model = SRL("MlpSequencePolicy", "Pendulum-v1", policy_kwargs=dict(optimizer_class=th.optim.RMSprop), seed=0)
    assert isinstance(model.actor.optimizer, th.optim.RMSprop)


FLAT = spaces.Box(-1, 1, (3,), np.float32)


ACT = spaces.Box(-1, 1, (2,), np.float32)


@pytest.mark.parametrize(
    "observation_space, action_space, match",
    [
        (FLAT, spaces.Discrete(3), "continuous \\(Box\\) action space"),
        (FLAT, spaces.MultiDiscrete([2, 2]), "continuous \\(Box\\) action space"),
        (FLAT, spaces.Box(-np.inf, np.inf, (2,), np.float32), "bounded action space"),
        (FLAT, spaces.Box(np.array([-1.0, -1.0], np.float32), np.array([1.0, np.inf], np.float32)), "bounded action space"),
        (spaces.Dict({"a": FLAT}), ACT, "Dict observation spaces .its dynamics model predicts a flat state"),
        (spaces.Box(0, 255, (32, 32, 3), np.uint8), ACT, "image observations are not supported"),
        (spaces.Discrete(4), ACT, "flat \\(1-d\\) Box observations"),
    ],
)
def test_unsupported_spaces(observation_space, action_space, match):
    with pytest.raises((TypeError, ValueError), match=match):
        SRL("MlpSequencePolicy", SpacesEnv(observation_space, action_space))


@pytest.mark.parametrize("policy", ["MultiInputPolicy", "CnnPolicy", "MlpSequencePolicyy"])
def test_unknown_policy_names(policy):
    # SB3's own message ("Policy MultiInputPolicy unknown") names neither SRL's policies nor what to do instead
    with pytest.raises(ValueError, match=r"'MlpSequencePolicy', 'MlpPolicy', 'LatentMlpSequencePolicy'.*FlattenObservation"):
        SRL(policy, SpacesEnv(FLAT, ACT))


@pytest.mark.parametrize("name", ["seq_len", "policy_delay", "actor_micro_batch_size"])
@pytest.mark.parametrize("value", [0, -1, 2.5, "4", True, None])
def test_bad_integers(name, value):
    if name == "actor_micro_batch_size" and value is None:
        assert SRL("MlpSequencePolicy", CadenceEnv(), actor_micro_batch_size=None, **TINY).actor_micro_batch_size is None
        return
    with pytest.raises(ValueError, match=f"`{name}` must be (None or )?an integer"):
        SRL("MlpSequencePolicy", CadenceEnv(), **{name: value})


def test_seq_len_has_a_bound():
    with pytest.raises(ValueError, match=r"`seq_len` must be an integer in \[1, 1024\], got 1000000"):
        SRL("MlpSequencePolicy", CadenceEnv(), seq_len=10**6)
    assert SRL("MlpSequencePolicy", CadenceEnv(), seq_len=1024, **TINY).seq_len == 1024


def test_numpy_integer_seq_len_is_fine():
    assert SRL("MlpSequencePolicy", CadenceEnv(), seq_len=np.int64(3), **TINY).seq_len == 3


def test_unsupported_options():
    with pytest.raises(ValueError, match="gSDE"):
        SRL("MlpSequencePolicy", CadenceEnv(), use_sde=True)
    with pytest.raises(ValueError, match="n_steps=1"):
        SRL("MlpSequencePolicy", CadenceEnv(), n_steps=3)
    with pytest.raises(TypeError, match="SequenceReplayBuffer"):
        SRL("MlpSequencePolicy", CadenceEnv(), replay_buffer_class=ReplayBuffer)
    with pytest.raises(ValueError, match=r"optimize_memory_usage=True.*overwritten by the reset observation"):
        SRL(
            "MlpSequencePolicy",
            CadenceEnv(),
            optimize_memory_usage=True,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
        )
    with pytest.raises(ValueError, match="tau"):
        SRL("MlpSequencePolicy", CadenceEnv(), dynamics_tau=0.0)
    with pytest.raises(ValueError, match="gru_hidden_size"):
        SRL("MlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(gru_hidden_size=0))
    with pytest.raises(ValueError, match="`backprop_through_model` must be True or False"):
        SRL("MlpSequencePolicy", CadenceEnv(), backprop_through_model="yes")
    with pytest.raises(ValueError, match="`batch_size` must be an integer >= 1, got 0"):
        SRL("MlpSequencePolicy", CadenceEnv(), batch_size=0)


def test_mlp_policy_is_an_alias_of_the_sequence_policy():
    """As in sb3-contrib (TQC's "MlpPolicy" is its own policy): SAC code that names "MlpPolicy" runs SRL unchanged."""
    model = SRL("MlpPolicy", CadenceEnv(), seq_len=3, **TINY)
    assert type(model.policy) is MlpSequencePolicy
    assert model.predict_sequence(np.zeros(3, np.float32)).shape == (3, 2)


def test_bad_prediction_state_and_n_actions():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4, **TINY)
    _, state = model.predict(np.zeros((2, 3), np.float32))
    with pytest.raises(ValueError, match="state"):
        model.predict(np.zeros((3, 3), np.float32), state=state)
    for junk in ("junk", (1, 2), (np.zeros(3),) * 3):
        with pytest.raises(ValueError, match=r"`state` (must be the state returned|holds arrays of shapes)"):
            model.predict(np.zeros((2, 3), np.float32), state=junk)
    with pytest.raises(ValueError, match="`episode_start` has 3 entries for 2 observation"):
        model.predict(np.zeros((2, 3), np.float32), state=state, episode_start=np.ones(3, dtype=bool))
    # The caller's state is never modified
    before = [part.copy() for part in state]
    model.predict(np.zeros((2, 3), np.float32), state=state)
    assert all(np.array_equal(a, b) for a, b in zip(before, state))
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


def test_multi_dimensional_actions_keep_the_env_shape(tmp_path):
    """Box actions of shape (2, 2): trained past learning_starts, acting, sequences, the wrapper and FAS."""
    env = CadenceEnv(action_shape=(2, 2))
    model = SRL("MlpSequencePolicy", env, seq_len=3, learning_starts=20, **TINY, batch_size=16, seed=0)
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
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=4, learning_starts=10, **TINY, batch_size=16, seed=0)
    model.learn(30)
    buffer = io.BytesIO()
    model.save(buffer)
    for name, value in [("seq_len", 0), ("policy_delay", 0), ("seq_len", 2.5), ("actor_micro_batch_size", -1)]:
        buffer.seek(0)
        with pytest.raises(ValueError, match=f"`{name}` must be (None or )?an integer"):
            SRL.load(buffer, **{name: value})
    buffer.seek(0)
    with pytest.warns(UserWarning, match="trained with seq_len=4 as seq_len=8"):
        loaded = SRL.load(buffer, seq_len=8)
    assert loaded.seq_len == 8 and loaded.predict_sequence(np.zeros((1, 3), np.float32)).shape == (1, 8, 2)
    buffer.seek(0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the saved seq_len, given again: no warning
        assert SRL.load(buffer, seq_len=4).seq_len == 4
    # custom_objects replace saved attributes too: checked the same way, before anything is loaded
    for name, value in [("seq_len", 0), ("batch_size", 0), ("termination_model", "yes")]:
        buffer.seek(0)
        with pytest.raises(ValueError, match=f"`{name}` must be"):
            SRL.load(buffer, custom_objects={name: value})


def test_a_model_saved_with_the_memory_efficient_buffer_loads_with_the_standard_one(tmp_path):
    """Versions before SRL refused it saved the flag: the weights load, the buffer SB3 builds for them is the standard."""
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY)
    model.optimize_memory_usage = True  # as such a version saved it
    model.save(tmp_path / "efficient.zip")
    with pytest.warns(UserWarning, match="saved with optimize_memory_usage=True.*standard replay buffer"):
        loaded = SRL.load(tmp_path / "efficient.zip", env=CadenceEnv())
    assert not loaded.optimize_memory_usage and not loaded.replay_buffer.optimize_memory_usage
    with pytest.raises(ValueError, match="does not support `optimize_memory_usage=True`"):
        SRL.load(tmp_path / "efficient.zip", optimize_memory_usage=True)
    # the other SAC options SRL refuses at construction are refused as load overrides too
    for override, error, match in [
        (dict(n_steps=3), ValueError, "n_steps=1"),
        (dict(use_sde=True), ValueError, "gSDE"),
        (dict(replay_buffer_class=ReplayBuffer), TypeError, "SequenceReplayBuffer"),
    ]:
        with pytest.raises(error, match=match):
            SRL.load(tmp_path / "efficient.zip", **override)


def test_loading_onto_an_env_id_says_to_make_the_env(tmp_path):
    SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY).save(tmp_path / "srl.zip")
    with pytest.raises(TypeError, match=r"got the env id 'Pendulum-v1'.*gymnasium.make\('Pendulum-v1'\)"):
        SRL.load(tmp_path / "srl.zip", env="Pendulum-v1")
    assert SRL.load(tmp_path / "srl.zip", env=CadenceEnv()).seq_len == 3


def test_loading_a_model_of_another_algorithm_says_what_it_is(tmp_path):
    SAC("MlpPolicy", CadenceEnv(), policy_kwargs=dict(net_arch=[8])).save(tmp_path / "sac.zip")
    with pytest.raises(ValueError, match=r"not an SRL model: its policy is SACPolicy.*SAC.load.*sac:PATH"):
        SRL.load(tmp_path / "sac.zip")
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY)
    model._get_torch_save_params = lambda: (["policy", "actor.optimizer", "critic.optimizer"], [])
    model.save(tmp_path / "no_model.zip")
    with pytest.raises(
        ValueError, match=r"not its dynamics model \(dynamics_trainer.dynamics, dynamics_trainer.dynamics_target"
    ):
        SRL.load(tmp_path / "no_model.zip")


def test_nan_and_out_of_range_inputs_to_predict_are_refused():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, **TINY, batch_size=16, seed=0)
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


INTERRUPTED_RUN = """
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3 import SAC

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


@pytest.mark.slow
def test_progress_bar_is_closed_when_learn_is_interrupted():
    """After Ctrl-C in learn() nothing is left open for interpreter exit (no "Exception ignored in tqdm.__del__")."""
    run = subprocess.run(
        [sys.executable, "-c", INTERRUPTED_RUN], capture_output=True, text=True, timeout=HANG_TIMEOUT, cwd=ROOT
    )
    assert run.returncode != 0 and "KeyboardInterrupt" in run.stderr, run.stderr[-2000:]
    assert "Exception ignored" not in run.stderr, run.stderr[-2000:]


def test_lunar_lander_trains_where_box2d_is_installed():
    """The zoo's LunarLanderContinuous-v3 entry: a few hundred steps of SRL on it (Box2D, the box2d extra)."""
    pytest.importorskip("Box2D", reason="Box2D is not installed: pip install 'sb3-srl[box2d]'")
    model = SRL("MlpSequencePolicy", "LunarLanderContinuous-v3", seq_len=4, learning_starts=100, batch_size=32, **TINY)
    model.learn(300)
    assert model.num_timesteps == 300 and model.predict_sequence(np.zeros(8, np.float32)).shape == (4, 2)


def make_algorithm(name, env):
    """SRL, TempoRL or GPM of their defaults on ``env``: all three make and check the env the same way."""
    from sb3_srl import GPM, TempoRL

    classes = {"SRL": (SRL, "MlpSequencePolicy"), "TempoRL": (TempoRL, "MlpPolicy"), "GPM": (GPM, "MlpPolicy")}
    algorithm, policy = classes[name]
    return algorithm(policy, env)


@pytest.mark.parametrize("algorithm", ["SRL", "TempoRL", "GPM"])
def test_a_missing_physics_engine_names_the_install_command(monkeypatch, algorithm):
    import gymnasium

    def no_box2d(*args, **kwargs):
        raise gymnasium.error.DependencyNotInstalled("Box2D is not installed, you can install it by run `pip install swig`")

    monkeypatch.setattr(gymnasium, "make", no_box2d)
    with pytest.raises(ImportError, match=r"needs a physics engine that is not installed.*pip install \"sb3-srl\[box2d\]\""):
        make_algorithm(algorithm, "LunarLanderContinuous-v3")


@pytest.mark.parametrize("algorithm", ["SRL", "TempoRL", "GPM"])
def test_gymnasiums_vector_env_is_refused_with_sb3s_vec_env_as_the_fix(algorithm):
    import gymnasium

    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("Pendulum-v1")] * 2)
    message = rf"{algorithm}, like SB3, takes SB3's VecEnv, not Gymnasium's vector env \(SyncVectorEnv\).*make_vec_env\(env_id"
    with pytest.raises(TypeError, match=message):
        make_algorithm(algorithm, envs)
    envs.close()


def test_a_run_that_never_reaches_learning_starts_says_it_is_untrained():
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=50, **TINY)
    with pytest.warns(UserWarning, match=r"learn\(\) ended at 20 steps, before learning_starts=50: no gradient step"):
        model.learn(20)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model.learn(60, reset_num_timesteps=False, log_interval=1000)  # it trains now: no warning
        # No gradient steps asked for, past learning_starts: not a run that ended too early
        SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=30, gradient_steps=0, **TINY).learn(80)
