"""FAS: the score, evaluate_fas on SRL and SAC, FASEvalCallback, the CLI."""

import csv
import importlib.util
import json
import math
import os
import pickle
import shutil
import warnings

import gymnasium
import numpy as np
import pytest
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy
from stable_baselines3.common.vec_env import VecFrameStack, VecNormalize

from sb3_srl import DEFAULT_ASLS, GPM, SRL, FASEvalCallback, SequenceVecWrapper, evaluate_fas, fas
from sb3_srl.cli import fas as fas_cli
from sb3_srl.cli.fas import main as fas_main
from sb3_srl.common.utils import check_env_id
from sb3_srl.fas import evaluation as fas_evaluation
from sb3_srl.fas.score import fas_constants
from tests.conftest import SMALL
from tests.envs import ImageObservation, SplitObservation, image_pendulum


def test_default_asls():
    assert DEFAULT_ASLS == (1, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30)


def test_worked_example():
    for env_id, (offset, max_reward) in [("Pendulum-v1", (1550, 1350)), ("Hopper-v5", (0, 3600))]:
        returns = [max_reward - offset] * 16
        assert fas(returns, env_id=env_id) == pytest.approx(29 / 30)


def test_fas_by_hand_with_offset():
    asls = [1, 2, 4, 6, 30]
    returns = [-150.0, -300.0, -600.0, -900.0, -1500.0]
    # Pendulum: offset 1550, max 1350; trapezoids of widths 1, 2, 2, 24
    shifted = [1400.0, 1250.0, 950.0, 650.0, 50.0]
    area = 1 * (1400 + 1250) / 2 + 2 * (1250 + 950) / 2 + 2 * (950 + 650) / 2 + 24 * (650 + 50) / 2
    assert area == sum(w * (a + b) / 2 for w, a, b in zip([1, 2, 2, 24], shifted, shifted[1:]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # ASLs that span 1..30: the paper's scale, no warning
        assert fas(returns, asls, env_id="Pendulum-v1") == pytest.approx(area / (1350 * 30))


def test_fas_by_hand_without_offset_and_custom_constants():
    asls = [1, 2, 30]
    returns = [3000.0, 1500.0, 200.0]
    area = 1 * (3000 + 1500) / 2 + 28 * (1500 + 200) / 2
    assert fas(returns, asls, env_id="Hopper-v5") == pytest.approx(area / (3600 * 30))
    assert fas(returns, asls, env_id="Hopper-v5", max_reward=1000) == pytest.approx(area / (1000 * 30))
    # Reacher's offset of +65
    assert fas([-5.0, -30.0], [1, 30], env_id="Reacher-v5") == pytest.approx(29 * (60 + 35) / 2 / (60 * 30))


def test_fas_over_fewer_asls_is_normalised_by_their_span_and_says_so():
    """One rule: the area divided by max_reward x (last - first + 1), which is 30 on the paper's ASLs."""
    with pytest.warns(UserWarning, match=r"FAS over ASLs \[1, 3\] is normalised by their own span \(3 steps\).*not the paper"):
        assert fas([10.0, 20.0], [1, 3], offset=5.0, max_reward=100.0) == pytest.approx(2 * (15 + 25) / 2 / 300)
    # A policy that scores its best at every ASL gets the same best on any span: (span - 1) / span
    with pytest.warns(UserWarning):
        assert fas([1350 - 1550] * 3, [1, 4, 8], env_id="Pendulum-v1") == pytest.approx(7 / 8)
    assert fas([1350 - 1550] * 16, env_id="Pendulum-v1") == pytest.approx(29 / 30)
    # Never above the best possible: a single ASL has no area and is refused
    with pytest.raises(ValueError, match="at least two action-sequence lengths"):
        fas([-100.0], [1], env_id="Pendulum-v1")


def test_a_shorter_asl_list_is_said_once_where_the_user_chose_it(tmp_path, capsys):
    """Not from inside the package at every evaluation: once, naming the user's line (the CLI: one note)."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=10, batch_size=8, seed=0, **SMALL)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        evaluate_fas(model, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1)
        callback = FASEvalCallback(env_id="Pendulum-v1", eval_freq=20, asls=(1, 2), n_eval_episodes=1, verbose=0)
        model.learn(40, callback=callback)
    assert len(callback.evaluations_fas) == 2
    spans = [w for w in caught if "FAS over ASLs [1, 2]" in str(w.message)]
    assert len(spans) == 2 and {w.filename for w in spans} == {__file__}
    model.save(tmp_path / "srl.zip")
    assert fas_main([str(tmp_path / "srl.zip"), "--env", "Pendulum-v1", "--asls", "1", "2", "--out", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert err.count("FAS over ASLs [1, 2]") == 1 and "note: FAS over ASLs [1, 2]" in err and "UserWarning" not in err


@pytest.mark.parametrize(
    "offset, max_reward", [(float("nan"), 100.0), (float("inf"), 100.0), (0.0, float("nan")), (0.0, float("inf"))]
)
def test_non_finite_fas_constants_are_refused(offset, max_reward):
    with pytest.raises(ValueError, match="must be a finite number"):
        fas([1.0, 2.0], [1, 30], offset=offset, max_reward=max_reward)


@pytest.mark.parametrize(
    "asls, match",
    [
        ([], "at least two"),
        ([1], "at least two"),
        ([1, 4, 2], "strictly increasing"),
        ([1, 1, 2], "strictly increasing"),
        ([0, 1], "positive integers"),
        ([-2, 1], "positive integers"),
        ([1, 2.5], "positive integers"),
    ],
)
def test_bad_asls(asls, match):
    with pytest.raises(ValueError, match=match):
        fas([0.0] * len(asls), asls, env_id="Pendulum-v1")


def test_missing_constants():
    with pytest.raises(ValueError, match=r"No FAS constants are known for env 'MountainCarContinuous-v0'.*max_reward"):
        fas([1.0, 2.0], [1, 2], env_id="MountainCarContinuous-v0")
    with pytest.raises(ValueError, match="give offset"):
        fas([1.0, 2.0], [1, 2], env_id="Foo-v0", max_reward=10)
    with pytest.raises(ValueError, match="max_reward"):
        fas([1.0, 2.0], [1, 2], offset=0, max_reward=0)
    with pytest.raises(ValueError, match="2 mean returns for 3 ASLs"):
        fas([1.0, 2.0], [1, 2, 3], env_id="Pendulum-v1")


@pytest.fixture(scope="module")
def srl_model():
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=100, batch_size=32, seed=0, **SMALL)
    return model.learn(300)


@pytest.fixture(scope="module")
def sac_model():
    model = SAC("MlpPolicy", "Pendulum-v1", learning_starts=100, batch_size=32, policy_kwargs=dict(net_arch=[16]), seed=0)
    return model.learn(300)


def test_evaluate_fas_srl_matches_predict_at_its_decision_rate(srl_model):
    asls = (1, 2, 4, 6)
    result = evaluate_fas(srl_model, "Pendulum-v1", asls=asls, n_eval_episodes=2, seed=5)
    assert result.asls == list(asls)
    assert result.decisions_per_episode == [math.ceil(200 / k) for k in asls]
    assert result.fas == pytest.approx(fas(result.mean_returns, asls, env_id="Pendulum-v1"))
    assert all(len(r) == 2 for r in result.episode_returns)
    # At ASL = J, unrolling the sequence is exactly what predict() does with its open-loop queue
    mean, _ = evaluate_policy(srl_model, make_vec_env("Pendulum-v1", n_envs=1, seed=5), n_eval_episodes=2)
    assert result.mean_returns[asls.index(4)] == pytest.approx(mean, rel=1e-4)


def test_evaluate_fas_sac_repeats_actions(sac_model):
    result = evaluate_fas(sac_model, "Pendulum-v1", asls=(1, 8), n_eval_episodes=2, seed=5, n_envs=2)
    mean, _ = evaluate_policy(sac_model, make_vec_env("Pendulum-v1", n_envs=1, seed=5), n_eval_episodes=1)
    assert result.decisions_per_episode == [200, 25]
    assert np.isfinite(result.fas)
    first = evaluate_fas(sac_model, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, seed=5)
    assert first.mean_returns[0] == pytest.approx(mean, rel=1e-4)


def test_evaluate_fas_bad_input(srl_model):
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        evaluate_fas(srl_model, "MountainCarContinuous-v0", asls=(1, 2), offset=0, max_reward=100)
    with pytest.raises(ValueError, match="No FAS constants"):
        evaluate_fas(srl_model, "MountainCarContinuous-v0", asls=(1, 2))
    with pytest.raises(ValueError, match="strictly increasing"):
        evaluate_fas(srl_model, "Pendulum-v1", asls=(2, 1))
    with pytest.raises(ValueError, match="n_eval_episodes"):
        evaluate_fas(srl_model, "Pendulum-v1", n_eval_episodes=0)
    with pytest.raises(ValueError, match="`n_envs` must be an integer >= 1, got 0"):
        evaluate_fas(srl_model, "Pendulum-v1", n_envs=0)
    with pytest.raises(TypeError, match=r"needs a plain DummyVecEnv or SubprocVecEnv, got VecFrameStack"):
        evaluate_fas(srl_model, VecFrameStack(make_vec_env("Pendulum-v1"), 1), asls=(1, 2))
    with pytest.raises(TypeError, match=r"takes an env id, a gymnasium Env, an env factory .*got int"):
        evaluate_fas(srl_model, 42, asls=(1, 2))
    discrete = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16)
    # before the FAS constants, which a user of a discrete task would otherwise be asked for first
    with pytest.raises(TypeError, match=r"needs a model with continuous \(Box\) actions.*this PPO has Discrete\(2\)"):
        evaluate_fas(discrete, "CartPole-v1", asls=(1, 2))
    with pytest.raises(TypeError, match=r"got the path 'srl\.zip': load it first .*python -m sb3_srl\.fas PATH"):
        evaluate_fas("srl.zip", "Pendulum-v1", asls=(1, 2))
    with pytest.raises(TypeError, match=r"takes an SB3 model .*got a dict"):
        evaluate_fas({}, "Pendulum-v1", asls=(1, 2))
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("Pendulum-v1")])
    with pytest.raises(TypeError, match=r"FAS evaluation, like SB3, .*not Gymnasium's vector env .*make_vec_env"):
        evaluate_fas(srl_model, envs, asls=(1, 2))
    envs.close()


class RecordingPolicy:
    """Acts zero and keeps every observation it is given: what evaluate_fas feeds a model."""

    def __init__(self, env):
        self.observation_space, self.action_space = env.observation_space, env.action_space
        self.seen: list[np.ndarray] = []

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        self.seen.append({key: np.array(part) for key, part in obs.items()} if isinstance(obs, dict) else np.array(obs))
        n_envs = len(next(iter(obs.values())) if isinstance(obs, dict) else obs)
        return np.zeros((n_envs, *self.action_space.shape), np.float32), state


def normalized_pendulum() -> VecNormalize:
    """A VecNormalize on Pendulum-v1 whose statistics are far from zero mean and unit variance."""
    venv = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    venv.reset()
    for _ in range(60):
        venv.step(np.ones((1, 1), np.float32))
    return venv


def test_a_model_trained_on_vecnormalize_is_evaluated_with_its_frozen_statistics_and_raw_rewards(tmp_path):
    venv = normalized_pendulum()
    mean_before = venv.obs_rms.mean.copy()
    raw, normalized = RecordingPolicy(venv), RecordingPolicy(venv)
    plain = evaluate_fas(raw, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1)
    result = evaluate_fas(normalized, venv, asls=(1, 2), n_eval_episodes=1)  # the VecNormalize itself, as env
    assert len(normalized.seen) == len(raw.seen) == 300
    for seen, obs in zip(normalized.seen, raw.seen):
        np.testing.assert_allclose(seen, venv.normalize_obs(obs), rtol=1e-6)
    assert not np.allclose(normalized.seen[0], raw.seen[0])
    # returns are the env's own rewards (norm_reward is on), and the statistics are not updated
    assert result.mean_returns == pytest.approx(plain.mean_returns)
    np.testing.assert_array_equal(venv.obs_rms.mean, mean_before)
    # the same statistics from VecNormalize.save's file
    venv.save(str(tmp_path / "vecnormalize.pkl"))
    from_file = RecordingPolicy(venv)
    evaluate_fas(from_file, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, vec_normalize=str(tmp_path / "vecnormalize.pkl"))
    np.testing.assert_allclose(np.concatenate(from_file.seen), np.concatenate(normalized.seen), rtol=1e-6)
    # a model with its training env uses that env's VecNormalize, as during training; loaded from a zip it has none
    sac = SAC("MlpPolicy", venv, policy_kwargs=dict(net_arch=[16]), seed=0)
    own = evaluate_fas(sac, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1)
    given = evaluate_fas(sac, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, vec_normalize=str(tmp_path / "vecnormalize.pkl"))
    assert own.mean_returns == pytest.approx(given.mean_returns)
    sac.save(tmp_path / "sac.zip")
    loaded = evaluate_fas(SAC.load(tmp_path / "sac.zip"), "Pendulum-v1", asls=(1, 2), n_eval_episodes=1)
    assert loaded.mean_returns != pytest.approx(own.mean_returns)
    # statistics of another env's observations are refused before any episode
    other = VecNormalize(make_vec_env("MountainCarContinuous-v0", n_envs=1))
    with pytest.raises(ValueError, match=r"observation shape \(2,\), the model's observations \(3,\)"):
        evaluate_fas(sac, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, vec_normalize=other)


def test_the_callback_evaluates_with_the_training_statistics_and_saves_them_with_the_best_model(tmp_path):
    callback = FASEvalCallback(
        "Pendulum-v1", eval_freq=150, asls=(1, 2), n_eval_episodes=1, save_path=str(tmp_path), verbose=0
    )
    model = SRL("MlpSequencePolicy", normalized_pendulum(), learning_starts=50, batch_size=16, seed=0, **SMALL)
    model.learn(300, callback=callback)
    stats = tmp_path / "best_fas_vecnormalize.pkl"
    assert stats.is_file()
    best = SRL.load(tmp_path / "best_fas_model.zip")
    again = evaluate_fas(best, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, vec_normalize=str(stats))
    assert again.fas == pytest.approx(callback.best_fas, rel=1e-5)
    # and the FAS CLI finds them in an RL Zoo folder
    run = tmp_path / "logs" / "srl" / "Pendulum-v1_1"
    os.makedirs(run / "Pendulum-v1")
    shutil.copy(tmp_path / "best_fas_model.zip", run / "best_fas_model.zip")
    shutil.copy(stats, run / "best_fas_vecnormalize.pkl")
    argv = [str(tmp_path / "logs"), "--env", "Pendulum-v1", "--which", "best-fas", "--asls", "1", "2"]
    assert fas_main([*argv, "--n-eval-episodes", "1", "--no-plot", "--out", str(tmp_path / "out")]) == 0
    entry = json.loads((tmp_path / "out" / "results.json").read_text())["models"][0]
    assert entry["vecnormalize"] == str(run / "best_fas_vecnormalize.pkl")
    assert entry["fas"] == pytest.approx(callback.best_fas, rel=1e-5)
    # '-' keeps a zoo folder's own; a file given overrides it
    for given, used in [("-", run / "best_fas_vecnormalize.pkl"), (str(stats), stats)]:
        assert (
            fas_main([*argv, "--n-eval-episodes", "1", "--no-plot", "--out", str(tmp_path / "out"), "--vecnormalize", given])
            == 0
        )
        assert json.loads((tmp_path / "out" / "results.json").read_text())["models"][0]["vecnormalize"] == str(used)


def test_callback_in_training(tmp_path):
    callback = FASEvalCallback(
        "Pendulum-v1", eval_freq=100, asls=(1, 2, 4), n_eval_episodes=1, save_path=str(tmp_path), verbose=0
    )
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=50, batch_size=16, **SMALL)
    model.learn(300, callback=callback)
    history = np.load(tmp_path / "fas_evaluations.npz")
    assert history["timesteps"].tolist() == [100, 200, 300]
    assert history["mean_returns"].shape == (3, 3) and history["asls"].tolist() == [1, 2, 4]
    assert (tmp_path / "best_fas_model.zip").is_file()
    assert callback.best_fas == max(history["fas"])
    assert SRL.load(tmp_path / "best_fas_model.zip").seq_len == 4


@pytest.mark.parametrize("stop", ["threshold", "no_improvement"])
def test_sb3s_stop_training_callbacks_read_the_fas(tmp_path, monkeypatch, stop):
    """As with SB3's EvalCallback: StopTrainingOnRewardThreshold on a new best, StopTrainingOnNoModelImprovement after each."""
    from stable_baselines3.common.callbacks import StopTrainingOnNoModelImprovement, StopTrainingOnRewardThreshold

    from sb3_srl.fas import callbacks as fas_callbacks
    from sb3_srl.fas.score import FASResult

    scores = iter([0.1, 0.3, 0.2, 0.2, 0.2, 0.2])
    monkeypatch.setattr(
        fas_callbacks, "evaluate_fas", lambda *a, **k: FASResult([1, 2], [0.0, 0.0], [0.0, 0.0], [1, 1], next(scores))
    )
    if stop == "threshold":
        kwargs = dict(callback_on_new_best=StopTrainingOnRewardThreshold(reward_threshold=0.25))
    else:
        kwargs = dict(callback_after_eval=StopTrainingOnNoModelImprovement(max_no_improvement_evals=1))
    callback = FASEvalCallback("Pendulum-v1", eval_freq=100, asls=(1, 2), save_path=str(tmp_path), verbose=0, **kwargs)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=50, batch_size=16, **SMALL)
    model.learn(600, callback=callback)
    # the threshold is met by the second FAS; the best (0.3, the second) is not improved on by the third and fourth
    assert model.num_timesteps == (200 if stop == "threshold" else 400)
    assert callback.best_mean_reward == callback.best_fas == 0.3 and callback.last_mean_reward == callback.last_fas


def test_a_callback_that_never_evaluated_says_so(tmp_path):
    callback = FASEvalCallback("Pendulum-v1", eval_freq=5000, n_eval_episodes=1, save_path=str(tmp_path), verbose=0)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=50, batch_size=16, **SMALL)
    with pytest.warns(UserWarning, match=r"never evaluated: training ended after 100 steps, fewer than eval_freq=5000"):
        model.learn(100, callback=callback)
    assert not (tmp_path / "best_fas_model.zip").exists()


