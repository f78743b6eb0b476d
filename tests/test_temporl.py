"""TempoRL on SAC: the skip buffer's sub-segments, the skip target, held actions, budgets, save/load, bad input."""

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import TempoRL
from sb3_srl.temporl import SkipSamples
from tests.envs import CadenceEnv, SpacesEnv

TINY = dict(policy_kwargs=dict(net_arch=[16]), skip_net_arch=[16], batch_size=16)


def always_repeat(model, n):
    """Every decision picks repeat n (no exploration), so that a repetition's entries can be counted by hand."""
    model._choose_repeat = lambda obs, actions: np.full(len(obs), n)
    model.skip_exploration = 0.0
    return model


def test_the_skip_buffer_holds_every_sub_segment_of_each_repetition():
    """Repeats of 3 inside episodes of 3-8 steps, cut short by a termination (even episodes) or a truncation (odd)."""
    env = CadenceEnv()
    model = always_repeat(
        TempoRL("MlpPolicy", DummyVecEnv([lambda: env]), max_skip=3, learning_starts=0, gamma=0.9, **TINY), 3
    )
    model.learn(40)
    log = env.log  # (episode, t, action) of every primitive step
    expected = []
    for index, (episode, t, _) in enumerate(log):
        length = env.episode_length(episode)
        start = t - t % 3  # the repetition this step belongs to: decisions at t = 0, 3, 6, ... of each episode
        ended = t + 1 == length
        for k in range(t, start - 1, -1):  # newest sub-segment first, as they are added
            rewards = [-np.sum(np.square(log[index - t + i][2])) for i in range(k, t + 1)]
            discounted = sum(0.9**i * r for i, r in enumerate(rewards))
            expected.append((episode, k, t + 1 - k, t + 1, discounted, ended and episode % 2 == 0))
    buffer = model.skip_buffer
    assert buffer.size() == len(expected)
    stored = [
        (
            int(buffer.observations[i, 2]),
            int(buffer.observations[i, 1]),
            int(buffer.lengths[i]),
            int(buffer.next_observations[i, 1]),
        )
        for i in range(buffer.size())
    ]
    assert stored == [entry[:4] for entry in expected]
    np.testing.assert_allclose(buffer.rewards[: buffer.size()], [entry[4] for entry in expected], rtol=1e-5)
    # Terminations are terminal, truncations (odd episodes) are not: they bootstrap
    np.testing.assert_array_equal(buffer.terminated[: buffer.size()], [float(entry[5]) for entry in expected])
    assert any(entry[5] for entry in expected) and any(e[3] == env.episode_length(e[0]) and not e[5] for e in expected)
    # n (n + 1) / 2 entries per repetition of n steps: the full repeats of 3 give 6
    full = [entry for entry in expected if entry[0] == 1 and entry[3] <= 3]
    assert len(full) == 6


def test_the_action_is_held_for_the_chosen_repeat_and_the_budget_counts_primitive_steps():
    env = CadenceEnv()
    model = always_repeat(TempoRL("MlpPolicy", DummyVecEnv([lambda: env]), max_skip=4, learning_starts=0, **TINY), 4)
    model.learn(37)
    assert model.num_timesteps == 37 and model.replay_buffer.size() == 37 and len(env.log) == 37
    for episode in {e for e, _, _ in env.log}:
        actions = [a for e, _, a in env.log if e == episode]
        for start in range(0, len(actions), 4):
            block = actions[start : start + 4]
            assert all(np.array_equal(a, block[0]) for a in block)  # held for 4 steps, or until the episode ends
            if start + 4 < len(actions):
                assert not np.array_equal(actions[start + 4], block[0])  # a new decision after them


def test_the_skip_target_is_the_discounted_segment_reward_plus_sac_s_soft_value():
    model = TempoRL("MlpPolicy", CadenceEnv(), max_skip=3, learning_starts=0, gamma=0.9, **TINY)
    model.learn(30)
    samples = SkipSamples(
        observations=th.tensor([[0.0, 1.0, 0.0], [0.0, 2.0, 1.0]]),
        actions=th.tensor([[0.1, -0.2], [0.5, 0.5]]),
        lengths=th.tensor([2, 3]),
        next_observations=th.tensor([[0.0, 3.0, 0.0], [0.0, 5.0, 1.0]]),
        rewards=th.tensor([-1.0, -2.0]),
        terminated=th.tensor([0.0, 1.0]),
    )
    th.manual_seed(0)
    loss = model.skip_loss(samples)
    th.manual_seed(0)
    with th.no_grad():
        next_actions, log_prob = model.actor.action_log_prob(samples.next_observations)
        q = th.min(th.cat(model.critic_target(samples.next_observations, next_actions), dim=1), dim=1).values
        value = q - th.exp(model.log_ent_coef).flatten() * log_prob
        target = th.stack([-1.0 + 0.9**2 * value[0], th.tensor(-2.0)])  # the second terminated: no bootstrap
        predicted = model.skip_net(samples.observations, samples.actions)
    th.testing.assert_close(loss, ((th.stack([predicted[0, 1], predicted[1, 2]]) - target) ** 2).mean())


