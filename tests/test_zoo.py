"""RL Zoo integration, through the real command lines (subprocesses, tiny budgets)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from sb3_srl import SRL
from sb3_srl.fas import FAS_CONSTANTS
from tests.conftest import HANG_TIMEOUT

pytest.importorskip("rl_zoo3")

ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "hyperparams"
# The paper's budgets in primitive steps (reference, section 5)
BUDGETS = {
    "Pendulum-v1": 3e4,
    "LunarLanderContinuous-v3": 5e5,
    "Reacher-v5": 5e5,
    "Hopper-v5": 1e6,
    "Walker2d-v5": 1e6,
    "InvertedPendulum-v5": 1e6,
    "InvertedDoublePendulum-v5": 1e6,
    "Swimmer-v5": 1e6,
    "Ant-v5": 5e6,
    "HalfCheetah-v5": 5e6,
    "Humanoid-v5": 1e7,
}


def fast(*hyperparams):
    """Tiny-budget settings (extra ``key:value`` hyperparameters appended)."""
    return [
        "--hyperparams",
        "learning_starts:100",
        "batch_size:32",
        *hyperparams,
        "--eval-freq",
        "200",
        "--eval-episodes",
        "1",
    ]


FAST = fast()


def run(args, cwd, timeout=HANG_TIMEOUT, module="rl_zoo3.train"):
    out = subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out.stdout + out.stderr


def load(name):
    return yaml.safe_load((HYPERPARAMS / name).read_text())


def test_yaml_files():
    srl, sac, sac_j = load("srl.yml"), load("sac.yml"), load("sac_j.yml")
    assert set(srl) == set(sac) == set(sac_j) == {"default", *BUDGETS}
    assert set(BUDGETS) == set(FAS_CONSTANTS)
    for env_id, hp in srl.items():
        assert hp["policy"] == "MlpSequencePolicy" and sac[env_id]["policy"] == "MlpPolicy"
        assert hp["n_timesteps"] == BUDGETS.get(env_id, 1e6) and isinstance(hp["n_timesteps"], float)
        assert isinstance(hp["learning_rate"], float) and isinstance(hp["dynamics_learning_rate"], float)
        assert hp["learning_starts"] == (1000 if env_id == "Pendulum-v1" else 10000)
        assert hp["seq_len"] in (2, 4, 8, 16) and hp["policy_delay"] == 4
        assert isinstance(hp["policy_kwargs"], str)
        # the drop-in comparison: every setting SAC has is the same
        shared = {k: v for k, v in hp.items() if k not in ("policy", "policy_kwargs", "callback") and k in sac[env_id]}
        assert shared == {k: sac[env_id][k] for k in shared}
        assert set(sac[env_id]) - set(hp) == set()
        if env_id != "default":
            (callback,) = hp["callback"]
            assert set(callback) == {"sb3_srl.FASEvalCallback"}
        # SAC-J: the same primitive budget, counted in decisions
        j = sac_j[env_id]["vec_env_wrapper"][0]["sb3_srl.SequenceVecWrapper"]["steps_per_decision"]
        assert sac_j[env_id]["vec_env_wrapper"][0]["sb3_srl.SequenceVecWrapper"]["mode"] == "repeat"
        assert sac_j[env_id]["n_timesteps"] * j == sac[env_id]["n_timesteps"]
        assert sac_j[env_id]["learning_starts"] * j == sac[env_id]["learning_starts"]
    # SAC-R-16: the tasks of its results rows, about the same primitive budget in decisions of 8.5 steps on average
    sac_r = load("sac_r.yml")
    assert set(sac_r) == {"default", "Pendulum-v1", "Hopper-v5"}
    for env_id, hp in sac_r.items():
        (wrapper,) = hp["vec_env_wrapper"]
        assert wrapper == {"sb3_srl.baselines.RandomFrameSkip": {"max_steps": 16}}
        assert round(sac[env_id]["n_timesteps"] / 8.5) == hp["n_timesteps"]
        assert round(sac[env_id]["learning_starts"] / 8.5) == hp["learning_starts"]
        assert {k: v for k, v in hp.items() if k not in ("n_timesteps", "learning_starts", "vec_env_wrapper", "callback")} == {
            k: v for k, v in sac[env_id].items() if k not in ("n_timesteps", "learning_starts", "callback")
        }
    assert srl["Ant-v5"]["env_kwargs"] == {"include_cfrc_ext_in_observation": False}
    assert srl["Ant-v5"]["callback"][0]["sb3_srl.FASEvalCallback"]["env_kwargs"] == srl["Ant-v5"]["env_kwargs"]


def test_plain_python_imports_neither_torch_nor_sb3_srl():
    code = "import sys; print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'sb3_srl', 'rl_zoo3', 'zoo_plugin'}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    # the hook is there (zoo_plugin, standard library only), nothing heavy
    assert out.stdout.strip() == "['zoo_plugin']"
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", "pass"], capture_output=True, text=True, check=True)
    imported = {line.rsplit("|", 1)[-1].strip() for line in out.stderr.splitlines()}
    assert not any(name.split(".")[0] in ("torch", "sb3_srl", "rl_zoo3", "stable_baselines3") for name in imported)


def test_hook_line_is_silent_where_zoo_plugin_is_gone(tmp_path):
    """A stale install (an editable checkout deleted or moved) must not print a traceback at every start."""
    line = (ROOT / "zoo_plugin" / "sb3_srl_zoo.pth").read_text().strip()
    assert line.startswith("import ")  # site.py executes only lines that start with "import"
    # -S: no site-packages, so zoo_plugin cannot be found from tmp_path
    out = subprocess.run([sys.executable, "-S", "-c", line], capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0 and out.stdout == "" and out.stderr == ""
    found = subprocess.run(
        [sys.executable, "-S", "-c", f"{line}; import sys; print(sys.modules['zoo_plugin'].__name__)"],
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert found.stdout.strip() == "zoo_plugin", found.stderr


@pytest.mark.slow
def test_train_enjoy_continue(tmp_path):
    """Train (seq_len 4), enjoy, continue with -i: the YAML's seq_len (16) keeps the model's; -params seq_len:8 changes it."""
    fas_callback = "callback:[{'sb3_srl.FASEvalCallback': {'eval_freq': 200, 'n_eval_episodes': 1, 'asls': [1, 2]}}]"
    out = run(
        [
            "--algo",
            "srl",
            "--env",
            "Pendulum-v1",
            "-n",
            "400",
            "-f",
            "logs",
            "--save-replay-buffer",
            *fast(fas_callback, "seq_len:4"),
        ],
        tmp_path,
    )
    assert f"Loading hyperparameters from: {HYPERPARAMS / 'srl.yml'}" in out
    run_dir = tmp_path / "logs" / "srl" / "Pendulum-v1_1"
    for name in ("Pendulum-v1.zip", "best_model.zip", "replay_buffer.pkl", "fas_evaluations.npz", "best_fas_model.zip"):
        assert (run_dir / name).is_file(), name
    assert np.load(run_dir / "fas_evaluations.npz")["timesteps"].tolist() == [200, 400]

    out = run(
        ["--algo", "srl", "--env", "Pendulum-v1", "-f", "logs", "--no-render", "-n", "250"], tmp_path, module="rl_zoo3.enjoy"
    )
    assert "Mean reward" in out and "Episode Length 200" in out

    saved = run_dir / "Pendulum-v1.zip"
    out = run(["--algo", "srl", "--env", "Pendulum-v1", "-n", "200", "-f", "logs", "-i", str(saved), *FAST], tmp_path)
    assert "Loading pretrained agent" in out and "Loading replay buffer" in out
    first = SRL.load(saved)
    continued = SRL.load(tmp_path / "logs" / "srl" / "Pendulum-v1_2" / "Pendulum-v1.zip")
    assert first.seq_len == continued.seq_len == 4
    # the zoo restarts the step counter (as for SAC); the update counter and the weights carry on
    assert first._n_updates == 300 and continued._n_updates == 300 + 100
    first_w = next(first.dynamics.parameters()).detach()
    continued_w = next(continued.dynamics.parameters()).detach()
    # continued from the saved model: close to it, not a fresh initialisation
    assert 0 < (continued_w - first_w).abs().max() < 0.1

    out = run(
        ["--algo", "srl", "--env", "Pendulum-v1", "-n", "200", "-f", "logs", "-i", str(saved), *fast("seq_len:8")], tmp_path
    )
    assert "trained with seq_len=4 as seq_len=8" in out
    assert SRL.load(tmp_path / "logs" / "srl" / "Pendulum-v1_3" / "Pendulum-v1.zip").seq_len == 8


@pytest.mark.slow
def test_explicit_entry_point_and_default_entry(tmp_path):
    # MountainCarContinuous-v0 has no entry: the 'default' one is used
    out = run(
        ["train", "--algo", "srl", "--env", "MountainCarContinuous-v0", "-n", "300", "-f", "logs", *FAST],
        tmp_path,
        module="sb3_srl.zoo",
    )
    assert "Using 'default' hyperparameters" in out
    assert (tmp_path / "logs" / "srl" / "MountainCarContinuous-v0_1" / "MountainCarContinuous-v0.zip").is_file()
    run(
        ["enjoy", "--algo", "srl", "--env", "MountainCarContinuous-v0", "-f", "logs", "--no-render", "-n", "100"],
        tmp_path,
        module="sb3_srl.zoo",
    )


def test_explicit_entry_point_without_rl_zoo_names_the_extra(monkeypatch):
    from sb3_srl.cli.zoo import main

    monkeypatch.setitem(sys.modules, "rl_zoo3", None)  # as if not installed: importing it raises ImportError
    with pytest.raises(SystemExit, match=r"RL Zoo is not installed: pip install 'sb3-srl\[zoo\]'"):
        main(["train", "--algo", "srl", "--env", "Pendulum-v1"])


@pytest.mark.slow
def test_sac_drop_in_and_sac_j(tmp_path):
    # The README's command as written, from a folder with no hyperparams/ in it (as after pip install)
    out = run(
        ["--algo", "sac", "--env", "Pendulum-v1", "-n", "300", "-f", "logs", "-conf", "hyperparams/sac.yml", *FAST], tmp_path
    )
    assert "hyperparams/sac.yml not found here: using the packaged" in out
    run(
        ["--algo", "sac", "--env", "Pendulum-v1", "-n", "100", "-f", "logs", "-conf", str(HYPERPARAMS / "sac_j.yml"), *FAST],
        tmp_path,
    )
    # SAC-J: 100 decisions of 4 primitive steps each, Monitor counts the primitive steps
    monitor = (tmp_path / "logs" / "sac" / "Pendulum-v1_2" / "0.monitor.csv").read_text().splitlines()[2:]
    assert [int(float(line.split(",")[1])) for line in monitor] == [200, 200]


@pytest.mark.slow
def test_latent_srl_through_the_zoo(tmp_path):
    """-conf hyperparams/srl_latent.yml from any folder (the packaged file), trained and enjoyed as any SRL model."""
    run(
        ["--algo", "srl", "--env", "Pendulum-v1", "-n", "200", "-f", "logs", "-conf", "hyperparams/srl_latent.yml", *FAST],
        tmp_path,
    )
    model = SRL.load(tmp_path / "logs" / "srl" / "Pendulum-v1_1" / "Pendulum-v1.zip")
    assert type(model.policy).__name__ == "LatentSequencePolicy" and model.policy.latent_dim == 50 and model.seq_len == 16
    run(["--algo", "srl", "--env", "Pendulum-v1", "-f", "logs", "--no-render", "-n", "50"], tmp_path, module="rl_zoo3.enjoy")


@pytest.mark.slow
def test_temporl_through_the_zoo_and_the_fas_cli(tmp_path):
    """--algo temporl with the packaged hyperparams/temporl.yml (found without -conf), then the FAS CLI at forced ASLs."""
    run(["--algo", "temporl", "--env", "Pendulum-v1", "-n", "300", "-f", "logs", *FAST], tmp_path)
    path = tmp_path / "logs" / "temporl" / "Pendulum-v1_1" / "Pendulum-v1.zip"
    from sb3_srl import TempoRL

    assert TempoRL.load(path).max_skip == 6  # the paper's for Pendulum
    out = run(
        [f"temporl:{path}", "--env", "Pendulum-v1", "--asls", "1", "2", "--n-eval-episodes", "1", "--no-plot"],
        tmp_path,
        module="sb3_srl.fas",
    )
    assert "Frequency-Averaged Score" in out


@pytest.mark.slow
def test_gpm_through_the_zoo_and_the_fas_cli(tmp_path):
    """--algo gpm with the packaged hyperparams/gpm.yml (the authors' Pendulum configuration), then the FAS CLI."""
    run(["--algo", "gpm", "--env", "Pendulum-v1", "-n", "300", "-f", "logs", *FAST], tmp_path)
    path = tmp_path / "logs" / "gpm" / "Pendulum-v1_1" / "Pendulum-v1.zip"
    from sb3_srl import GPM

    model = GPM.load(path)
    assert model.plan_length == 3 and model.lr_schedule(1) == 5e-4 and model.policy.gru_hidden_size == 100
    out = run(
        [f"gpm:{path}", "--env", "Pendulum-v1", "--asls", "1", "5", "--n-eval-episodes", "1", "--no-plot"],
        tmp_path,
        module="sb3_srl.fas",
    )
    assert "Frequency-Averaged Score" in out


@pytest.mark.parametrize("algo, own", [("srl", "seq_len"), ("temporl", "max_skip"), ("gpm", "plan_length")])
def test_each_algorithm_has_a_search_space_whose_trials_train(algo, own):
    """-optimize draws from SAC's space plus the algorithm's own; a trial's parameters make a model that trains."""
    import optuna
    import rl_zoo3.hyperparams_opt
    import rl_zoo3.utils

    sampler, converter = rl_zoo3.hyperparams_opt.HYPERPARAMS_SAMPLER[algo], rl_zoo3.hyperparams_opt.HYPERPARAMS_CONVERTER[algo]
    trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0)).ask()
    sampled = sampler(trial, 1, 1, {"using_her_replay_buffer": False, "her_kwargs": {}})
    assert {own, "batch_size_pow", "learning_rate", "net_arch"} <= set(trial.params)
    # a finished trial's parameters give the same keyword arguments (the zoo loads a best trial this way)
    assert converter(trial.params) == sampled
    sampled.update(learning_starts=20, buffer_size=500, batch_size=8, train_freq=1, gradient_steps=1)
    model = rl_zoo3.utils.ALGOS[algo]("MlpPolicy", "Pendulum-v1", **sampled)
    assert model.learn(40).num_timesteps == 40