def test_callback_from_kwargs_only(tmp_path):
    from stable_baselines3.common.logger import configure

    callback = FASEvalCallback(eval_freq=150, asls=[1, 2], n_eval_episodes=1, verbose=0)
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=50, batch_size=16, **SMALL)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(300, callback=callback)
    assert callback.env_id == "Pendulum-v1" and len(callback.evaluations_fas) == 2
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"eval/fas", "eval_fas/return_asl_1", "eval_fas/return_asl_2"} <= set(header)
    # zero-padded where the ASLs have two digits, so that the console's alphabetical order is numerical
    callback = FASEvalCallback(eval_freq=150, asls=[1, 2, 10], n_eval_episodes=1, verbose=0)
    model.learn(150, callback=callback)
    header = (tmp_path / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"eval_fas/return_asl_01", "eval_fas/return_asl_02", "eval_fas/return_asl_10"} <= set(header)
    # with no save_path, the history goes to the logger's folder
    assert (tmp_path / "fas_evaluations.npz").is_file()


def test_a_callback_from_kwargs_only_evaluates_on_the_env_as_the_training_env_was_made():
    """With the training env's make() arguments (a zoo run's --env-kwargs): the same env, not its default."""
    train_env = make_vec_env("Pendulum-v1", env_kwargs=dict(g=5.0))
    callback = FASEvalCallback(eval_freq=100, asls=[1, 2], n_eval_episodes=1, verbose=0)
    # no gradient step before the evaluation: the model evaluated is the one returned
    model = SAC("MlpPolicy", train_env, learning_starts=1000, policy_kwargs=dict(net_arch=[16]), seed=0)
    model.learn(100, callback=callback)
    same = evaluate_fas(model, lambda: gymnasium.make("Pendulum-v1", g=5.0), asls=(1, 2), n_eval_episodes=1, seed=0)
    default = evaluate_fas(model, "Pendulum-v1", asls=(1, 2), n_eval_episodes=1, seed=0)
    assert callback.evaluations_means[-1] == pytest.approx(same.mean_returns)
    assert same.mean_returns != pytest.approx(default.mean_returns)


