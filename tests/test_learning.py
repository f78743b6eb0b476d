"""SRL-4 learns Pendulum-v1 with a modest budget; SRL-4 in bf16, latent SRL-4, TempoRL and GPM learn a point mass
(tests/envs.py).

Pendulum-v1: mean deterministic return over 10 episodes > -700, where a uniform random policy scores about -1200
(measured in the test). Observed when the test was written (5,000 steps, 1 torch thread): SRL-4 seed 0 -218 +- 125
and seed 1 -235 +- 157, a margin of about 470 over the threshold (with the termination model on by default, seed 0
-221).

PointMassEnv: mean return over 20 episodes > -10, where doing nothing scores about -30 (measured in the test) and a
random policy about -150. Observed when the test was written (1 torch thread, the test's settings), seeds 0-3:
latent SRL-4 at 2,000 steps -2.0, -4.2, -2.3, -3.0 (at 1,500 steps, or with a 64x64 encoder, some seeds fail);
TempoRL at 1,500 steps -2.6, -3.2, -3.5 (seeds 0-2); GPM at 1,500 steps -4.0, -4.1, -4.1, -2.4. On this task SRL-4
without temporal recall (every action scored at the sequence's first state) learned as well (-2.3, against -2.0 with
it, seed 0), so these tests check that each system learns at all; what the model's states add is checked by the unit
tests of the losses and measured in docs/results.md. SRL-4 in bf16 (where the CPU has it natively) learns the point
mass too, with the same small networks (seeds 0-3 at 2,000 steps: -2.4, -1.8, -1.9, -1.9; at 1,500 some seeds fail),
through the same bf16 code path as a Pendulum-v1 run at a sixteenth of its cost.
"""

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_srl import GPM, SRL, TempoRL
from sb3_srl.common.precision import bf16_supported
from tests.envs import PointMassEnv

THRESHOLD = -700.0
POINT_MASS_THRESHOLD = -10.0


class RandomPolicy:
    def __init__(self, action_space):
        self.action_space = action_space

    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.array([self.action_space.sample() for _ in range(len(obs))]), state


class IdlePolicy(RandomPolicy):
    def predict(self, obs, state=None, episode_start=None, deterministic=False):
        return np.zeros((len(obs), *self.action_space.shape), np.float32), state


@pytest.mark.slow
def test_srl4_beats_random_on_pendulum():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = SRL("MlpSequencePolicy", "Pendulum-v1", seq_len=4, learning_starts=1000, seed=0)
        model.learn(5000)
        eval_env = make_vec_env("Pendulum-v1", n_envs=1, seed=100)
        srl_mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
        eval_env.action_space.seed(0)
        random_mean, _ = evaluate_policy(RandomPolicy(eval_env.action_space), eval_env, n_eval_episodes=10)
    finally:
        th.set_num_threads(threads)
    print(f"SRL-4 {srl_mean:.0f}, random {random_mean:.0f}")
    assert random_mean < -900
    assert srl_mean > THRESHOLD, f"SRL-4 mean return {srl_mean:.0f} <= {THRESHOLD} (random policy: {random_mean:.0f})"


#: Small networks: the point-mass task needs no more, and they keep the test cheap
SMALL_NETS = dict(net_arch=[32, 32], gru_hidden_size=32)


def small_srl4(policy, **kwargs):
    """SRL-4 of ``policy`` on small networks, without a termination model: the point mass never terminates, so one
    would add cost and test nothing the unit tests do not."""
    return lambda env: SRL(
        policy,
        env,
        seq_len=4,
        policy_kwargs=SMALL_NETS,
        dynamics_net_arch=(32, 32),
        termination_model=False,
        learning_starts=300,
        seed=0,
        **kwargs,
    )


@pytest.mark.parametrize(
    "name, make, steps",
    [
        pytest.param(
            "SRL-4 bf16",
            small_srl4("MlpSequencePolicy", precision="bf16"),
            2000,
            marks=pytest.mark.skipif(not bf16_supported(th.device("cpu")), reason="no native bf16 here"),
        ),
        ("latent SRL-4", small_srl4("LatentMlpSequencePolicy"), 2000),
        (
            "TempoRL",
            lambda env: TempoRL(
                "MlpPolicy", env, max_skip=6, policy_kwargs=dict(net_arch=[32, 32]), learning_starts=300, seed=0
            ),
            1500,
        ),
        ("GPM", lambda env: GPM("MlpPolicy", env, policy_kwargs=SMALL_NETS, learning_starts=300, seed=0), 1500),
    ],
    ids=["SRL-4 bf16", "latent SRL-4", "TempoRL", "GPM"],
)
@pytest.mark.slow
def test_each_system_learns_the_point_mass(name, make, steps):
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        model = make(make_vec_env(PointMassEnv, seed=0)).learn(steps)
        eval_env = make_vec_env(PointMassEnv, seed=100)
        mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=20)
        idle_mean, _ = evaluate_policy(IdlePolicy(eval_env.action_space), eval_env, n_eval_episodes=20)
    finally:
        th.set_num_threads(threads)
    print(f"{name} {mean:.1f}, doing nothing {idle_mean:.1f}")
    assert idle_mean < -20
    assert mean > POINT_MASS_THRESHOLD, f"{name} mean return {mean:.1f} <= {POINT_MASS_THRESHOLD} (idle: {idle_mean:.1f})"
