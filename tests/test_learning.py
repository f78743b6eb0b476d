"""SRL-4, latent SRL-4, TempoRL and GPM learn Pendulum-v1 with a modest budget.

Threshold: mean deterministic return over 10 episodes > -700, where a uniform random policy scores
about -1200 (measured in the test). Observed when the tests were written (5,000 steps, 1 torch thread):
SRL-4 seed 0 -218 +- 125 and seed 1 -235 +- 157, i.e. a margin of about 470 over the threshold (with the
termination model on by default, seed 0 -221); latent SRL-4 seed 0 -234 +- 152, and -236 +- 156 without the
termination model, as it runs here; GPM seed 0, with its own replanning, 5 episodes: -148 +- 50 at 3,000 steps
(it runs 3,000; -1,445 at 2,000), -145 +- 49 at 4,000.
"""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_srl import SRL
from sb3_srl.baselines import GPM, TempoRL
from sb3_srl.common.precision import bf16_supported

THRESHOLD = -700.0


class RandomPolicy:
    def __init__(self, action_space):
        self.action_space = action_space

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.array([self.action_space.sample() for _ in range(len(obs))]), state


@pytest.mark.parametrize(
    "precision",
    [
        "fp32",
        pytest.param("bf16", marks=pytest.mark.skipif(not bf16_supported(th.device("cpu")), reason="no native bf16 here")),
    ],
)
@pytest.mark.slow
def test_srl4_beats_random_on_pendulum(precision):
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=1000, seed=0, precision=precision)
        model.learn(5000)
        eval_env = make_vec_env("Pendulum-v1", n_envs=1, seed=100)
        srl_mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
        eval_env.action_space.seed(0)
        random_mean, _ = evaluate_policy(RandomPolicy(eval_env.action_space), eval_env, n_eval_episodes=10)
    finally:
        th.set_num_threads(threads)
    print(f"SRL-4 ({precision}) {srl_mean:.0f}, random {random_mean:.0f}")
    assert random_mean < -900
    assert srl_mean > THRESHOLD, f"SRL-4 mean return {srl_mean:.0f} <= {THRESHOLD} (random policy: {random_mean:.0f})"


@pytest.mark.parametrize(
    "name, make",
    [
        # Pendulum never terminates: a termination model would add cost here and test nothing the unit tests do not
        (
            "latent SRL-4",
            lambda: SRL(
                "LatentMlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=1000, seed=0, termination_model=False
            ),
        ),
        ("TempoRL", lambda: TempoRL("MlpPolicy", "Pendulum-v1", max_skip=6, learning_starts=1000, seed=0)),
        ("GPM", lambda: GPM("MlpPolicy", "Pendulum-v1", learning_starts=1000, seed=0)),
    ],
)
@pytest.mark.slow
def test_the_other_systems_beat_random_on_pendulum(name, make):
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = make().learn(3000 if name == "GPM" else 5000)
        mean, _ = evaluate_policy(model, make_vec_env("Pendulum-v1", n_envs=1, seed=100), n_eval_episodes=10)
    finally:
        th.set_num_threads(threads)
    assert mean > THRESHOLD, f"{name} mean return {mean:.0f} <= {THRESHOLD}"
