"""Baselines: chunked SAC (buffer, acting), online planning with SRL's model, the reproduction harness."""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_srl import SRL, SequenceVecWrapper, evaluate_fas
from sb3_srl.baselines import ChunkedPolicy, ChunkReplayBuffer, OnlinePlanningPolicy
from sb3_srl.common.type_aliases import SequencePredictor
from sb3_srl.fas.evaluation import uses_sequences
from tests.conftest import HANG_TIMEOUT, SMALL
from tests.envs import CadenceEnv

ROOT = Path(__file__).resolve().parents[1]


def test_the_baselines_load_refuses_another_algorithms_file_and_an_env_id(tmp_path):
    from sb3_srl import GPM, TempoRL

    tiny = dict(policy_kwargs=dict(net_arch=[8]))
    SAC("MlpPolicy", "Pendulum-v1", **tiny).save(tmp_path / "sac")
    TempoRL("MlpPolicy", "Pendulum-v1", skip_net_arch=[8], **tiny).save(tmp_path / "temporl")
    GPM("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8], gru_hidden_size=8)).save(tmp_path / "gpm")
    SRL("MlpSequencePolicy", "Pendulum-v1", **SMALL).save(tmp_path / "srl")
    # SB3's own error is a KeyError on the network the file lacks ('policy.optimizer')
    cases = [
        (TempoRL, "sac", r"sac.zip is not a TempoRL model: it was saved by another algorithm \(its policy is SACPolicy\)"),
        (GPM, "sac", "sac.zip is not a GPM model: it was saved by another algorithm"),
        (TempoRL, "gpm", r"gpm.zip is not a TempoRL model: it is a GPM model\. Load it with sb3_srl\.GPM\.load"),
        (GPM, "temporl", r"temporl.zip is not a GPM model: it is a TempoRL model\. Load it with sb3_srl\.TempoRL"),
        (GPM, "srl", r"srl.zip is not a GPM model: .*Load it with sb3_srl\.SRL\.load"),
    ]
    for algorithm, name, match in cases:
        with pytest.raises(ValueError, match=match):
            algorithm.load(tmp_path / f"{name}.zip")
    with pytest.raises(ValueError, match=r"is a GPM model, not an SRL model: load it with sb3_srl\.GPM\.load"):
        SRL.load(tmp_path / "gpm.zip")
    with pytest.raises(TypeError, match=r"got the env id 'Pendulum-v1'.*gymnasium\.make\('Pendulum-v1'\)"):
        TempoRL.load(tmp_path / "temporl.zip", env="Pendulum-v1")
    # their own files load, by path (with or without .zip) or file object
    assert TempoRL.load(tmp_path / "temporl").max_skip == 10
    with open(tmp_path / "gpm.zip", "rb") as file:
        assert GPM.load(file).plan_length == 3


def test_a_policy_class_of_another_family_is_refused_at_construction():
    from stable_baselines3.sac.policies import SACPolicy
    from stable_baselines3.td3.policies import TD3Policy

    from sb3_srl import GPM, TempoRL
    from sb3_srl.gpm import GPMPolicy

    # SB3 builds any class; these failed at the first gradient step ("'SACPolicy' object has no attribute 'generate'")
    cases = [(SRL, SACPolicy, "SRL builds a SequencePolicy"), (GPM, SACPolicy, "GPM builds a GPMPolicy")]
    cases += [(TempoRL, GPMPolicy, "TempoRL builds a SACPolicy"), (TempoRL, TD3Policy, "TempoRL builds a SACPolicy")]
    for algorithm, policy, message in cases:
        with pytest.raises(TypeError, match=rf"{message} \(or a subclass of it\), got {policy.__name__}: pass '"):
            algorithm(policy, "Pendulum-v1")
    assert isinstance(GPM(GPMPolicy, "Pendulum-v1").policy, GPMPolicy)


@pytest.mark.parametrize("algorithm", ["temporl", "gpm"])
def test_their_own_evaluation_of_a_vecnormalize_model_uses_frozen_statistics_and_raw_rewards(algorithm):
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_srl import GPM, TempoRL
    from sb3_srl.gpm import evaluate_own_replanning
    from sb3_srl.temporl import evaluate_own_repeats

    cls, evaluate = {"temporl": (TempoRL, evaluate_own_repeats), "gpm": (GPM, evaluate_own_replanning)}[algorithm]
    train_env = VecNormalize(make_vec_env("Pendulum-v1", seed=1))
    model = cls("MlpPolicy", train_env, learning_starts=50, buffer_size=500, batch_size=16, seed=0).learn(100)
    mean, count = train_env.obs_rms.mean.copy(), train_env.obs_rms.count
    # the model's own statistics, found through its env, on a plain env ...
    plain = evaluate(model, make_vec_env("Pendulum-v1", seed=5), n_eval_episodes=1)
    # ... are those of a VecNormalize given as env, whose rewards are not the returns and whose statistics do not move
    wrapped = evaluate(model, VecNormalize(make_vec_env("Pendulum-v1", seed=5)), n_eval_episodes=1, vec_normalize=train_env)
    assert plain == wrapped and plain["mean_return"] < -100  # Pendulum's own rewards over 200 steps
    np.testing.assert_array_equal(train_env.obs_rms.mean, mean)
    assert train_env.obs_rms.count == count


def test_chunk_buffer_rewards_and_discounts():
    env = SequenceVecWrapper(DummyVecEnv([lambda i=i: CadenceEnv(env_id=i) for i in range(2)]), steps_per_decision=4)
    model = SAC(
        "MlpPolicy",
        env,
        replay_buffer_class=ChunkReplayBuffer,
        replay_buffer_kwargs=dict(gamma=0.9),
        learning_starts=5,
        batch_size=4,
        policy_kwargs=dict(net_arch=[8]),
        seed=0,
    )
    model.learn(12)
    buffer = model.replay_buffer
    assert buffer.actions.shape[1:] == (2, 8)  # one chunk of 4 x 2 actions per transition
    for env_id in range(2):
        log = env.venv.envs[env_id].log
        row, t = 0, 0
        while row < buffer.pos:
            # the env log splits into chunks: up to 4 actions, cut at episode ends
            episode = log[t][0]
            chunk = [entry for entry in log[t : t + 4] if entry[0] == episode]
            rewards = [-np.sum(np.square(a)) for _, _, a in chunk]
            expected = sum(0.9**k * r for k, r in enumerate(rewards))
            np.testing.assert_allclose(buffer.rewards[row, env_id], expected, rtol=1e-5)
            np.testing.assert_allclose(buffer.discounts[row, env_id], 0.9 ** len(chunk), rtol=1e-6)
            t += len(chunk)
            row += 1
    samples = buffer.sample(8)
    assert samples.discounts is not None and samples.discounts.shape == (8, 1)


def test_chunk_buffer_needs_the_sequence_wrapper():
    env = CadenceEnv()
    buffer = ChunkReplayBuffer(10, env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="SequenceVecWrapper"):
        buffer.add(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros(1), np.zeros(1), [{}])


def test_chunked_policy_holds_the_last_action_past_j():
    venv = make_vec_env("Pendulum-v1", n_envs=1)
    model = SAC("MlpPolicy", SequenceVecWrapper(venv, steps_per_decision=3), policy_kwargs=dict(net_arch=[8]))
    policy = ChunkedPolicy(model, venv.action_space)
    obs = venv.reset()
    chunk = model.predict(obs, deterministic=True)[0]
    np.testing.assert_array_equal(policy.predict_sequence(obs, 2), chunk[:, :2])
    long = policy.predict_sequence(obs, 7)
    assert long.shape == (1, 7, 1)
    np.testing.assert_array_equal(long[:, :3], chunk)
    np.testing.assert_array_equal(long[:, 3:], np.repeat(chunk[:, -1:], 4, axis=1))
    result = evaluate_fas(policy, "Pendulum-v1", asls=(1, 6), n_eval_episodes=1)
    assert result.decisions_per_episode == [200, 34]
    with pytest.raises(
        ValueError, match=r"not a chunk of .*: a chunked-SAC model's action is J of the env's actions, shape \(J, 1\)"
    ):
        ChunkedPolicy(SAC("MlpPolicy", "Pendulum-v1"), venv.action_space)
    with pytest.raises(TypeError, match="ChunkedPolicy takes the env's Box action space, got Discrete"):
        ChunkedPolicy(model, gymnasium.spaces.Discrete(2))


def test_the_acting_wrappers_take_single_observations_and_refuse_bad_input_as_srl_does():
    """SB3's convention, as SRL's: one observation in, no env axis out; NaN observations and n_actions < 1 refused."""
    venv = make_vec_env("Pendulum-v1", n_envs=1)
    chunked = ChunkedPolicy(
        SAC("MlpPolicy", SequenceVecWrapper(venv, steps_per_decision=3), policy_kwargs=dict(net_arch=[8])), venv.action_space
    )
    srl = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, **SMALL)
    obs = np.array([0.5, 0.8, -1.0], dtype=np.float32)
    for policy in (srl, OnlinePlanningPolicy(srl), chunked):
        name = type(policy).__name__
        assert policy.predict_sequence(obs, 2).shape == (2, 1) and policy.predict(obs)[0].shape == (1,), name
        assert policy.predict_sequence(obs[None].repeat(3, 0), 5).shape == (3, 5, 1), name
        assert policy.predict(obs[None].repeat(3, 0))[0].shape == (3, 1), name
        first = policy.predict(obs, deterministic=True)[0]
        np.testing.assert_allclose(first, policy.predict_sequence(obs, 1)[0], rtol=1e-6, err_msg=name)
        with pytest.raises(ValueError, match="`n_actions` must be an integer >= 1, got 0"):
            policy.predict_sequence(obs, 0)
        with pytest.raises(ValueError, match="`observation` holds NaN or inf values"):
            policy.predict_sequence(np.full_like(obs, np.nan), 2)