def test_predict_holds_its_actions_and_save_load_keeps_the_skip_network(tmp_path):
    model = TempoRL("MlpPolicy", CadenceEnv(), max_skip=5, learning_starts=0, **TINY)
    model.learn(40)
    obs = np.array([[0.0, 1.0, 0.0], [1.0, 2.0, 3.0]], np.float32)
    action, repeat = model.predict_skip(obs)
    assert action.shape == (2, 2) and repeat.shape == (2,) and set(repeat.tolist()) <= set(range(1, 6))
    # predict re-decides only once the repeat has run out (or at an episode start)
    first, state = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(first, action)
    for _ in range(int(repeat.min()) - 1):
        again, state = model.predict(obs * 0 + 7.0, state=state, deterministic=True)
        np.testing.assert_array_equal(again, action)
    np.testing.assert_array_equal(state.remaining, repeat - repeat.min())
    model.save(tmp_path / "temporl.zip")
    loaded = TempoRL.load(tmp_path / "temporl.zip")
    assert loaded.max_skip == 5
    for ours, theirs in zip(loaded.skip_net.parameters(), model.skip_net.parameters()):
        assert th.equal(ours, theirs)
    loaded_action, loaded_repeat = loaded.predict_skip(obs)
    np.testing.assert_array_equal(loaded_action, action)
    np.testing.assert_array_equal(loaded_repeat, repeat)
    mean, _ = evaluate_policy(model, make_vec_env(lambda: CadenceEnv(), n_envs=1), n_eval_episodes=2)
    assert np.isfinite(mean)
    with pytest.raises(ValueError, match="`state` must be the state returned"):
        model.predict(obs, state="junk")
    batch = np.zeros((2, *model.observation_space.shape), np.float32)
    with pytest.raises(ValueError, match="`episode_start` has 3 entries for 2 observation"):
        model.predict(batch, episode_start=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match="Unexpected observation shape"):
        model.predict(np.zeros((2, model.observation_space.shape[0] + 2), np.float32))
    for predict in (model.predict, lambda o: model.predict_sequence(o, n_actions=2)):
        with pytest.raises(ValueError, match="`observation` holds NaN or inf values"):
            predict(np.full_like(batch, np.nan))


