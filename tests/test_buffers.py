"""SRL's replay buffer: previous actions per env, consecutive splits, memory, and refusing buffers without them."""

import os
import pathlib

import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.save_util import save_to_pkl
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import SRL, SequenceReplayBuffer
from sb3_srl.srl.buffers import SequenceReplayBufferSamples
from sb3_srl.srl.micro_batches import split_samples
from tests.conftest import SMALL, TINY
from tests.envs import CadenceEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]


def make_cadence_vec_env(n_envs: int = 3, action_dim: int = 2) -> DummyVecEnv:
    return DummyVecEnv([lambda i=i: CadenceEnv(env_id=i, action_dim=action_dim) for i in range(n_envs)])


def test_replay_buffer_contents():
    env = make_cadence_vec_env(3, action_dim=2)
    model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=0, batch_size=8, seed=2, **SMALL)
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


def test_sac_replay_buffer_is_refused_and_the_current_one_kept(tmp_path):
    sac = SAC("MlpPolicy", CadenceEnv(), learning_starts=10, batch_size=16, policy_kwargs=dict(net_arch=[8]))
    sac.learn(20)
    sac.save_replay_buffer(tmp_path / "sac_buffer.pkl")
    model = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=10, **TINY, batch_size=16, seed=0)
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
    # its next transition starts an episode: zero previous action, and no latent window joins it to the file's last
    assert model.replay_buffer.episode_starts.all()


@pytest.mark.parametrize("algo", ["srl", "temporl", "gpm"])
def test_a_file_of_something_else_is_refused_and_the_current_buffer_kept(tmp_path, algo):
    """SB3 installs what it read before checking it: ours keep their buffer whatever the file held."""
    from sb3_srl import GPM, TempoRL

    make = {
        "srl": lambda: SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=5, **TINY, batch_size=8),
        "temporl": lambda: TempoRL("MlpPolicy", CadenceEnv(), max_skip=3, learning_starts=5, batch_size=8),
        "gpm": lambda: GPM("MlpPolicy", CadenceEnv(), plan_length=3, learning_starts=5, batch_size=8),
    }
    model = make[algo]().learn(10)
    current = model.replay_buffer
    save_to_pkl(tmp_path / "not_a_buffer.pkl", {"observations": current.observations})
    with pytest.raises(AssertionError, match="must inherit from ReplayBuffer"):
        model.load_replay_buffer(tmp_path / "not_a_buffer.pkl")
    assert model.replay_buffer is current
    model.learn(10, reset_num_timesteps=False)
    assert current.size() == 20


def test_a_buffer_of_other_spaces_is_refused_and_the_current_one_kept(tmp_path):
    other = SRL("MlpSequencePolicy", CadenceEnv(action_dim=3), seq_len=3, learning_starts=5, **TINY, batch_size=8)
    other.learn(10)
    other.save_replay_buffer(tmp_path / "other.pkl")
    model = SRL("MlpSequencePolicy", CadenceEnv(action_dim=2), seq_len=3, learning_starts=5, **TINY, batch_size=8)
    model.learn(10)
    current = model.replay_buffer
    with pytest.raises(ValueError, match=r"action dimension 3 .* this model has \(3,\), 2 and 1\. The current buffer is kept"):
        model.load_replay_buffer(tmp_path / "other.pkl")
    assert model.replay_buffer is current
    model.learn(10, reset_num_timesteps=False)  # and training goes on with it
    assert current.size() == 20


def test_a_memory_efficient_buffer_is_refused_and_the_current_one_kept(tmp_path):
    """Saved by a version that allowed it: its episode-ending transitions hold the reset observation as next one."""
    env = CadenceEnv()
    old = SequenceReplayBuffer(
        64, env.observation_space, env.action_space, optimize_memory_usage=True, handle_timeout_termination=False
    )
    save_to_pkl(tmp_path / "efficient.pkl", old)
    model = SRL("MlpSequencePolicy", env, seq_len=3, learning_starts=5, **TINY, batch_size=8)
    model.learn(10)
    current = model.replay_buffer
    with pytest.raises(ValueError, match=r"optimize_memory_usage=True, which SRL no longer supports.*current buffer is kept"):
        model.load_replay_buffer(tmp_path / "efficient.pkl")
    assert model.replay_buffer is current and current.size() == 10


@pytest.mark.filterwarnings("ignore:learn\\(\\) ended")
@pytest.mark.parametrize("buffer_size", [1000, 23])
def test_a_buffer_pickled_before_the_starts_column_derives_it(tmp_path, buffer_size):
    """sb3-srl 0.1 buffers (checkpoints of long runs) have no ``starts``: loading derives it, windows unchanged."""
    env = make_cadence_vec_env(2)
    model = SRL("MlpSequencePolicy", env, seq_len=3, learning_starts=1000, buffer_size=buffer_size, seed=0, **TINY)
    model.learn(30)
    model.learn(12)  # the envs are reset mid-episode: only the zero previous actions record it
    buffer = model.replay_buffer
    old = SequenceReplayBuffer.__new__(SequenceReplayBuffer)
    old.__setstate__({key: value for key, value in vars(buffer).items() if key != "starts"})
    # The oldest row of a full buffer lost its predecessor; no window reads its flag (a window never wraps onto it)
    rows = np.arange(buffer.buffer_size) != buffer.pos if buffer.full else slice(None)
    assert buffer.full == (buffer_size == 23) and buffer.starts[rows].any()
    np.testing.assert_array_equal(old.starts[rows], buffer.starts[rows])
    np.random.seed(1)
    expected = buffer.sample_windows(300, 5).mask
    np.random.seed(1)
    th.testing.assert_close(old.sample_windows(300, 5).mask, expected)
    # and through SB3's pickle, as load_replay_buffer reads it
    del buffer.starts
    model.save_replay_buffer(tmp_path / "old.pkl")
    model.load_replay_buffer(tmp_path / "old.pkl")
    np.testing.assert_array_equal(model.replay_buffer.starts[rows], old.starts[rows])