def test_the_callback_evaluates_a_chunked_sac_model_by_its_chunks(tmp_path):
    """SAC trained through SequenceVecWrapper in sequence mode: each action a chunk, played as ChunkedPolicy plays it."""
    from sb3_srl.baselines import ChunkedPolicy, ChunkReplayBuffer

    venv = SequenceVecWrapper(make_vec_env("Pendulum-v1", n_envs=1), steps_per_decision=4, mode="sequence")
    buffer = dict(replay_buffer_class=ChunkReplayBuffer, replay_buffer_kwargs=dict(gamma=0.99))
    sac = SAC("MlpPolicy", venv, learning_starts=1000, policy_kwargs=dict(net_arch=[16]), seed=0, **buffer)
    callback = FASEvalCallback(eval_freq=20, asls=[1, 8], n_eval_episodes=1, save_path=str(tmp_path), verbose=0)
    sac.learn(20, callback=callback)
    policy = ChunkedPolicy(sac, venv.primitive_action_space)
    expected = evaluate_fas(policy, "Pendulum-v1", asls=(1, 8), n_eval_episodes=1)
    assert callback.evaluations_means[-1] == pytest.approx(expected.mean_returns)
    assert SAC.load(tmp_path / "best_fas_model.zip").action_space.shape == (4, 1)


