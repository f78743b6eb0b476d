"""The SRL algorithm: shapes, decision cadence, replay buffer, save/load, determinism, logging."""

import os

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.logger import configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_srl import SRL, DynamicsModelLearner, DynamicsModelTrainer, SequenceReplayBuffer
from sb3_srl.srl.buffers import SequenceReplayBufferSamples, split_samples
from tests.envs import CadenceEnv

TINY = dict(policy_kwargs=dict(net_arch=dict(pi=[16], qf=[16]), gru_hidden_size=16), dynamics_net_arch=(16,))


def make_cadence_vec_env(n_envs: int = 3, action_dim: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda i=i: CadenceEnv(env_id=i, action_dim=action_dim) for i in range(n_envs)])


def test_shapes_and_dtypes():
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=3, learning_starts=0, batch_size=16, seed=0, **TINY)
    obs = model.get_env().reset()
    action, state = model.predict(obs)
    assert action.shape == (1, 1) and action.dtype == np.float32
    queue, step, prev = state
    assert queue.shape == (1, 3, 1) and step.tolist() == [1] and prev.shape == (1, 1)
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
    model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=10, batch_size=8, **TINY)
    model.learn(40)
    assert model.num_timesteps == 40
    lengths = sorted({int(info["l"]) for info in model.ep_info_buffer})
    assert lengths and set(lengths) <= {CadenceEnv(1).episode_length(e) for e in range(6)}


@pytest.mark.parametrize("seq_len", [1, 4])
def test_decision_cadence_and_no_leak_across_episodes(seq_len):
    env = make_cadence_vec_env(3)
    model = SRL("MlpSequencePolicy", env, seq_len=seq_len, learning_starts=0, batch_size=8, seed=1, **TINY)
    planned = {}  # (env_id, episode, t) -> planned sequence in env units
    calls = []
    plan = model.policy.plan

    def spy(obs, prev_action, n_actions, deterministic):
        out = plan(obs, prev_action, n_actions, deterministic)
        calls.append(len(obs))
        for row, seq, prev in zip(
            obs.cpu().numpy(), model.policy.unscale_action(out.cpu().numpy()), prev_action.cpu().numpy()
        ):
            key = tuple(int(v) for v in (row[0], row[2], row[1]))
            assert key not in planned
            planned[key] = (seq, prev)
        return out

    model.policy.plan = spy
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


def test_replay_buffer_contents():
    env = make_cadence_vec_env(3, action_dim=2)
    model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=0, batch_size=8, seed=2, **TINY)
    model.learn(60)
    buffer = model.replay_buffer
    assert isinstance(buffer, SequenceReplayBuffer) and buffer.pos == 20
    for env_id in range(3):
        log = env.envs[env_id].log
        low, high = np.array([-2.0, -2.0]), np.array([3.0, 3.0])
        for row, (episode, t, action) in enumerate(log):
            np.testing.assert_array_equal(buffer.observations[row, env_id], [env_id, t, episode])
            scaled = 2.0 * (action - low) / (high - low) - 1.0
            np.testing.assert_allclose(buffer.actions[row, env_id], scaled, atol=1e-5)
            expected_prev = np.zeros(2) if t == 0 else buffer.actions[row - 1, env_id]
            np.testing.assert_allclose(buffer.prev_actions[row, env_id], expected_prev, atol=1e-6)
            end = t + 1 == CadenceEnv(env_id).episode_length(episode)
            # next obs of a finished episode is its terminal observation, not the reset one
            np.testing.assert_array_equal(buffer.next_observations[row, env_id], [env_id, t + 1, episode])
            assert buffer.dones[row, env_id] == float(end)
            assert buffer.timeouts[row, env_id] == float(end and episode % 2 == 1)
    sample = buffer.sample(32)
    assert sample.prev_actions.shape == sample.actions.shape == (32, 2)