def test_online_planning_uses_the_model_between_actions():
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, seed=0, **SMALL)
    planner = OnlinePlanningPolicy(model)
    obs = np.array([[0.5, 0.8, -1.0]], dtype=np.float32)
    actions = planner.predict_sequence(obs, 5)
    # by hand: first action of a fresh sequence at each predicted state, fed the previous action
    state, prev, expected = th.as_tensor(obs), th.zeros(1, 1), []
    with th.no_grad():
        for _ in range(5):
            action = model.actor(state, prev, 1, deterministic=True)[:, 0]
            expected.append(model.policy.unscale_action(action.numpy()))
            state, prev = model.dynamics_trainer.dynamics_target(state, action), action
    np.testing.assert_allclose(actions[0], np.concatenate(expected), rtol=1e-5)
    # it differs from SRL's own open-loop unroll (which never calls the model)
    assert not np.allclose(actions, model.predict_sequence(obs, 5))
    assert np.isfinite(evaluate_fas(planner, "Pendulum-v1", asls=(1, 4), n_eval_episodes=1).fas)
    with pytest.raises(TypeError, match="SRL model"):
        OnlinePlanningPolicy(SAC("MlpPolicy", "Pendulum-v1"))


@pytest.mark.slow
def test_reproduce_harness_tiny_grid_and_resume(tmp_path):
    out = tmp_path / "results"
    cmd = [
        sys.executable,
        str(ROOT / "benchmarks" / "reproduce.py"),
        "run",
        "--env",
        "Pendulum-v1",
        "--algos",
        "srl",
        "sac",
        "chunked",
        "--js",
        "1",
        "2",
        "--seeds",
        "0",
        "--planning-js",
        "2",
        "--budget",
        "400",
        "--learning-starts",
        "100",
        "--eval-freq",
        "200",
        "--eval-episodes",
        "1",
        "--fas-episodes",
        "1",
        "--jobs",
        "2",
        "--out",
        str(out),
        "--srl-kwargs",
        '{"policy_delay": 2}',
    ]
    # Without MALLOC_* of the caller's, so that what the runs record is the harness's own setting
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_TIMEOUT, env=env)
    assert first.returncode == 0, first.stderr[-3000:]
    names = sorted(p.name for p in out.glob("*.json"))
    # SRL's runs are the default's, with the termination model: the record says so and the files are named so
    assert names == [
        "chunked-2-s0.json",
        "planning-2-term-s0.json",
        "sac-1-s0.json",
        "sac-2-s0.json",
        "srl-2-term-s0.json",
    ]
    record = json.loads((out / "srl-2-term-s0.json").read_text())
    assert len(record["mean_returns_final"]) == 16 and len(record["mean_returns_best"]) == 16
    assert record["budget"] == 400 and record["torch_threads"] == 1
    assert record["srl_kwargs"] == {"termination_model": True, "policy_delay": 2}
    # the learning curve: every eval_freq primitive steps, at J and at ASL 1; the best checkpoint is one of them
    assert [point["step"] for point in record["curve"]] == [200, 400]
    assert (
        record["best_step"] in (200, 400) and max(p["return_at_j"] for p in record["curve"]) == record["best_eval_return_at_j"]
    )
    sac_2 = json.loads((out / "sac-2-s0.json").read_text())
    assert [point["step"] for point in sac_2["curve"]] == [200, 400]  # primitive steps, also for SAC-J
    planning = json.loads((out / "planning-2-term-s0.json").read_text())
    assert planning["train_wall_clock_s"] == record["train_wall_clock_s"]  # the same run, acting through its model
    assert record["trained_precision"] == "fp32"
    assert {"torch", "stable_baselines3", "sb3_srl"} <= set(record["versions"]) and "reproduce.py" in record["command"]
    assert record["versions"]["malloc"] == "MALLOC_MMAP_THRESHOLD_=4000000000 MALLOC_TRIM_THRESHOLD_=40000000000"
    assert record["train_primitive_steps_per_s"] > 0
    summary = (out / "summary.md").read_text()
    assert "| SRL-2, termination model | 2 | 1 |" in summary and "| chunked SAC-2 |" in summary
    assert "| online planning-2, termination model |" in summary
    assert "FAS, final model | FAS, best checkpoint" in summary
    # the learning curve's level: the return at J of the evaluations from a third of the budget on (both here)
    late = np.array([point["return_at_j"] for point in record["curve"]])
    srl_row = next(line for line in summary.splitlines() if line.startswith("| SRL-2, termination model |"))
    assert f"| {late.mean():.0f} +- {late.std():.0f} |" in srl_row
    for plot in ("fas_vs_asl.png", "learning_curves.png"):
        assert (out / plot).read_bytes().startswith(b"\x89PNG")
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=HANG_TIMEOUT, env=env)
    assert "4 runs, 4 already finished, 0 to do" in second.stdout


