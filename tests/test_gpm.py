"""GPM on SAC: the switching rule, the multi-step critic target, the prefix critic, plans past L, save/load, bad input."""

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import GPM, evaluate_fas
from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.buffers import WindowSamples
from sb3_srl.common.type_aliases import SequencePredictor
from sb3_srl.gpm import PrefixCritic
from tests.conftest import HANG_TIMEOUT
from tests.envs import CadenceEnv, SpacesEnv

ROOT = Path(__file__).resolve().parents[1]

TINY = dict(policy_kwargs=dict(net_arch=dict(pi=[12], qf=[12]), gru_hidden_size=12), batch_size=16)


def gpm(env=None, **kwargs):
    env = env if env is not None else CadenceEnv()
    return GPM("MlpPolicy", env, **{"plan_length": 3, "learning_starts": 20, "seed": 0, **TINY, **kwargs})


class FirstDimensionCritic(th.nn.Module):
    """A hand-made critic: the value of prefix m of a plan is its action m's first entry (both replicas)."""

    def forward(self, obs, plans):
        return plans[..., 0], plans[..., 0] + 1.0


def with_fresh_plans(model, plans):
    """The generator returns ``plans`` (scaled), whatever the state."""
    model.policy.generate = lambda obs, n, deterministic=False, with_log_prob=False: (th.as_tensor(plans), None)
    model.critic = FirstDimensionCritic()
    return model


def plans_in_progress(pending, remaining):
    """The queue of envs executing ``pending[i, :remaining[i]]``, next action first."""
    queue = ActionQueue.empty(len(remaining), pending.shape[1], pending.shape[2:])
    for i, left in enumerate(remaining):
        queue.push([i], pending[i : i + 1, :left])
    return queue