def test_the_replay_buffer_file_carries_the_skip_buffer(tmp_path):
    model = TempoRL("MlpPolicy", CadenceEnv(), max_skip=4, learning_starts=0, buffer_size=500, **TINY)
    model.learn(30)
    entries = model.skip_buffer.size()
    assert entries >= 30
    model.save(tmp_path / "temporl.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    assert not hasattr(model.replay_buffer, "temporl_skip_buffer")
    # A run continued from the model and its buffer (the RL Zoo's -i with --save-replay-buffer, a checkpoint)
    resumed = TempoRL.load(tmp_path / "temporl.zip", env=CadenceEnv())
    resumed.load_replay_buffer(tmp_path / "buffer.pkl")
    assert resumed.replay_buffer.size() == model.replay_buffer.size() and resumed.skip_buffer.size() == entries
    for name in ("observations", "actions", "lengths", "next_observations", "rewards", "terminated"):
        np.testing.assert_array_equal(getattr(resumed.skip_buffer, name), getattr(model.skip_buffer, name))
    assert not hasattr(resumed.replay_buffer, "temporl_skip_buffer")
    resumed.learn(10, reset_num_timesteps=False)
    assert resumed.skip_buffer.size() > entries
    # SAC reads the file as a plain replay buffer
    sac = SAC("MlpPolicy", CadenceEnv(), buffer_size=500, policy_kwargs=dict(net_arch=[16]))
    sac.load_replay_buffer(tmp_path / "buffer.pkl")
    assert sac.replay_buffer.size() == model.replay_buffer.size()
    # and a buffer SAC collected loads into TempoRL with an empty skip buffer, saying so
    sac = SAC("MlpPolicy", CadenceEnv(), buffer_size=500, learning_starts=100, policy_kwargs=dict(net_arch=[16])).learn(20)
    sac.save_replay_buffer(tmp_path / "sac_buffer.pkl")
    with pytest.warns(UserWarning, match="holds no skip buffer"):
        resumed.load_replay_buffer(tmp_path / "sac_buffer.pkl")
    assert resumed.skip_buffer.size() == 0 and resumed.replay_buffer.size() == 20
    # a buffer of another env is refused and the current buffers kept
    other = TempoRL("MlpPolicy", "Pendulum-v1", max_skip=4, buffer_size=100, **TINY)
    other.save_replay_buffer(tmp_path / "pendulum.pkl")
    kept = resumed.replay_buffer, resumed.skip_buffer
    with pytest.raises(ValueError, match="observation shape"):
        resumed.load_replay_buffer(tmp_path / "pendulum.pkl")
    assert (resumed.replay_buffer, resumed.skip_buffer) == kept


@pytest.mark.parametrize(
    "observation_space, match",
    [
        (spaces.Dict({"a": spaces.Box(-1, 1, (3,))}), "TempoRL does not support Dict observation spaces"),
        (spaces.Box(0, 255, (16, 16, 3), np.uint8), "flat \\(1-d\\) Box observations only"),
    ],
)
def test_unsupported_observations_and_policies_are_clear_errors(observation_space, match):
    # SB3 would ask for a MultiInputPolicy, which TempoRL does not have, or allocate a skip buffer of flattened pixels
    with pytest.raises(TypeError, match=match):
        TempoRL("MlpPolicy", SpacesEnv(observation_space, spaces.Box(-1, 1, (2,))))
    with pytest.raises(ValueError, match=r"TempoRL has no policy 'MultiInputPolicy'; its policies are 'MlpPolicy'.*Flatten"):
        TempoRL("MultiInputPolicy", CadenceEnv())


@pytest.mark.parametrize("skip_net_arch", [[0], [-4], "big", 256, [64, 2.5]])
def test_bad_skip_net_arch(skip_net_arch):
    # torch would build a zero-width layer, or fail inside with a message about tensor sizes
    with pytest.raises(ValueError, match=r"`skip_net_arch` must be a list of hidden layer sizes, integers >= 1"):
        TempoRL("MlpPolicy", CadenceEnv(), skip_net_arch=skip_net_arch)
    assert TempoRL("MlpPolicy", CadenceEnv(), skip_net_arch=(32, 16)).skip_net_arch == [32, 16]


@pytest.mark.parametrize("max_skip", [0, -3, 2.5, True])
def test_bad_max_skip(max_skip):
    with pytest.raises(ValueError, match=r"`max_skip` must be an integer >= 1 \(the longest repeat"):
        TempoRL("MlpPolicy", CadenceEnv(), max_skip=max_skip)
    with pytest.raises(ValueError, match="`skip_exploration` must be a probability"):
        TempoRL("MlpPolicy", CadenceEnv(), skip_exploration=1.5)


def test_evaluation_with_its_own_repeats_and_at_forced_intervals():
    from sb3_srl import evaluate_fas
    from sb3_srl.temporl import evaluate_own_repeats

    model = always_repeat(TempoRL("MlpPolicy", CadenceEnv(), max_skip=3, learning_starts=0, **TINY), 3)
    model.learn(30)
    env = make_vec_env(lambda: CadenceEnv(), n_envs=1)
    result = evaluate_own_repeats(model, env, n_eval_episodes=4)
    # CadenceEnv's first four episodes last 3, 4, 5 and 6 steps: 1, 2, 2 and 2 decisions of 3 steps each
    assert result["decisions_per_episode"] == pytest.approx(7 / 4) and result["mean_repeat"] == 3.0
    assert np.isnan(result["mean_repeat_ms"])  # CadenceEnv has no dt
    # FAS forces the interval: its own repeat length (3 here) is ignored, an action is chosen at every decision
    chosen = []
    policy_predict = model.policy.predict
    model.policy.predict = lambda *args, **kwargs: chosen.append(1) or policy_predict(*args, **kwargs)
    fas = evaluate_fas(model, CadenceEnv(), asls=(1, 2, 4), n_eval_episodes=2, offset=100.0, max_reward=100.0)
    model.policy.predict = policy_predict
    assert len(chosen) == 2 * sum(fas.decisions_per_episode)
    assert fas.decisions_per_episode[0] > fas.decisions_per_episode[2]

    class HeldAtEachObservation:
        """What FAS must measure: the action chosen at each observation, repeated by the wrapper for the ASL"""

        observation_space, action_space = model.observation_space, model.action_space

        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            return model.predict_skip(observation, deterministic)[0], None

    held = evaluate_fas(
        HeldAtEachObservation(), CadenceEnv(), asls=(1, 2, 4), n_eval_episodes=2, offset=100.0, max_reward=100.0
    )
    assert held.mean_returns == fas.mean_returns and held.decisions_per_episode == fas.decisions_per_episode
    obs = np.zeros((2, *model.observation_space.shape), np.float32)
    plans = model.predict_sequence(obs, n_actions=5)
    assert plans.shape == (2, 5, *model.action_space.shape) and (plans == plans[:, :1]).all()
    assert model.predict_sequence(obs[0], n_actions=5).shape == (5, *model.action_space.shape)
    with pytest.raises(ValueError, match="`n_actions` must be an integer >= 1"):
        model.predict_sequence(obs, n_actions=0)