def test_callback_bad_input():
    with pytest.raises(ValueError, match="eval_freq"):
        FASEvalCallback(eval_freq=0)
    with pytest.raises(ValueError, match="No FAS constants"):
        FASEvalCallback(env_id="MountainCarContinuous-v0")
    with pytest.raises(ValueError, match="at least two"):
        FASEvalCallback(asls=[])
    # else accepted, and an IndexError inside DummyVecEnv once training starts
    with pytest.raises(ValueError, match=r"`n_envs` must be an integer >= 1 \(evaluation envs .*\), got 0"):
        FASEvalCallback("Pendulum-v1", n_envs=0)


def test_a_callback_on_another_env_or_an_unwritable_folder_fails_before_training(tmp_path, monkeypatch):
    monkeypatch.setattr(SRL, "train", lambda *a, **k: pytest.fail("trained before the callback's checks"))
    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=0, batch_size=16, **SMALL)
    other_env = FASEvalCallback("MountainCarContinuous-v0", offset=0, max_reward=100, eval_freq=10_000, verbose=0)
    with pytest.raises(ValueError, match=r"evaluates on MountainCarContinuous-v0, which is not the env the model trains on"):
        model.learn(100, callback=other_env)
    # the training env's own id, wrapped for training (an RL Zoo env_wrapper): the fix is an eval_env wrapped the same way
    from sb3_contrib.common.wrappers import TimeFeatureWrapper

    wrapped = SRL("MlpSequencePolicy", TimeFeatureWrapper(gymnasium.make("Pendulum-v1")), learning_starts=0, **SMALL)
    with pytest.raises(ValueError, match=r"made Pendulum-v1, the training env.s id, .* give eval_env, an env .*wrapped"):
        wrapped.learn(100, callback=FASEvalCallback(eval_freq=10_000, asls=[1, 2], verbose=0))
    discrete = PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16)
    monkeypatch.setattr(PPO, "train", lambda *a, **k: pytest.fail("trained before the callback's checks"))
    on_discrete = FASEvalCallback("CartPole-v1", offset=0, max_reward=500, eval_freq=10, verbose=0)
    with pytest.raises(TypeError, match=r"FASEvalCallback needs a model with continuous \(Box\) actions"):
        discrete.learn(16, callback=on_discrete)
    assert discrete.num_timesteps == 0
    (tmp_path / "afile").write_text("")
    unwritable = FASEvalCallback("Pendulum-v1", eval_freq=10_000, save_path=str(tmp_path / "afile" / "sub"), verbose=0)
    with pytest.raises(ValueError, match=r"FASEvalCallback's save_path .* a file is in the way"):
        model.learn(100, callback=unwritable)