def test_the_switching_rule_on_a_hand_made_critic():
    model = gpm()
    epsilon = model.switch_epsilon
    assert epsilon == pytest.approx(np.log(2.0))  # softplus(0), the authors' initial epsilon
    fresh = np.zeros((4, 3, 2), np.float32)
    fresh[:, :, 0] = [0.9, 0.8, 0.7]
    old = np.zeros((4, 3, 2), np.float32)
    old[:, :, 0] = [[0.1, 0.0, 0.0], [0.5, 0.6, 0.0], [0.0, 0.0, 0.0], [-0.9, -0.9, -0.9]]
    # env 0: one action left, compared at head 0: 0.9 - 0.1 > epsilon, switch
    # env 1: two left, head 1: 0.8 - 0.6 < epsilon, keep; env 2: its plan ran out, switch
    # env 3: three left, head 2: 0.7 + 0.9 > epsilon, switch
    with_fresh_plans(model, fresh)
    state = plans_in_progress(old, [1, 2, 0, 3])
    actions, new_state, switched, executed = model.step_plans(np.zeros((4, 3), np.float32), state, deterministic=True)
    np.testing.assert_array_equal(switched, [True, False, True, True])
    np.testing.assert_array_equal(executed, [2, 1, 3, 0])
    np.testing.assert_allclose(actions[:, 0], [0.9, 0.5, 0.9, 0.9])
    # Shifted by one: a switched env has L - 1 = 2 actions left, the kept one its 1 remaining
    np.testing.assert_array_equal(new_state.remaining, [2, 1, 2, 2])
    np.testing.assert_allclose(new_state.pending()[:, 0, 0], [0.8, 0.6, 0.8, 0.8])
    # An episode start switches whatever the values: env 1 would keep
    scaled, _ = model.predict(np.zeros((4, 3)), state, episode_start=np.array([False, True, False, False]), deterministic=True)
    np.testing.assert_allclose(model.policy.scale_action(scaled)[:, 0], [0.9, 0.9, 0.9, 0.9], atol=1e-6)
    # In training the switch is drawn with probability sigmoid(delta - epsilon): one half at delta = epsilon
    many_old = np.zeros((4000, 3, 2), np.float32)
    many_old[:, 1, 0] = 0.8 - epsilon
    with_fresh_plans(model, np.repeat(fresh[:1], 4000, axis=0))
    np.random.seed(0)
    _, _, switched, _ = model.step_plans(np.zeros((4000, 3), np.float32), plans_in_progress(many_old, np.full(4000, 2)), False)
    assert 0.47 < switched.mean() < 0.53
    # Far from epsilon the draw is certain, without an overflow warning (critics' values reach the hundreds)
    far = np.zeros((2, 3, 2), np.float32)
    far[:, 1, 0] = [-500.0, 500.0]
    with_fresh_plans(model, np.repeat(fresh[:1], 2, axis=0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _, _, switched, _ = model.step_plans(np.zeros((2, 3), np.float32), plans_in_progress(far, np.full(2, 2)), False)
    np.testing.assert_array_equal(switched, [True, False])


def test_the_multi_step_target_against_a_plain_loop():
    model = gpm(gamma=0.9)
    th.manual_seed(0)
    obs = th.randn(4, 4, 3)
    actions = th.rand(4, 3, 2) * 2 - 1
    rewards = th.tensor([[1.0, 2.0, 3.0], [1.0, 2.0, 0.0], [5.0, 0.0, 0.0], [1.0, 2.0, 3.0]])
    # 0: a whole window; 1: terminated at its second transition; 2: truncated at its first; 3: the whole window
    terminated = th.tensor([[0.0, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]])
    mask = th.tensor([[1.0, 1, 1, 1], [1, 1, 1, 0], [1, 1, 0, 0], [1, 1, 1, 1]])
    windows = WindowSamples(obs, actions, rewards, terminated, mask)
    # The mean plans, so that the loop below sees the same tau' as the target
    model.policy.generate = lambda o, n, deterministic=False, with_log_prob=False, f=model.policy.generate: f(o, n, True, True)
    horizons = th.tensor([3, 2, 1, 1])
    alpha = th.tensor(0.2)
    target = model.critic_target_values(windows, horizons, alpha)
    for i, n in enumerate(horizons.tolist()):
        expected = sum(0.9**k * rewards[i, k].item() for k in range(n))
        if not terminated[i, n - 1]:
            next_obs = obs[i : i + 1, n]
            plan, log_prob = model.policy.generate(next_obs, 3)
            value = min(q[0, -1].item() for q in model.critic_target(next_obs, plan)) - 0.2 * log_prob.sum().item()
            expected += 0.9**n * value
        assert target[i].item() == pytest.approx(expected, rel=1e-5, abs=1e-5), i
    # the terminated window does not bootstrap, the truncated one does
    assert target[1].item() == pytest.approx(1.0 + 0.9 * 2.0)


def test_horizons_are_one_for_half_the_batch_and_clipped_at_the_episode_end():
    model = gpm(plan_length=4)
    mask = th.ones(1000, 5)
    mask[::2, 3:] = 0  # every other window: its episode ends after two transitions
    windows = WindowSamples(th.zeros(1000, 5, 3), th.zeros(1000, 4, 2), th.zeros(1000, 4), th.zeros(1000, 4), mask)
    th.manual_seed(0)
    horizons = model.draw_horizons(windows)
    assert (horizons[:500] == 1).all()
    assert set(horizons[500::2].tolist()) == {1, 2} and set(horizons[501::2].tolist()) == {1, 2, 3, 4}


def test_the_prefix_critic_gives_one_value_per_prefix_and_is_causal():
    model = gpm()
    critic = model.critic
    assert isinstance(critic, PrefixCritic) and len(critic.q_networks) == 2
    obs, plans = th.randn(5, 3), th.rand(5, 7, 2)
    values = critic(obs, plans)
    assert [v.shape for v in values] == [(5, 7), (5, 7)]
    changed = plans.clone()
    changed[:, 4] = -changed[:, 4]
    for before, after in zip(values, critic(obs, changed)):
        th.testing.assert_close(before[:, :4], after[:, :4])
        assert not th.allclose(before[:, 4:], after[:, 4:])


def test_budgets_count_primitive_steps_and_the_critic_trains_on_executed_windows():
    env = DummyVecEnv([lambda i=i: CadenceEnv(env_id=i) for i in range(2)])
    model = gpm(env, learning_starts=10)
    model.learn(57)
    assert model.num_timesteps == 58  # two envs step together
    assert model.replay_buffer.pos == 29 and model._n_updates > 0
    assert np.isfinite(model.switch_epsilon) and 1.0 <= model.mean_commitment <= 3.0
    model.learn(10, reset_num_timesteps=False)
    assert model.num_timesteps == 68


def test_gpm_trains_on_float64_observations():
    """MuJoCo's observations are float64: the critic's replay windows keep the buffer's dtype."""
    model = GPM("MlpPolicy", "InvertedPendulum-v5", learning_starts=30, batch_size=8, policy_kwargs=dict(net_arch=[12]))
    assert model.replay_buffer.observations.dtype == np.float64
    model.learn(60)
    assert model._n_updates > 0


def test_plans_past_the_plan_length_and_fas_evaluation():
    model = gpm(learning_starts=10).learn(40)
    assert isinstance(model, SequencePredictor)
    obs = np.zeros((2, 3), np.float32)
    plan = model.predict_sequence(obs, 7)
    assert plan.shape == (2, 7, 2)
    np.testing.assert_allclose(plan[:, :3], model.predict_sequence(obs, 3), atol=1e-6)
    assert np.all(plan >= -2.0) and np.all(plan <= 3.0)
    with pytest.warns(UserWarning, match="normalised by their own span"):
        result = evaluate_fas(model, lambda: CadenceEnv(), asls=[1, 2, 4], n_eval_episodes=2, max_reward=50.0, offset=-50.0)
    assert np.isfinite(result.fas)
    mean, _ = evaluate_policy(model, DummyVecEnv([lambda: Monitor(CadenceEnv())]), n_eval_episodes=2)
    assert np.isfinite(mean)


def test_save_and_load_keep_every_network_and_the_switching_state(tmp_path):
    model = gpm(learning_starts=10).learn(60)
    model.save(tmp_path / "gpm")
    loaded = GPM.load(tmp_path / "gpm")
    assert loaded.switch_epsilon == model.switch_epsilon and loaded.mean_commitment == model.mean_commitment
    assert loaded.plan_length == 3 and loaded.target_commitment == 1.5
    for name in ["actor", "critic", "critic_target"]:
        for a, b in zip(getattr(model, name).state_dict().values(), getattr(loaded, name).state_dict().values()):
            th.testing.assert_close(a, b)
    obs = np.array([[0.0, 1.0, 0.0]], np.float32)
    np.testing.assert_allclose(loaded.predict_sequence(obs, 5), model.predict_sequence(obs, 5))
    assert loaded.epsilon_optimizer.state_dict()["state"]  # its Adam moments came back too
    loaded.set_env(DummyVecEnv([lambda: CadenceEnv()]))
    loaded.learn(10, reset_num_timesteps=False)


def test_replay_buffers_it_can_window_load_and_others_are_refused(tmp_path):
    from stable_baselines3 import SAC

    from sb3_srl import SRL

    model = gpm(learning_starts=10).learn(30)
    model.save_replay_buffer(tmp_path / "gpm.pkl")
    resumed = gpm(learning_starts=10)
    resumed.load_replay_buffer(tmp_path / "gpm.pkl")
    buffer = resumed.replay_buffer
    assert buffer.size() == 30 and buffer.episode_starts.all()  # no window joins the file's last transition to a new one
    np.testing.assert_array_equal(buffer.starts, model.replay_buffer.starts)
    resumed.learn(10, reset_num_timesteps=False)
    assert buffer.size() == 40 and buffer.starts[30].all()
    # SRL's buffer records episode starts too
    srl = SRL("MlpSequencePolicy", CadenceEnv(), seq_len=3, learning_starts=10, batch_size=16, buffer_size=100).learn(20)
    srl.save_replay_buffer(tmp_path / "srl.pkl")
    resumed.load_replay_buffer(tmp_path / "srl.pkl")
    assert resumed.replay_buffer.size() == 20
    kept = resumed.replay_buffer
    # SAC's does not, and a buffer of another env does not fit: both refused, the current buffer kept
    sac = SAC("MlpPolicy", CadenceEnv(), learning_starts=10, batch_size=16, policy_kwargs=dict(net_arch=[8])).learn(20)
    sac.save_replay_buffer(tmp_path / "sac.pkl")
    with pytest.raises(TypeError, match=r"holds a ReplayBuffer, not an EpisodeReplayBuffer.*current buffer is kept"):
        resumed.load_replay_buffer(tmp_path / "sac.pkl")
    assert resumed.replay_buffer is kept
    GPM("MlpPolicy", "Pendulum-v1", plan_length=3, buffer_size=100, **TINY).save_replay_buffer(tmp_path / "pendulum.pkl")
    with pytest.raises(ValueError, match="observation shape"):
        resumed.load_replay_buffer(tmp_path / "pendulum.pkl")
    assert resumed.replay_buffer is kept
    resumed.learn(10, reset_num_timesteps=False)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(plan_length=0), "`plan_length` must be an integer >= 1"),
        (dict(plan_length=2.5), "`plan_length` must be an integer >= 1"),
        (dict(plan_length=2000), "at most 1024"),
        (dict(target_commitment=4.0), r"`target_commitment` must be a number of steps in \[1, plan_length=3\]"),
        (dict(target_commitment=0.5), "`target_commitment`"),
        (dict(epsilon_learning_rate=0.0), "`epsilon_learning_rate` must be a positive number"),
        (dict(replay_buffer_class=object), "EpisodeReplayBuffer"),
        (dict(use_sde=True), "gSDE"),
        (dict(policy_kwargs=dict(net_arch=dict(pi=[8], qf=[]))), "at least one layer"),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        gpm(**kwargs)


def test_dict_observations_and_unknown_policies_are_clear_errors():
    # SB3 would ask for a MultiInputPolicy, which GPM does not have
    with pytest.raises(TypeError, match=r"GPM does not support Dict observation spaces.*FlattenObservation"):
        gpm(SpacesEnv(spaces.Dict({"a": spaces.Box(-1, 1, (3,))}), spaces.Box(-1, 1, (2,))))
    with pytest.raises(ValueError, match=r"GPM has no policy 'CnnPolicy'; its policies are 'MlpPolicy'"):
        GPM("CnnPolicy", CadenceEnv())
    # images are Box observations, flattened as SAC's MlpPolicy does
    image = spaces.Box(0, 255, (8, 8, 3), np.uint8)
    model = gpm(SpacesEnv(image, spaces.Box(-1, 1, (2,))), buffer_size=100).learn(30)
    assert model.replay_buffer.observations.dtype == np.uint8


def test_a_bad_predict_state_or_observation_is_a_clear_error():
    model = gpm()
    with pytest.raises(ValueError, match="state returned by the previous predict"):
        model.predict(np.zeros((2, 3)), state=(np.zeros((3, 3, 2)), np.zeros(3)))
    with pytest.raises(ValueError, match="`episode_start` has 3 entries for 2"):
        model.predict(np.zeros((2, 3)), episode_start=np.ones(3, dtype=bool))
    # Six numbers for a 3-d observation were read as two observations, and the first's action returned
    with pytest.raises(ValueError, match="Unexpected observation shape"):
        model.predict(np.zeros(6))


def test_its_own_replanning_is_evaluated_on_one_env_of_a_gpm_model():
    """It follows one env: more would be stepped with that env's plans and their episodes left uncounted."""
    from sb3_srl import TempoRL
    from sb3_srl.gpm import evaluate_own_replanning
    from sb3_srl.temporl import evaluate_own_repeats

    model = gpm()
    with pytest.raises(ValueError, match=r"takes a VecEnv of one env, got one of 2: make one with .*make_vec_env"):
        evaluate_own_replanning(model, DummyVecEnv([lambda: CadenceEnv()] * 2), n_eval_episodes=1)
    with pytest.raises(TypeError, match="evaluate_own_replanning takes a VecEnv of one env, got CadenceEnv"):
        evaluate_own_replanning(model, CadenceEnv(), n_eval_episodes=1)
    with pytest.raises(TypeError, match="evaluate_own_repeats takes a TempoRL model, got GPM"):
        evaluate_own_repeats(model, DummyVecEnv([lambda: CadenceEnv()]), n_eval_episodes=1)
    temporl = TempoRL("MlpPolicy", CadenceEnv(), policy_kwargs=dict(net_arch=[8]), skip_net_arch=[8])
    with pytest.raises(TypeError, match="evaluate_own_replanning takes a GPM model, got TempoRL"):
        evaluate_own_replanning(temporl, DummyVecEnv([lambda: CadenceEnv()]), n_eval_episodes=1)
    with pytest.raises(ValueError, match="evaluate_own_repeats takes a VecEnv of one env, got one of 2"):
        evaluate_own_repeats(temporl, DummyVecEnv([lambda: CadenceEnv()] * 2), n_eval_episodes=1)
    # an env of another task, before its first step (an action space of another size would have been stepped)
    other = DummyVecEnv([lambda: CadenceEnv(action_dim=3)])
    with pytest.raises(ValueError, match="Action spaces do not match"):
        evaluate_own_replanning(model, other, n_eval_episodes=1)
    with pytest.raises(ValueError, match="Action spaces do not match"):
        evaluate_own_repeats(temporl, other, n_eval_episodes=1)
    assert other.envs[0].unwrapped.log == []


@pytest.mark.slow
def test_the_harness_runs_gpm_and_evaluates_its_own_replanning(tmp_path):
    """``reproduce.py --algos gpm``: J is the plan length; the record has FAS and GPM's return with its own replanning."""
    out = tmp_path / "results"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "reproduce.py"), "run", "--env", "Pendulum-v1", "--algos", "gpm"]
    cmd += ["--js", "3", "--seeds", "0", "--budget", "400", "--learning-starts", "200", "--eval-freq", "200"]
    cmd += ["--eval-episodes", "1", "--fas-episodes", "1", "--jobs", "1", "--out", str(out)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_TIMEOUT)
    assert result.returncode == 0, result.stderr[-3000:]
    record = json.loads((out / "gpm-3-s0.json").read_text())
    assert record["config"]["plan_length"] == 3 and record["config"]["batch_size"] == 64 and record["asls"][::15] == [1, 30]
    own = record["own_replanning_final"]
    assert 1.0 <= own["steps_per_plan"] <= 3.0 and own["plans_per_episode"] >= 200 / 3
    assert GPM.load(out / "models" / "gpm-3-s0" / "final_model.zip").num_timesteps == 400
    summary = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "reproduce.py"), "summary", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=HANG_TIMEOUT,
    )
    assert summary.returncode == 0 and "| GPM-3 | 3 | 1 |" in summary.stdout, summary.stderr[-2000:]