def test_reproduce_summary_names_settings_that_differ_between_runs(tmp_path):
    # Runs of one folder from several invocations: SAC-16 on one torch thread, SRL-16 on two
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import reproduce

    for name in ("sac-16-s0.json", "srl-16-term-s0.json"):
        (tmp_path / name).write_bytes((ROOT / "benchmarks" / "results" / "Hopper-v5-1M" / name).read_bytes())
    reproduce.summary(argparse.Namespace(out=str(tmp_path)))
    footer = (tmp_path / "summary.md").read_text()
    assert "torch threads per run: 1 (sac-16-s0); 2 (srl-16-term-s0)." in footer
    assert "Budget 1000000 primitive steps, learning_starts 10000," in footer  # what they share, once


def test_reproduce_row_names_and_tags():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import reproduce

    paper = dict(algo="srl", j=16, srl_kwargs={"actor_ema_tau": None})
    bf16 = dict(paper, precision="bf16")
    through_model = dict(algo="srl", j=16, srl_kwargs={"backprop_through_model": True, "train_seq_len": 32})
    assert (reproduce.run_tag(paper), reproduce.label(paper)) == ("", "SRL-16")
    # bf16 gets its own files and row but is the paper's method (the paper's FAS stays in its row)
    assert (reproduce.run_tag(bf16), reproduce.method_tag(bf16), reproduce.label(bf16)) == ("-bf16", "", "SRL-16, bf16")
    assert reproduce.run_tag(through_model) == reproduce.method_tag(through_model) == "-h32-bptm"
    assert reproduce.label(through_model) == "SRL-16, trained on 32, through the model"
    assert reproduce.label(dict(algo="sac", j=1, precision="bf16")) == "SAC, bf16"
    # Records written since the termination model became the default say which loss ran; older ones, without
    # the key, ran the paper's
    default = dict(algo="srl", j=16, srl_kwargs={"termination_model": True})
    papers = dict(algo="srl", j=16, srl_kwargs={"termination_model": False})
    assert (reproduce.run_tag(default), reproduce.label(default)) == ("-term", "SRL-16, termination model")
    assert (reproduce.run_tag(papers), reproduce.label(papers)) == ("", "SRL-16")