def test_cli(tmp_path, srl_model, sac_model, capsys):
    srl_path, sac_path = tmp_path / "srl.zip", tmp_path / "sac.zip"
    srl_model.save(srl_path)
    sac_model.save(sac_path)
    # an RL Zoo log folder: logs/srl/Pendulum-v1_2 is the latest run
    for run in (1, 2):
        os.makedirs(tmp_path / "logs" / "srl" / f"Pendulum-v1_{run}")
    shutil.copy(srl_path, tmp_path / "logs" / "srl" / "Pendulum-v1_2" / "Pendulum-v1.zip")
    out = tmp_path / "out"
    argv = [
        str(srl_path),
        f"sac:{sac_path}",
        str(tmp_path / "logs"),
        f"planning:{srl_path}",
        "--env",
        "Pendulum-v1",
        "--asls",
        "1",
        "2",
        "4",
        "--n-eval-episodes",
        "1",
        "--out",
        str(out),
        "--stochastic",
    ]
    assert fas_main(argv) == 0
    summary = json.loads((out / "results.json").read_text())
    assert [m["algo"] for m in summary["models"]] == ["srl", "sac", "srl", "planning"]
    assert summary["models"][2]["path"].endswith(os.path.join("Pendulum-v1_2", "Pendulum-v1.zip"))
    for entry in summary["models"]:
        assert entry["asls"] == [1, 2, 4] and len(entry["mean_returns"]) == 3
        assert entry["fas"] == pytest.approx(fas(entry["mean_returns"], [1, 2, 4], env_id="Pendulum-v1"))
        assert np.isfinite(entry["stochastic"]["mean"])
    # the two SRL entries are the same model on the same seeds
    assert summary["models"][0]["mean_returns"] == summary["models"][2]["mean_returns"]
    assert -1 <= summary["pearson_fas_stochastic"] <= 1
    png = (out / "fas.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 5000
    assert len((out / "results.csv").read_text().splitlines()) == 1 + 4 * 3
    # online planning uses the model: not the same returns as SRL's open-loop unroll
    assert summary["models"][3]["mean_returns"] != summary["models"][0]["mean_returns"]
    assert "Frequency-Averaged Score" in capsys.readouterr().out


def test_cli_bad_input(tmp_path, srl_model, capsys):
    path = tmp_path / "srl.zip"
    srl_model.save(path)
    (tmp_path / "corrupt.zip").write_bytes(b"not a zip")
    cases = [
        ([str(tmp_path / "missing.zip"), "--env", "Pendulum-v1"], "does not exist"),
        ([str(tmp_path / "corrupt.zip"), "--env", "Pendulum-v1"], "not a saved SB3 model"),
        ([str(path), "--env", "Pendulum-v1", "--asls", "4", "2"], "strictly increasing"),
        ([str(path), "--env", "Pendulum-v1", "--asls", "0", "2"], "positive integers"),
        ([str(path), "--env", "MountainCarContinuous-v0"], "No FAS constants"),
        ([str(path), "--env", "MountainCarContinuous-v0", "--offset", "0", "--max-reward", "100"], "spaces do not match"),
        ([str(tmp_path), "--env", "Pendulum-v1"], "No RL Zoo experiment"),
        ([f"dqn:{path}", "--env", "Pendulum-v1", "--algo", "nope"], "Unknown algorithm"),
        ([str(path), "--env", "Pendulm-v1"], "unknown env 'Pendulm-v1'"),
        ([str(path), "--env", "Pendulum-v1", "--asls", "1", "1000"], "FAS is defined on ASLs 1..30"),
        ([str(path), str(path), "--env", "Pendulum-v1", "--labels", "onlyone"], "Got 1 labels for 2 models"),
        ([str(tmp_path / "sac.zip"), "--env", "Pendulum-v1"], "not an SRL model: its policy is SACPolicy"),
        (
            [f"sac:{path}", "--env", "Pendulum-v1"],
            f"is an SRL model (its policy is SequencePolicy): use srl:{path}",
        ),
        ([f"chunked:{tmp_path / 'sac.zip'}", "--env", "Pendulum-v1"], "so it is a plain SAC model: evaluate it as sac:"),
        # and the other way round: chunked SAC's actions are chunks of J actions
        (
            [f"sac:{tmp_path / 'chunk.zip'}", "--env", "Pendulum-v1"],
            f"chunk.zip acts in chunks of 4 actions (SAC trained through SequenceVecWrapper, action space Box(-2.0, 2.0, "
            f"(4, 1), float32)): evaluate it as chunked:{tmp_path / 'chunk.zip'}.",
        ),
        # a SACPolicy zip without TempoRL's arguments is SAC's
        ([f"gpm:{tmp_path / 'sac.zip'}", "--env", "Pendulum-v1"], f"sac models have SACPolicy: try sac:{tmp_path}/sac.zip."),
        # the package's baselines are told by their arguments; a path without .zip is read as SB3's load reads it
        ([str(tmp_path / "gpm"), "--env", "Pendulum-v1"], f"gpm.zip is a GPM model: use gpm:{tmp_path / 'gpm.zip'}."),
        ([f"sca:{path}", "--env", "Pendulum-v1"], "('sca' is not an algorithm either: use one of a2c,"),
        ([f"sac:{tmp_path / 'missing.zip'}", "--env", "Pendulum-v1"], "missing.zip' does not exist."),
        (
            [f"ppo:{tmp_path / 'ppo.zip'}", "--env", "CartPole-v1", "--offset", "0", "--max-reward", "500"],
            "ppo.zip: FAS evaluation needs a model with continuous (Box) actions",
        ),
        ([str(path), "--env", "Pendulum-v1", "--max-reward", "nan"], "`max_reward` must be a finite number"),
        ([str(path), "--env", "Pendulum-v1", "--offset", "inf"], "`offset` must be a finite number"),
        ([str(path), "--env", "Pendulum-v1", "--vecnormalize", "a.pkl", "b.pkl"], "Got 2 --vecnormalize files for 1 models"),
        ([str(path), "--env", "Pendulum-v1", "--vecnormalize", str(tmp_path / "no.pkl")], "Cannot read the VecNormalize"),
        ([str(path), "--env", "Pendulum-v1", "--vecnormalize", str(tmp_path / "dict.pkl")], "is not a saved VecNormalize"),
    ]
    with open(tmp_path / "dict.pkl", "wb") as f:
        pickle.dump({"obs_mean": [0.0]}, f)  # a valid pickle of something else
    SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])).save(tmp_path / "sac.zip")
    GPM("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], gru_hidden_size=8)).save(tmp_path / "gpm.zip")
    chunk_env = SequenceVecWrapper(make_vec_env("Pendulum-v1"), 4)
    SAC("MlpPolicy", chunk_env, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "chunk.zip")
    PPO("MlpPolicy", "CartPole-v1", n_steps=16, batch_size=16, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "ppo.zip")
    for argv, message in cases:
        assert fas_main([*argv, "--out", str(tmp_path / "o")]) == 2, argv
        assert message in capsys.readouterr().err, message


def test_the_plots_leave_pyplots_backend_and_figures_alone(tmp_path):
    """From a notebook, say: the CLI's plots neither switch the user's backend nor close the user's figures."""
    import matplotlib
    import matplotlib.pyplot as plt

    from sb3_srl.fas.plotting import Curve, LearningCurve, plot_fas_curves, plot_learning_curves

    backend = matplotlib.get_backend()
    matplotlib.use("svg")
    figure = plt.figure()
    try:
        fas_curve = Curve("SRL-4 (FAS 0.80)", [1, 2], [-150.0, -160.0], [5.0, 6.0])
        plot_fas_curves([fas_curve], "Pendulum-v1", str(tmp_path / "a.png"))
        curve = LearningCurve("SRL-4", [1000, 2000], [-900.0, -300.0], [50.0, 40.0], [-800.0, -200.0], [30.0, 20.0])
        plot_learning_curves([curve], "Pendulum-v1", str(tmp_path / "b.png"))
        assert matplotlib.get_backend() == "svg" and plt.get_fignums() == [figure.number]
        for name in ("a.png", "b.png"):
            assert (tmp_path / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        plt.close("all")
        matplotlib.use(backend)


def test_cli_without_matplotlib_says_so_before_evaluating(tmp_path, srl_model, monkeypatch, capsys):
    srl_model.save(tmp_path / "srl.zip")
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else find_spec(name, *a))
    monkeypatch.setattr(fas_cli, "evaluate_fas", lambda *a, **k: pytest.fail("evaluated before the missing plot library"))
    argv = [str(tmp_path / "srl.zip"), "--env", "Pendulum-v1", "--out", str(tmp_path / "o")]
    assert fas_main(argv) == 2
    assert "The plot needs matplotlib: pip install 'sb3-srl[plots]', or pass --no-plot." in capsys.readouterr().err


def test_cli_takes_an_env_id_with_the_module_that_registers_it(tmp_path, srl_model):
    """gymnasium.make's "module:Env-v0" (the CLI's error suggests it) imports the module; the FAS constants are the env's."""
    srl_model.save(tmp_path / "srl.zip")
    argv = [str(tmp_path / "srl.zip"), "--env", "gymnasium.envs.classic_control:Pendulum-v1", "--asls", "1", "2"]
    assert fas_main([*argv, "--n-eval-episodes", "1", "--no-plot", "--out", str(tmp_path / "out")]) == 0
    assert fas_constants("gymnasium.envs.classic_control:Pendulum-v1") == fas_constants("Pendulum-v1")
    with pytest.raises(ValueError, match=r"--env 'no_such_module:MyEnv-v0': cannot import 'no_such_module'"):
        check_env_id("no_such_module:MyEnv-v0")


def test_cli_csv_quotes_labels_and_zoo_runs_get_distinct_labels(tmp_path, srl_model):
    """A label with a comma stays one CSV field; two zoo folders of one algorithm are told apart in table and legend."""
    for folder in ("logs_a", "logs_b"):
        os.makedirs(tmp_path / folder / "srl" / "Pendulum-v1_1")
        srl_model.save(tmp_path / folder / "srl" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    common = ["--env", "Pendulum-v1", "--asls", "1", "2", "--n-eval-episodes", "1", "--no-plot"]
    out = tmp_path / "out"
    argv = [str(tmp_path / "logs_a"), str(tmp_path / "logs_b"), *common, "--labels", "SRL, J=4", "SRL, J=4 again"]
    assert fas_main([*argv, "--out", str(out)]) == 0
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert all(len(row) == 8 for row in rows) and {row[0] for row in rows[1:]} == {"SRL, J=4", "SRL, J=4 again"}
    assert fas_main([str(tmp_path / "logs_a"), str(tmp_path / "logs_b"), *common, "--out", str(out)]) == 0
    labels = [m["label"] for m in json.loads((out / "results.json").read_text())["models"]]
    assert len(set(labels)) == 2 and "logs_a" in labels[0] and "logs_b" in labels[1], labels


def test_cli_help(capsys):
    with pytest.raises(SystemExit):
        fas_main(["--help"])
    text = capsys.readouterr().out
    for option in (
        "--env",
        "--algo",
        "--asls",
        "--n-eval-episodes",
        "--stochastic",
        "--offset",
        "--max-reward",
        "--out",
        "--which",
    ):
        assert option in text


def test_evaluate_fas_any_sb3_model():
    from stable_baselines3 import PPO, TD3

    for model in (PPO("MlpPolicy", "Pendulum-v1", n_steps=64, seed=0), TD3("MlpPolicy", "Pendulum-v1", seed=0)):
        result = evaluate_fas(model, "Pendulum-v1", asls=(1, 10), n_eval_episodes=1)
        assert result.decisions_per_episode == [200, 20] and np.isfinite(result.fas)


def split_pendulum() -> gymnasium.Env:
    return SplitObservation(gymnasium.make("Pendulum-v1"), "dict")


def test_a_model_of_dict_observations_is_evaluated_as_sb3_evaluates_it():
    # SAC's MultiInputPolicy, as on goal-conditioned tasks (with HER)
    sac = SAC("MultiInputPolicy", split_pendulum(), policy_kwargs=dict(net_arch=[16]), seed=0)
    result = evaluate_fas(sac, split_pendulum, asls=(1, 4), n_eval_episodes=2, seed=5, env_id="Pendulum-v1")
    assert result.decisions_per_episode == [200, 50]
    eval_env = make_vec_env(split_pendulum, n_envs=1, seed=5)
    returns, _ = evaluate_policy(sac, eval_env, n_eval_episodes=2, return_episode_rewards=True)
    assert result.episode_returns[0] == pytest.approx(returns, rel=1e-4)
    # VecNormalize's statistics per key, frozen, and the env's own rewards
    venv = VecNormalize(make_vec_env(split_pendulum, n_envs=1, seed=0))
    venv.reset()
    for _ in range(60):
        venv.step(np.ones((1, 1), np.float32))
    recording, raw = RecordingPolicy(venv), RecordingPolicy(venv)
    normalized = evaluate_fas(recording, venv, asls=(1, 2), n_eval_episodes=1, env_id="Pendulum-v1")
    plain = evaluate_fas(raw, split_pendulum, asls=(1, 2), n_eval_episodes=1, env_id="Pendulum-v1")
    assert len(recording.seen) == len(raw.seen) == 300
    for seen, obs in zip(recording.seen, raw.seen):
        expected = venv.normalize_obs(obs)
        for key in ("head", "tail"):
            np.testing.assert_allclose(seen[key], expected[key], rtol=1e-6)
    assert not np.allclose(recording.seen[0]["head"], raw.seen[0]["head"])
    assert normalized.mean_returns == pytest.approx(plain.mean_returns)
    # statistics of other keys or shapes are refused before any episode
    flat = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1))
    with pytest.raises(ValueError, match=r"observation shape \(3,\), the model's observations \{'head': \(2,\)"):
        evaluate_fas(sac, split_pendulum, asls=(1, 2), n_eval_episodes=1, env_id="Pendulum-v1", vec_normalize=flat)