def test_replay_buffer_derives_prev_actions_per_env():
    """Each env's previous action is its previous row's, zeros after its episode ended, after start_episodes and at first."""
    env = CadenceEnv()
    buffer = SequenceReplayBuffer(8, env.observation_space, env.action_space, n_envs=2)  # 4 rows of 2 envs
    obs = np.zeros((2, 3))

    def add(actions, dones):
        buffer.add(obs, obs, np.array(actions, dtype=np.float32), np.zeros(2), np.array(dones), [{}, {}])

    add([[0.1, 0.1], [0.2, 0.2]], [False, True])
    add([[0.3, 0.3], [0.4, 0.4]], [False, False])
    add([[0.5, 0.5], [0.6, 0.6]], [True, False])
    buffer.start_episodes()  # e.g. the envs were reset by a new learn()
    add([[0.7, 0.7], [0.8, 0.8]], [False, False])
    add([[0.9, 0.9], [1.0, 1.0]], [False, False])  # the buffer is full: this row overwrites row 0
    expected = [[[0.7, 0.7], [0.8, 0.8]], [[0.1, 0.1], [0.0, 0.0]], [[0.3, 0.3], [0.4, 0.4]], [[0.0, 0.0], [0.0, 0.0]]]
    np.testing.assert_allclose(buffer.prev_actions, expected)
    # sampled together with their transitions (same env indices)
    data = buffer.sample(64)
    rows = {round(float(a[0]), 3): round(float(p[0]), 3) for a, p in zip(data.actions.numpy(), data.prev_actions.numpy())}
    assert rows == {0.9: 0.7, 1.0: 0.8, 0.3: 0.1, 0.4: 0.0, 0.5: 0.3, 0.6: 0.4, 0.7: 0.0, 0.8: 0.0}


def test_split_samples_into_consecutive_views():
    columns = [th.arange(10.0).reshape(5, 2) + k for k in range(6)]
    samples = SequenceReplayBufferSamples(*columns)  # discounts: None
    parts = split_samples(samples, 2)
    assert [len(part.observations) for part in parts] == [2, 2, 1]
    for name, column in zip(SequenceReplayBufferSamples._fields, columns):
        th.testing.assert_close(th.cat([getattr(part, name) for part in parts]), column)
    assert all(part.discounts is None for part in parts)
    assert parts[1].actions.data_ptr() == samples.actions[2:].data_ptr()  # views, not copies


def resident_kb_of(array: np.ndarray) -> int:
    """Resident kB of the memory mappings that hold ``array`` (Linux's /proc/self/smaps; the kernel may split one)."""
    low, high = array.ctypes.data, array.ctypes.data + array.nbytes
    total, overlaps = 0, False
    with open("/proc/self/smaps") as smaps:
        for line in smaps:
            head = line.split()[0]
            if "-" in head and ":" not in head:
                start, end = (int(bound, 16) for bound in head.split("-"))
                overlaps = start < high and low < end
            elif overlaps and head == "Rss:":
                total += int(line.split()[1])
    return total


@pytest.mark.skipif(not os.path.exists("/proc/self/smaps"), reason="reads Linux's /proc/self/smaps")
def test_replay_buffer_commits_prev_action_memory_as_written():
    """Like SB3's own columns, prev_actions takes memory only as rows are written (a large buffer starts small)."""
    env = CadenceEnv(action_dim=2)
    # 64 MB per action column: above glibc's largest mmap threshold, so the column is a mapping of its own
    buffer = SequenceReplayBuffer(8_000_000, env.observation_space, env.action_space)
    assert buffer.prev_actions.shape == buffer.actions.shape and buffer.prev_actions.dtype == buffer.actions.dtype
    assert resident_kb_of(buffer.prev_actions) < 1024
    buffer.prev_actions[: len(buffer.prev_actions) // 2] = 1.0  # written rows do count
    assert resident_kb_of(buffer.prev_actions) > 30_000


def test_save_load_round_trip(tmp_path):
    settings = dict(seq_len=4, learning_starts=50, batch_size=32, seed=3, actor_micro_batch_size=16)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", **settings, **TINY)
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


def test_load_on_cpu_from_other_device(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", device="cpu", **TINY)
    model.save(tmp_path / "m.zip")
    loaded = SRL.load(tmp_path / "m.zip", device="cpu")
    assert loaded.device.type == "cpu" and next(loaded.dynamics.parameters()).device.type == "cpu"


def run_for_determinism(seed):
    model = SRL(
        "MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=30, batch_size=16, seed=seed, device="cpu", **TINY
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
        model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=20, batch_size=16, **TINY)
        model.learn(60)
        assert model.num_timesteps == 60
        mean, std = evaluate_policy(model, env, n_eval_episodes=2)
        assert np.isfinite(mean) and -2000 < mean <= 0
    finally:
        env.close()


def test_logging_tensorboard_and_progress_bar(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=100, batch_size=16, tensorboard_log=str(tmp_path), **TINY)
    model.learn(400, progress_bar=True, log_interval=1)
    assert any("events.out.tfevents" in f for _, _, files in os.walk(tmp_path) for f in files)
    csv_model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=100, batch_size=16, **TINY)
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


def test_user_callbacks_do_not_remove_the_model_learner():
    from stable_baselines3.common.callbacks import CheckpointCallback

    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=10, batch_size=8, **TINY)
    before = [p.clone() for p in model.dynamics.parameters()]
    model.learn(30, callback=CheckpointCallback(10**6, "/tmp/unused"))
    assert any(not th.equal(a, b) for a, b in zip(before, model.dynamics.parameters()))