def test_episode_lengths_counts_primitive_steps_open_loop():
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import episode_lengths

    env = CadenceEnv(env_id=1)  # episode 0: 5 steps, terminated; episode 1: 6 steps, truncated
    model = SRL("MlpSequencePolicy", env, seq_len=4, learning_starts=0, seed=0)
    predict_sequence, observed, prev_actions = model.predict_sequence, [], []

    def spy(observation: np.ndarray, n_actions: int, prev_action: np.ndarray | None = None) -> np.ndarray:
        observed.append((int(observation[0, 1]), n_actions))  # the env's step counter t, and k
        prev_actions.append(prev_action)
        return predict_sequence(observation, n_actions=n_actions, prev_action=prev_action)

    model.predict_sequence = spy  # type: ignore[method-assign]
    for k, expected_length, expected_observations in [(2, 5, [0, 2, 4]), (4, 6, [0, 4])]:
        observed.clear()
        prev_actions.clear()
        start = len(env.log)
        length, episode_return, x, terms = episode_lengths.play(model, env, k, seed=0)
        # One observation every k steps, k actions open loop, stopping mid-sequence where the episode ends
        assert observed == [(t, k) for t in expected_observations]
        # As FAS plays it: the GRU is fed the action executed just before the decision, none at the episode's start
        assert prev_actions[0] is None
        for t, prev_action in zip(expected_observations[1:], prev_actions[1:]):
            np.testing.assert_array_equal(prev_action[0], env.log[start + t - 1][2])
        assert length == expected_length == len(env.log) - start
        assert episode_return == pytest.approx(sum(-np.sum(action**2) for _, _, action in env.log[start:]))
        assert np.isnan(x) and terms == {}  # the env reports no x_position and no reward terms


