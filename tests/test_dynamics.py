"""The dynamics model: its trainer, the model-learning callback next to SAC, the termination model, bad layers."""

import pathlib

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from sb3_srl import SRL, DynamicsModelLearner, DynamicsModelTrainer
from tests.conftest import SMALL
from tests.envs import CadenceEnv

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_user_callbacks_do_not_remove_the_model_learner():
    from stable_baselines3.common.callbacks import CheckpointCallback

    model = SRL("MlpSequencePolicy", "Pendulum-v1", learning_starts=10, batch_size=8, **SMALL)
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


def test_dynamics_learner_refuses_what_it_cannot_fit_before_training(monkeypatch):
    from stable_baselines3 import PPO

    with pytest.raises(ValueError, match="`batch_size` must be an integer >= 1 \\(or None for the algorithm's\\), got 0"):
        DynamicsModelLearner(batch_size=0)
    ppo = PPO("MlpPolicy", "Pendulum-v1", n_steps=16, batch_size=16, policy_kwargs=dict(net_arch=[8]))
    monkeypatch.setattr(PPO, "collect_rollouts", lambda *a, **k: pytest.fail("collected a rollout before the check"))
    with pytest.raises(TypeError, match=r"an off-policy algorithm's replay buffer .*PPO has none"):
        ppo.learn(16, callback=DynamicsModelLearner())
    # SB3's memory-efficient buffer overwrites the next observation of every transition that ends an episode
    tiny = dict(learning_starts=5, batch_size=8, buffer_size=100, policy_kwargs=dict(net_arch=[8]))
    efficient = SAC(
        "MlpPolicy",
        "Pendulum-v1",
        optimize_memory_usage=True,
        replay_buffer_kwargs=dict(handle_timeout_termination=False),
        **tiny,
    )
    monkeypatch.setattr(SAC, "collect_rollouts", lambda *a, **k: pytest.fail("collected a rollout before the check"))
    with pytest.raises(ValueError, match=r"optimize_memory_usage=True: .*reset observation.*Use the standard buffer"):
        efficient.learn(16, callback=DynamicsModelLearner())
    monkeypatch.undo()
    # one learner, one model's spaces: another env's model is refused, not fed to mismatched layers
    learner = DynamicsModelLearner(net_arch=[8])
    SAC("MlpPolicy", "Pendulum-v1", **tiny).learn(10, callback=learner)
    other = SAC("MlpPolicy", "MountainCarContinuous-v0", **tiny)
    with pytest.raises(ValueError, match=r"observations of shape \(3,\) .*this SAC has \(2,\) and \(1,\)\. Give each model"):
        other.learn(10, callback=learner)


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


@pytest.mark.parametrize("arch", [(0,), (16, -1), (8.5,), 256, "big"])
def test_non_positive_dynamics_layers_are_refused(arch):
    with pytest.raises(ValueError, match="hidden layer sizes must be integers >= 1"):
        SRL("MlpSequencePolicy", CadenceEnv(), dynamics_net_arch=arch)