def test_an_image_model_is_evaluated_on_the_envs_own_images_as_sb3_evaluates_it(tmp_path, capsys):
    # SB3 trains it on channel-first images (VecTransposeImage); its predict transposes the env's channel-last ones
    policy_kwargs = dict(net_arch=[16], features_extractor_kwargs=dict(features_dim=16))
    sac = SAC("CnnPolicy", image_pendulum(), buffer_size=300, learning_starts=10, policy_kwargs=policy_kwargs, seed=0)
    assert sac.observation_space.shape == (3, 36, 36)
    result = evaluate_fas(sac, image_pendulum, asls=(1, 4), n_eval_episodes=1, seed=5, env_id="Pendulum-v1")
    assert result.decisions_per_episode == [200, 50]
    eval_env = make_vec_env(image_pendulum, n_envs=1, seed=5)
    returns, _ = evaluate_policy(sac, eval_env, n_eval_episodes=1, return_episode_rewards=True)
    assert result.episode_returns[0] == pytest.approx(returns, rel=1e-4)
    callback = FASEvalCallback(eval_env=image_pendulum, env_id="Pendulum-v1", eval_freq=20, asls=(1, 2), n_eval_episodes=1)
    sac.learn(20, callback=callback)
    assert np.isfinite(callback.last_mean_reward)
    sac.save(tmp_path / "sac.zip")
    argv = [f"sac:{tmp_path / 'sac.zip'}", "--env", "tests.envs:ImagePendulum-v0", "--asls", "1", "2", "--offset", "1550"]
    out = str(tmp_path / "out")
    assert fas_main([*argv, "--max-reward", "1350", "--n-eval-episodes", "1", "--no-plot", "--out", out]) == 0
    # an image of another size is still another env
    small = ImageObservation(gymnasium.make("Pendulum-v1"))
    small.observation_space = gymnasium.spaces.Box(0, 255, (40, 40, 3), np.uint8)
    with pytest.raises(ValueError, match=r"Observation spaces do not match"):
        evaluate_fas(sac, small, asls=(1, 2), n_eval_episodes=1, env_id="Pendulum-v1")