def test_episode_lengths_reward_terms_add_up_to_the_return():
    # Hopper-v5 reports its forward, control and survival terms in each step's info: their episode sums are the return
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import episode_lengths

    env = gymnasium.make("Hopper-v5")
    model = SRL("MlpSequencePolicy", env, seq_len=4, seed=0, **SMALL)
    length, episode_return, x, terms = episode_lengths.play(model, env, 4, seed=0)
    assert set(terms) == {"reward_forward", "reward_ctrl", "reward_survive"}
    assert sum(terms.values()) == pytest.approx(episode_return)
    assert terms["reward_survive"] == pytest.approx(length - 1)  # Hopper's healthy reward: 1 per step but the fall
    assert np.isfinite(x)


def test_episode_lengths_command_line_on_saved_models(tmp_path, monkeypatch, capsys):
    # The script's own parsing of --models goes through the FAS CLI's: an SRL zip and a SAC zip, one row per k
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import episode_lengths

    SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, seed=0, **SMALL).save(tmp_path / "srl.zip")
    SAC("MlpPolicy", "Pendulum-v1", seed=0, policy_kwargs=dict(net_arch=[8])).save(tmp_path / "sac.zip")
    argv = ["episode_lengths.py", "--env", "Pendulum-v1", "--ks", "1", "4", "--episodes", "1", "--models"]
    monkeypatch.setattr(sys, "argv", [*argv, str(tmp_path / "srl.zip"), f"sac:{tmp_path / 'sac.zip'}"])
    episode_lengths.main()
    rows = [line.split() for line in capsys.readouterr().out.splitlines()[2:]]
    assert [(row[0], row[1], row[2]) for row in rows] == [
        (f"{tmp_path.name}/{name}", k, "200") for name in ("srl", "sac") for k in ("1", "4")
    ]  # Pendulum's episodes are truncated at 200 primitive steps whatever the k
    # An env without reward terms is refused before any episode
    monkeypatch.setattr(sys, "argv", [*argv, str(tmp_path / "srl.zip"), "--reward-terms"])
    with pytest.raises(SystemExit, match="reports no reward terms"):
        episode_lengths.main()
    assert len(capsys.readouterr().out.splitlines()) == 2  # the header, no episode played
    monkeypatch.setattr(sys, "argv", [*argv, str(tmp_path / "missing.zip")])
    with pytest.raises(SystemExit, match="does not exist"):
        episode_lengths.main()
    capsys.readouterr()
    # --env-kwargs make the env the models play on, as the FAS CLI's do
    monkeypatch.setattr(sys, "argv", [*argv, str(tmp_path / "srl.zip"), "--env-kwargs", "max_episode_steps:50", "g:5.0"])
    episode_lengths.main()
    assert {line.split()[2] for line in capsys.readouterr().out.splitlines()[2:]} == {"50"}
    monkeypatch.setattr(sys, "argv", [*argv, str(tmp_path / "srl.zip"), "--env-kwargs", "no_such_argument:1"])
    with pytest.raises(SystemExit, match="no_such_argument"):
        episode_lengths.main()
    # A model of another env is refused before any episode, naming the fix
    monkeypatch.setattr(sys, "argv", [*argv[:2], "MountainCarContinuous-v0", *argv[3:], str(tmp_path / "srl.zip")])
    capsys.readouterr()
    with pytest.raises(SystemExit, match="trained on another env"):
        episode_lengths.main()
    assert len(capsys.readouterr().out.splitlines()) == 2  # the header, no episode played