def test_dynamics_learner_next_to_sac(tmp_path, monkeypatch):
    sac = SAC("MlpPolicy", "Pendulum-v1", learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16]), seed=0)
    learner = DynamicsModelLearner(net_arch=(32,), learning_rate=1e-3)
    updates = []
    train_step = DynamicsModelTrainer.train_step
    monkeypatch.setattr(DynamicsModelTrainer, "train_step", lambda self, data: updates.append(1) or train_step(self, data))
    sac.learn(250, callback=learner)
    # one model update per SAC gradient step
    assert len(updates) == sac._n_updates == 200
    data = sac.replay_buffer.sample(256)
    untrained = DynamicsModelTrainer(sac.observation_space, sac.action_space, net_arch=(32,))
    with th.no_grad():
        mse = th.mean((learner.dynamics(data.observations, data.actions) - data.next_observations) ** 2).item()
        untrained_mse = th.mean((untrained.dynamics(data.observations, data.actions) - data.next_observations) ** 2).item()
    assert mse < 0.5 * untrained_mse, (mse, untrained_mse)

    learner.save(tmp_path / "dyn.pt")
    other = DynamicsModelLearner()
    other.load(tmp_path / "dyn.pt", sac.observation_space, sac.action_space)
    obs, act = data.observations.numpy()[:5], data.actions.numpy()[:5]
    np.testing.assert_array_equal(learner.predict(obs, act), other.predict(obs, act))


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


def test_termination_model_learns_terminations_and_round_trips(tmp_path):
    box = spaces.Box(-1, 1, (3,))
    trainer = DynamicsModelTrainer(
        box, spaces.Box(-1, 1, (1,)), net_arch=(32,), learning_rate=3e-3, device="cpu", termination=True
    )
    gen = th.Generator().manual_seed(0)

    def batch(n=256):
        next_obs = th.rand(n, 3, generator=gen) * 2 - 1
        # Terminated on arriving past 0.5 in the first coordinate (as a pole angle past its bound)
        return ReplayBufferSamples(th.zeros(n, 3), th.zeros(n, 1), next_obs, (next_obs[:, :1] > 0.5).float(), th.zeros(n, 1))

    for _ in range(300):
        trainer.train_step(batch())
    test = batch(1000)
    with th.no_grad():
        predicted = th.sigmoid(trainer.termination(test.next_observations)) > 0.5
    assert (predicted.float() == test.dones.flatten()).float().mean() > 0.95
    # Saved with the model and loaded back; a trainer without one refuses the saved state
    state = trainer.state_dict()
    other = DynamicsModelTrainer(box, spaces.Box(-1, 1, (1,)), net_arch=(32,), device="cpu", termination=True)
    other.load_state_dict(state)
    assert all(th.equal(a, b) for a, b in zip(trainer.termination.parameters(), other.termination.parameters()))
    with pytest.raises(ValueError, match="termination model"):
        DynamicsModelTrainer(box, spaces.Box(-1, 1, (1,)), net_arch=(32,), device="cpu").load_state_dict(state)


def test_srl_termination_model_save_load(tmp_path):
    model = SRL("MlpSequencePolicy", "Pendulum-v1", termination_model=True, learning_starts=10, batch_size=8, **TINY)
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


def test_adam_is_fused_unless_the_optimizer_is_chosen():
    """PyTorch's fused Adam by default (the same update, fewer passes); a user's optimizer_kwargs are kept as given."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seed=0)
    optimizers = [model.actor.optimizer, model.critic.optimizer, model.dynamics_trainer.optimizer]
    assert all(optimizer.defaults["fused"] for optimizer in optimizers)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", policy_kwargs=dict(optimizer_kwargs=dict(eps=1e-5)), seed=0)
    assert not model.critic.optimizer.defaults["fused"] and model.critic.optimizer.defaults["eps"] == 1e-5
    model = SRL("MlpSequencePolicy", "Pendulum-v1", policy_kwargs=dict(optimizer_class=th.optim.RMSprop), seed=0)
    assert isinstance(model.actor.optimizer, th.optim.RMSprop)