def zoo_run(tmp_path, model, config, args=None):
    """An RL Zoo run folder as rl_zoo3.train writes it: the model, config.yml and args.yml (ordered dicts)."""
    from collections import OrderedDict

    import yaml

    run = tmp_path / "logs" / "sac" / "Pendulum-v1_1"
    os.makedirs(run / "Pendulum-v1")
    model.save(run / "Pendulum-v1.zip")
    (run / "Pendulum-v1" / "config.yml").write_text(yaml.dump(OrderedDict(config)))
    if args is not None:
        (run / "Pendulum-v1" / "args.yml").write_text(yaml.dump(OrderedDict(args)))
    return tmp_path / "logs"


def test_cli_env_kwargs_make_the_env_a_zip_was_trained_on(tmp_path, capsys):
    sac = SAC("MlpPolicy", gymnasium.make("Pendulum-v1", g=5.0), policy_kwargs=dict(net_arch=[16]), seed=0)
    sac.save(tmp_path / "sac.zip")
    argv = [f"sac:{tmp_path / 'sac.zip'}", "--env", "Pendulum-v1", "--asls", "1", "2", "--n-eval-episodes", "1"]
    assert fas_main([*argv, "--env-kwargs", "g:5.0", "--no-plot", "--out", str(tmp_path / "out")]) == 0
    entry = json.loads((tmp_path / "out" / "results.json").read_text())["models"][0]
    expected = evaluate_fas(sac, lambda: gymnasium.make("Pendulum-v1", g=5.0), asls=(1, 2), n_eval_episodes=1)
    assert entry["mean_returns"] == pytest.approx(expected.mean_returns) and entry["env_kwargs"] == {"g": 5.0}
    # a keyword the env does not take, and one that is not KEY:VALUE, are usage errors before any evaluation
    capsys.readouterr()
    assert fas_main([*argv, "--env-kwargs", "gravity:5.0", "--no-plot", "--out", str(tmp_path / "out2")]) == 2
    assert "cannot make Pendulum-v1 with keyword arguments {'gravity': 5.0}" in capsys.readouterr().err
    # a value of the wrong type: refused as well, not a TypeError from the env's step mid-evaluation
    assert fas_main([*argv, "--env-kwargs", "g:abc", "--no-plot", "--out", str(tmp_path / "out3")]) == 2
    assert "made with keyword arguments {'g': 'abc'} fails on its first step (TypeError" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fas_main([*argv, "--env-kwargs", "g=5.0"])
    assert "'g=5.0' is not KEY:VALUE (e.g. g:5.0)" in capsys.readouterr().err