def test_throughput_tables_of_cuda_results(tmp_path):
    # The CUDA script's JSON printed here: the GPU named, its peak memory beside the RSS, ratios against SAC fp32
    def row(algo: str, j: int, precision: str, steps_per_s: float, gpu_mb: float) -> dict:
        if algo == "sac":
            latencies = dict(predict_per_step_us=100.0)
        else:
            latencies = dict(decision_16_us=800.0, per_action_16_us=50.0, decision_30_us=900.0, per_action_30_us=30.0)
        return dict(
            algo=algo,
            j=j,
            precision=precision,
            env="Pendulum-v1",
            threads=1,
            steps_per_s=steps_per_s,
            updates=1000,
            buffer_size=1_000_000,
            peak_rss_mb=2000.0,
            device="cuda:0",
            peak_gpu_mb=gpu_mb,
            gpu="NVIDIA H100 80GB HBM3",
            malloc="glibc defaults",
            **latencies,
        )

    path = tmp_path / "throughput_cuda.json"
    path.write_text(
        json.dumps(
            [row("sac", 1, "fp32", 200.0, 40.0), row("sac", 1, "bf16", 250.0, 30.0), row("srl", 16, "bf16", 50.0, 60.0)]
        )
    )
    script = str(ROOT / "benchmarks" / "throughput.py")
    out = subprocess.run([sys.executable, script, "--from-json", str(path)], capture_output=True, text=True, check=True)
    assert "device: NVIDIA H100 80GB HBM3" in out.stdout
    srl_row = next(line for line in out.stdout.splitlines() if "SRL-16 bf16" in line)
    assert srl_row.split()[-6:] == ["0.25", "0.20", "2000", "1.00", "60", "1.50"]
    # On this CPU-only machine: a clear refusal, before any measurement
    if not th.cuda.is_available():
        refused = subprocess.run([sys.executable, script, "--device", "cuda"], capture_output=True, text=True)
        assert refused.returncode == 2 and "torch sees no CUDA device" in refused.stderr


def test_sac_r_holds_each_action_for_a_random_number_of_steps():
    """SAC-R's env: one SAC action per decision, held for k ~ U{1..J} primitive steps, k drawn per decision."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sb3_srl.baselines import RandomFrameSkip

    env = RandomFrameSkip(DummyVecEnv([lambda: CadenceEnv(env_id=1)]), max_steps=4, seed=0)
    assert env.action_space == CadenceEnv().action_space  # SB3 trains on it directly
    env.reset()
    drawn = []
    for _ in range(60):
        k = int(env.next_steps[0])
        _, _, dones, infos = env.step(np.zeros((1, 2), np.float32))
        drawn.append(k)
        assert infos[0]["n_primitive_steps"] == k or dones[0]  # an episode end cuts the last decision short
    assert set(drawn) == {1, 2, 3, 4}
    SAC("MlpPolicy", env, learning_starts=10, batch_size=16, policy_kwargs=dict(net_arch=[8])).learn(30)
    with pytest.raises(ValueError, match="`max_steps` must be an integer >= 1"):
        RandomFrameSkip(DummyVecEnv([lambda: CadenceEnv()]), max_steps=0)
    with pytest.raises(TypeError, match="RandomFrameSkip must wrap a DummyVecEnv or SubprocVecEnv directly, got CadenceEnv"):
        RandomFrameSkip(CadenceEnv(), max_steps=4)


def test_sequence_predictors_act_open_loop_and_sac_repeats():
    """FAS evaluation unrolls the models that are SequencePredictors and repeats every other model's action."""
    model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=2, **SMALL)
    venv = make_vec_env("Pendulum-v1", n_envs=1)
    sac_on_chunks = SAC("MlpPolicy", SequenceVecWrapper(venv, steps_per_decision=2), policy_kwargs=dict(net_arch=[8]))
    chunked = ChunkedPolicy(sac_on_chunks, venv.action_space)
    for predictor in (model, model.policy, OnlinePlanningPolicy(model), chunked):
        assert isinstance(predictor, SequencePredictor) and uses_sequences(predictor)
    assert not uses_sequences(SAC("MlpPolicy", "Pendulum-v1", policy_kwargs=dict(net_arch=[8])))