@pytest.mark.slow
def test_two_workers_share_one_study(tmp_path):
    import optuna

    storage = str(tmp_path / "study.log")
    args = [
        "--algo",
        "srl",
        "--env",
        "Pendulum-v1",
        "-n",
        "300",
        "-f",
        "logs",
        "-optimize",
        "--n-trials",
        "1",
        "--n-evaluations",
        "1",
        "--study-name",
        "shared",
        "--storage",
        storage,
        *FAST,
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    workers = [
        subprocess.Popen(
            [sys.executable, "-m", "rl_zoo3.train", *args, "--seed", str(seed)],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for seed in (1, 2)
    ]
    outputs = [worker.communicate(timeout=HANG_TIMEOUT)[0] for worker in workers]
    assert all(worker.returncode == 0 for worker in workers), outputs
    study = optuna.load_study(
        study_name="shared", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(storage))
    )
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    # Both trials were drawn from SRL's search space (SAC's plus these), not from SAC's alone
    assert len(complete) == 2
    srl_space = {"seq_len", "policy_delay", "dynamics_learning_rate", "dynamics_net_arch", "batch_size_pow"}
    assert all(srl_space <= set(t.params) for t in complete)


@pytest.mark.slow
def test_wheel_ships_the_hook_and_the_yamls(tmp_path):
    import zipfile

    out = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=HANG_TIMEOUT,
    )
    assert out.returncode == 0, out.stderr
    (wheel,) = tmp_path.glob("sb3_srl-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "sb3_srl_zoo.pth" in names
    assert {f"zoo_plugin/hyperparams/{name}.yml" for name in ("srl", "sac", "sac_j", "sac_r")} <= names
    assert "sb3_srl/srl/srl.py" in names and "zoo_plugin/registration.py" in names