def test_cli_evaluates_an_rl_zoo_run_on_the_env_it_trained_on(tmp_path, capsys, monkeypatch):
    """As rl_zoo3.enjoy makes it again: the run's env_kwargs (args.yml) and env_wrapper (config.yml)."""
    from sb3_contrib.common.wrappers import TimeFeatureWrapper

    def make(g=5.0):
        return TimeFeatureWrapper(gymnasium.make("Pendulum-v1", g=g))

    sac = SAC("MlpPolicy", make(), policy_kwargs=dict(net_arch=[16]), seed=0)
    wrapper = "sb3_contrib.common.wrappers.TimeFeatureWrapper"
    logs = zoo_run(tmp_path, sac, [("env_wrapper", wrapper), ("policy", "MlpPolicy")], [("env_kwargs", {"g": 5.0})])
    argv = [str(logs), "--algo", "sac", "--env", "Pendulum-v1", "--asls", "1", "2", "--n-eval-episodes", "1", "--seed", "3"]
    assert fas_main([*argv, "--no-plot", "--out", str(tmp_path / "out")]) == 0
    entry = json.loads((tmp_path / "out" / "results.json").read_text())["models"][0]
    expected = evaluate_fas(sac, make, asls=(1, 2), n_eval_episodes=1, seed=3, env_id="Pendulum-v1")
    assert entry["mean_returns"] == pytest.approx(expected.mean_returns) and entry["env_kwargs"] == {"g": 5.0}
    # the command's --env-kwargs update the run's, as in rl_zoo3.enjoy
    assert fas_main([*argv, "--env-kwargs", "g:7.5", "--no-plot", "--out", str(tmp_path / "out")]) == 0
    entry = json.loads((tmp_path / "out" / "results.json").read_text())["models"][0]
    at_7_5 = evaluate_fas(sac, lambda: make(g=7.5), asls=(1, 2), n_eval_episodes=1, seed=3, env_id="Pendulum-v1")
    assert entry["mean_returns"] == pytest.approx(at_7_5.mean_returns) and entry["env_kwargs"] == {"g": 7.5}
    assert expected.mean_returns != pytest.approx(
        evaluate_fas(sac, lambda: make(g=10.0), asls=(1, 2), n_eval_episodes=1, seed=3, env_id="Pendulum-v1").mean_returns
    )
    # without rl-zoo3 the run's settings are not read, and a note says so (here the spaces then differ)
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rl_zoo3" else real_find_spec(name, *a))
    capsys.readouterr()
    assert fas_main([*argv, "--no-plot", "--out", str(tmp_path / "out2")]) == 2
    assert "config.yml is not read without rl-zoo3 (pip install 'sb3-srl[zoo]')" in capsys.readouterr().err
    monkeypatch.undo()
    # a run on stacked frames cannot be fed one observation per decision
    stacked = zoo_run(tmp_path / "stacked", sac, [("frame_stack", 4), ("policy", "MlpPolicy")])
    assert fas_main([str(stacked), "--algo", "sac", "--env", "Pendulum-v1", "--no-plot", "--out", str(tmp_path / "out3")]) == 2
    assert "trained on stacked frames (frame_stack: 4, VecFrameStack)" in capsys.readouterr().err


def test_cli_a_model_of_another_env_fails_before_the_others_are_evaluated(tmp_path, srl_model, capsys, monkeypatch):
    path, other = tmp_path / "srl.zip", tmp_path / "mountain_car.zip"
    srl_model.save(path)
    SAC("MlpPolicy", "MountainCarContinuous-v0", policy_kwargs=dict(net_arch=[8])).save(other)
    monkeypatch.setattr(fas_cli, "evaluate_fas", lambda *a, **k: pytest.fail("evaluated before checking every model"))
    assert fas_main([str(path), f"sac:{other}", "--env", "Pendulum-v1", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{other}: Observation spaces do not match" in err and "trained on another env" in err


@pytest.mark.parametrize("out", ["afile", "afile/sub"])
def test_cli_output_in_the_way_of_a_file_fails_before_evaluating(tmp_path, srl_model, capsys, monkeypatch, out):
    path = tmp_path / "srl.zip"
    srl_model.save(path)
    (tmp_path / "afile").write_text("")
    monkeypatch.setattr(fas_cli, "evaluate_fas", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    assert fas_main([str(path), "--env", "Pendulum-v1", "--out", str(tmp_path / out)]) == 2
    assert "a file is in the way of that folder" in capsys.readouterr().err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_cli_read_only_output_fails_before_evaluating(tmp_path, srl_model, capsys, monkeypatch):
    path = tmp_path / "srl.zip"
    srl_model.save(path)
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    monkeypatch.setattr(fas_cli, "evaluate_fas", lambda *a, **k: pytest.fail("evaluated before checking --out"))
    assert fas_main([str(path), "--env", "Pendulum-v1", "--out", str(locked / "o")]) == 2
    assert "cannot be created" in capsys.readouterr().err


def test_cli_prints_the_table_when_saving_fails(tmp_path, srl_model, capsys, monkeypatch):
    path = tmp_path / "srl.zip"
    srl_model.save(path)
    real_open = open

    def failing_open(file, mode="r", *args, **kwargs):
        if str(file).endswith("results.json") and "w" in mode:
            raise PermissionError(13, "Permission denied")
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr("builtins.open", failing_open)
    argv = [str(path), "--env", "Pendulum-v1", "--asls", "1", "2", "--n-eval-episodes", "1", "--no-plot"]
    assert fas_main([*argv, "--out", str(tmp_path / "o")]) == 0
    captured = capsys.readouterr()
    assert "Frequency-Averaged Score" in captured.out and "could not write the results" in captured.err


def test_cli_interrupted_keeps_the_asls_done_as_partial(tmp_path, srl_model, capsys, monkeypatch):
    path = tmp_path / "srl.zip"
    srl_model.save(path)
    run_episodes, calls = fas_evaluation.run_episodes, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # Ctrl-C during the third ASL
        return run_episodes(*args, **kwargs)

    monkeypatch.setattr(fas_evaluation, "run_episodes", interrupted)
    out = tmp_path / "o"
    argv = [str(path), "--env", "Pendulum-v1", "--asls", "1", "2", "4", "--n-eval-episodes", "1", "--out", str(out)]
    assert fas_main(argv) == 130
    captured = capsys.readouterr()
    assert "Interrupted" in captured.err and "partial" in captured.out
    # Strict JSON (JavaScript's JSON.parse and jq refuse NaN): a partial row's FAS is null
    summary = json.loads((out / "results.json").read_text(), parse_constant=lambda name: pytest.fail(f"{name} in JSON"))
    assert summary["partial"] and summary["models"][0]["asls"] == [1, 2] and summary["models"][0]["partial"]
    assert summary["models"][0]["fas"] is None and (out / "results.csv").read_text().splitlines()[1].endswith(",")


@pytest.mark.parametrize("option", ["--n-envs", "--n-eval-episodes"])
def test_cli_counts_below_one_are_usage_errors(option, capsys):
    with pytest.raises(SystemExit) as exit_info:
        fas_main(["m.zip", "--env", "Pendulum-v1", option, "0"])
    assert exit_info.value.code == 2 and f"{option}: expected an integer >= 1, got 0" in capsys.readouterr().err


def test_cli_negative_seed_and_the_output_default_in_help(capsys):
    with pytest.raises(SystemExit) as exit_info:
        fas_main(["m.zip", "--env", "Pendulum-v1", "--seed", "-1"])
    assert exit_info.value.code == 2 and "--seed: expected an integer >= 0, got -1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        fas_main(["--help"])
    assert "(default: fas_results)" in capsys.readouterr().out