def tiny_algorithm(name, env, **kwargs):
    """SRL, TempoRL or GPM with tiny networks, updating from the third step on."""
    from sb3_srl import GPM, TempoRL
    from tests.conftest import TINY

    if name == "srl":
        return SRL("MlpSequencePolicy", env, learning_starts=3, batch_size=2, **TINY, **kwargs)
    if name == "temporl":
        return TempoRL("MlpPolicy", env, learning_starts=3, batch_size=2, skip_net_arch=[8], policy_kwargs=dict(net_arch=[8]))
    return GPM("MlpPolicy", env, learning_starts=3, batch_size=2, policy_kwargs=dict(net_arch=[8], gru_hidden_size=8))


@pytest.mark.parametrize("algo", ["srl", "temporl", "gpm"])
@pytest.mark.parametrize("where, what", [("obs", "observation"), ("reward", "reward")])
def test_every_algorithm_refuses_a_non_finite_env_output_before_storing_it(algo, where, what):
    """Else a NaN observation poisons the networks, and an inf ends in torch's 'Expected parameter loc ...'."""
    from tests.envs import NanEnv

    model = tiny_algorithm(algo, DummyVecEnv([lambda: NanEnv(bad_step=7, where=where)]))
    with pytest.raises(ValueError, match=f"non-finite \\(NaN or inf\\) {what} in env 0 at step 7.*Nothing of this step"):
        model.learn(20)
    assert model.replay_buffer.size() == 6 and np.all(np.isfinite(model.replay_buffer.observations[:6]))
    assert all(np.all(np.isfinite(p.detach().numpy())) for p in model.policy.parameters())


@pytest.mark.parametrize("algo", ["srl", "temporl", "gpm"])
def test_every_algorithm_refuses_an_action_dimension_without_a_range(algo):
    from tests.envs import SpacesEnv

    action_space = gymnasium.spaces.Box(np.array([-1.0, 0.5], np.float32), np.array([1.0, 0.5], np.float32))
    env = SpacesEnv(gymnasium.spaces.Box(-1, 1, (3,), np.float32), action_space)
    with pytest.raises(ValueError, match=r"needs every action dimension to have low < high.*dimension\(s\) \[1\]"):
        tiny_algorithm(algo, env)


def test_files_saved_by_0_2_load_or_say_in_one_line_what_to_do(tmp_path, capsys):
    """0.3 moved GPM and TempoRL out of sb3_srl.baselines: a 0.2 GPM zip names its policy class at the old module."""
    from sb3_srl import GPM, TempoRL
    from sb3_srl.cli.fas import main as fas_main
    from sb3_srl.gpm import GPMPolicy

    data = ROOT / "tests" / "data"
    fix = r"custom_objects=\{'policy_class': sb3_srl\.gpm\.policies\.GPMPolicy\} and save it again"
    with pytest.raises(
        ValueError, match=r"gpm_0\.2\.zip was saved by sb3-srl 0\.2, whose policy_class \(GPMPolicy\) .*" + fix
    ):
        GPM.load(data / "gpm_0.2.zip")
    gpm = GPM.load(data / "gpm_0.2.zip", custom_objects={"policy_class": GPMPolicy})
    assert gpm.predict_sequence(np.zeros(3, np.float32), 4).shape == (4, 1)
    argv = [f"gpm:{data / 'gpm_0.2.zip'}", "--env", "Pendulum-v1", "--asls", "1", "2", "--no-plot", "--out", str(tmp_path)]
    assert fas_main(argv) == 2 and "was saved by sb3-srl 0.2" in capsys.readouterr().err
    # TempoRL's zip names SB3's SACPolicy: it loads; its replay buffer pickled the skip buffer's 0.2 class
    temporl = TempoRL.load(data / "temporl_0.2.zip", env=gymnasium.make("Pendulum-v1"))
    buffer = temporl.replay_buffer
    with pytest.raises(
        ValueError, match=r"saved by sb3-srl 0\.2, whose sb3_srl\.baselines\.temporl moved to sb3_srl\.temporl"
    ):
        temporl.load_replay_buffer(data / "temporl_0.2_replay_buffer.pkl")
    assert temporl.replay_buffer is buffer  # kept
