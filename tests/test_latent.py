"""Latent SRL (``"LatentMlpSequencePolicy"``): the consistency loss and its windows, what trains the encoder, save/load."""

import copy
import io

import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import DummyVecEnv
from torch.nn import functional as F

from sb3_srl import SRL, evaluate_fas
from sb3_srl.common.buffers import WindowSamples
from sb3_srl.srl.dynamics import DynamicsModel
from sb3_srl.srl.latent import LatentDynamicsTrainer, LatentEncoder, LatentSequencePolicy, consistency_loss
from tests.envs import CadenceEnv

LATENT = dict(
    policy_kwargs=dict(latent_dim=6, encoder_net_arch=[12], net_arch=dict(pi=[12], qf=[12]), gru_hidden_size=12),
    dynamics_net_arch=(12,),
)


def latent_model(env=None, **kwargs):
    env = env if env is not None else CadenceEnv()
    return SRL(
        "LatentMlpSequencePolicy",
        env,
        **{"seq_len": 3, "learning_starts": 20, "batch_size": 16, "seed": 0, **LATENT, **kwargs},
    )


def test_the_policy_is_the_encoder_and_sequence_actor_with_a_critic_on_latents():
    model = latent_model()
    policy = model.policy
    assert isinstance(policy, LatentSequencePolicy) and isinstance(policy.actor.features_extractor, LatentEncoder)
    assert policy.encoder is policy.actor.features_extractor is model.dynamics_trainer.encoder
    assert isinstance(model.dynamics_trainer, LatentDynamicsTrainer)
    # The critic, its target and the model take the 6-d latent, not the 3-d observation
    assert model.critic.q_networks[0][0].in_features == 6 + 2
    assert model.dynamics.net[0].in_features == 6 + 2 and model.dynamics.net[-1].out_features == 6
    # The termination model (the default) classifies latents too
    assert model.dynamics_trainer.termination is not None and model.dynamics_trainer.termination.net[0].in_features == 6
    # The encoder is trained by the consistency loss's optimizer only, never by the actor's
    encoder_params = {id(p) for p in policy.encoder.parameters()}
    actor_params = {id(p) for group in policy.actor.optimizer.param_groups for p in group["params"]}
    model_params = {id(p) for group in model.dynamics_trainer.optimizer.param_groups for p in group["params"]}
    assert not encoder_params & actor_params and encoder_params <= model_params
    with pytest.raises(ValueError, match="features extractor is its encoder"):
        SRL("LatentMlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(share_features_extractor=True))
    with pytest.raises(ValueError, match="`latent_dim` must be an integer >= 1"):
        SRL("LatentMlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(latent_dim=0))
    with pytest.raises(ValueError, match=r"policy_kwargs encoder_net_arch, latent_dim are latent SRL's: use SRL\("):
        SRL("MlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(latent_dim=8, encoder_net_arch=[16]))


def windows_by_hand(model, windows):
    """For every window: 1 where o_{t+h} is of o_t's env and episode, h steps later (CadenceEnv's [env, t, episode])."""
    obs = windows.observations.numpy()
    same_env = obs[:, :, 0] == obs[:, :1, 0]
    same_episode = obs[:, :, 2] == obs[:, :1, 2]
    later = obs[:, :, 1] == obs[:, :1, 1] + np.arange(obs.shape[1])
    return (same_env & same_episode & later).astype(np.float32)


@pytest.mark.parametrize("buffer_size", [1000, 23])
def test_windows_never_mix_episodes_envs_or_the_buffer_wrap(buffer_size):
    """Terminations and truncations (CadenceEnv alternates them), two envs, an env reset by a new learn(), a full buffer."""
    env = DummyVecEnv([lambda i=i: CadenceEnv(env_id=i) for i in range(2)])
    model = latent_model(env, learning_starts=1000, buffer_size=buffer_size)
    model.learn(30)
    model.learn(12)  # reset_num_timesteps: the envs are reset mid-episode, with no episode end recorded
    buffer = model.replay_buffer
    np.random.seed(0)
    windows = buffer.sample_windows(400, 5)
    assert windows.observations.shape == (400, 6, 3) and windows.actions.shape == (400, 5, 2)
    # Exactly the steps of o_t's episode: past an episode end, an env reset, or (23 rows: a full buffer) the newest row,
    # where the buffer holds older data, the mask is 0
    assert buffer.full == (buffer_size == 23)
    np.testing.assert_array_equal(windows.mask.numpy(), windows_by_hand(model, windows))
    assert windows.mask.numpy()[:, 0].all() and 0 < windows.mask.numpy()[:, 1:].mean() < 1
    # The stored actions are the ones executed: row by row, a_{t+h} is the action of the transition o_{t+h} -> o_{t+h+1}
    obs, actions = windows.observations.numpy(), windows.actions.numpy()
    for i in np.flatnonzero(windows.mask.numpy()[:, 2] == 1)[:20]:
        env_id, t, episode = obs[i, 1].astype(int)
        executed = next(a for e, tt, a in env.envs[env_id].log if e == episode and tt == t)
        np.testing.assert_allclose(model.policy.unscale_action(actions[i, 1]), executed, rtol=1e-5, atol=1e-5)
    # Rewards and terminations (not truncations) of the episode's transitions, zeros outside it
    valid = windows.mask.numpy()[:, 1:]
    rewards, terminated = windows.rewards.numpy(), windows.terminated.numpy()
    for i in range(100):
        for h in range(5):
            expected = (0.0, 0.0)
            if valid[i, h]:
                env_id, t, episode = obs[i, h].astype(int)
                executed = next(a for e, tt, a in env.envs[env_id].log if e == episode and tt == t)
                ends = t + 1 == CadenceEnv(env_id).episode_length(episode)
                expected = (-np.sum(np.square(executed)), float(ends and episode % 2 == 0))
            np.testing.assert_allclose([rewards[i, h], terminated[i, h]], expected, rtol=1e-5, atol=1e-5)
    assert terminated.sum() > 0 and (terminated <= valid).all()


def test_consistency_loss_matches_a_plain_loop():
    th.manual_seed(0)
    obs_space = CadenceEnv().observation_space
    encoder = LatentEncoder(obs_space, latent_dim=4, net_arch=[8])
    target = copy.deepcopy(encoder)
    with th.no_grad():
        for p in target.parameters():
            p.add_(0.1 * th.randn_like(p))
    model = DynamicsModel(spaces.Box(-np.inf, np.inf, shape=(4,)), CadenceEnv().action_space, (8,))
    observations, actions = th.randn(3, 4, 3), th.rand(3, 3, 2) * 2 - 1
    # row 0: the whole window; row 1: an episode end after o_{t+1}; row 2: the window's start is the newest row
    mask = th.tensor([[1.0, 1, 1, 1], [1, 1, 0, 0], [1, 0, 0, 0]])
    loss = consistency_loss(
        encoder, target, model, WindowSamples(observations, actions, th.zeros(3, 3), th.zeros(3, 3), mask), gamma=0.9
    )
    total = 0.0
    for i in range(3):
        latent = encoder(observations[i : i + 1, 0])
        for h in range(4):
            if h > 0:
                latent = model(latent, actions[i : i + 1, h - 1])
            if mask[i, h]:
                total = total - 0.9**h * F.cosine_similarity(latent, target(observations[i : i + 1, h]), dim=-1).sum()
    th.testing.assert_close(loss, total / 3)
    # the gradient reaches the encoder and the model, not the target
    loss.backward()
    assert all(p.grad is not None for p in [*encoder.parameters(), *model.parameters()])
    assert all(p.grad is None for p in target.parameters())


def test_a_model_step_trains_encoder_and_model_and_moves_their_targets_by_tau():
    model = latent_model(learning_starts=10)
    model.learn(40)
    trainer = model.dynamics_trainer
    encoder_before = copy.deepcopy(trainer.encoder)
    target_before = copy.deepcopy(trainer.encoder_target)
    termination_before = copy.deepcopy(trainer.termination)
    data = model.replay_buffer.sample(16)
    trainer.update(model.replay_buffer, data)
    moved = [not th.equal(a, b) for a, b in zip(encoder_before.parameters(), trainer.encoder.parameters())]
    assert all(moved)
    # and one termination step, on the latents of the minibatch's next observations
    assert not th.equal(termination_before.net[0].weight, trainer.termination.net[0].weight)
    expected = copy.deepcopy(target_before)
    polyak_update(trainer.encoder.parameters(), expected.parameters(), trainer.tau)
    for ours, theirs in zip(trainer.encoder_target.parameters(), expected.parameters()):
        th.testing.assert_close(ours, theirs)
    assert trainer.tau == model.dynamics_tau == 0.005


def test_the_critic_and_the_actor_give_the_encoder_no_gradient():
    model = latent_model(learning_starts=10)
    model.learn(40)
    data = model.replay_buffer.sample(16)
    ent_coef = th.exp(model.log_ent_coef.detach())
    encoder = model.policy.encoder
    encoder.zero_grad(set_to_none=True)
    model.critic_loss(data, ent_coef).backward()
    assert all(p.grad is None for p in encoder.parameters())
    loss, _ = model.actor_loss(data, ent_coef)
    loss.backward()
    assert all(p.grad is None for p in encoder.parameters())
    assert all(p.grad is not None for name, p in model.actor.named_parameters() if not name.startswith("features_extractor"))


def test_the_actor_rolls_out_in_latent_space():
    """The actor loss's states are the encoder's latent, then the target model's latents: as a plain loop computes it."""
    model = latent_model(learning_starts=10, termination_model=False)
    model.learn(40)
    data = model.replay_buffer.sample(8)
    ent_coef = th.exp(model.log_ent_coef.detach())
    th.manual_seed(1)
    loss, log_prob = model.actor_loss(data, ent_coef)
    th.manual_seed(1)
    with th.no_grad():
        latent = model.policy.encoder(data.observations)
    actions, ref_log_prob = model.actor.rollout_from_features(latent, data.prev_actions, 3, with_log_prob=True)
    states = [latent]
    with th.no_grad():
        for j in range(2):
            states.append(model.dynamics_trainer.dynamics_target(states[-1], actions[:, j]))
    q = [th.min(th.cat(model.critic(s, actions[:, j]), dim=1), dim=1).values for j, s in enumerate(states)]
    reference = sum((ent_coef * ref_log_prob[:, j] - q[j]).mean() for j in range(3))
    th.testing.assert_close(log_prob, ref_log_prob)
    th.testing.assert_close(loss, reference, rtol=1e-5, atol=1e-5)


def test_save_load_predict_and_fas(tmp_path):
    model = latent_model(learning_starts=10)
    model.learn(60)
    obs = np.array([[0.0, 1.0, 0.0], [1.0, 2.0, 3.0]], np.float32)
    model.save(tmp_path / "latent.zip")
    loaded = SRL.load(tmp_path / "latent.zip", env=CadenceEnv())
    assert isinstance(loaded.policy, LatentSequencePolicy) and loaded.policy.latent_dim == 6
    np.testing.assert_array_equal(loaded.predict_sequence(obs, n_actions=7), model.predict_sequence(obs, n_actions=7))
    for ours, theirs in zip(
        loaded.dynamics_trainer.encoder_target.parameters(), model.dynamics_trainer.encoder_target.parameters()
    ):
        assert th.equal(ours, theirs)
    assert loaded.dynamics_trainer.encoder is loaded.policy.encoder  # the loaded trainer trains the loaded encoder
    loaded.learn(20, reset_num_timesteps=False)  # and training goes on
    assert loaded.num_timesteps == 80
    action, state = model.predict(obs[0], deterministic=True)
    assert action.shape == (2,) and state.remaining.tolist() == [model.seq_len - 1]
    result = evaluate_fas(model, CadenceEnv(), asls=(1, 2, 4), n_eval_episodes=2, offset=100.0, max_reward=100.0)
    assert np.isfinite(result.fas)


def test_the_export_holds_the_encoder(tmp_path):
    pytest.importorskip("onnxruntime")
    from sb3_srl.export import OnnxSequenceActor, export_actor

    model = latent_model(learning_starts=10)
    model.learn(40)
    path = str(tmp_path / "latent.onnx")
    export_actor(model, path, n_actions=5)
    obs = np.random.default_rng(0).normal(size=(4, 3)).astype(np.float32)
    prev = model.predict_sequence(obs, n_actions=1)[:, 0]
    np.testing.assert_allclose(
        OnnxSequenceActor(path)(obs, prev), model.predict_sequence(obs, n_actions=5, prev_action=prev), rtol=1e-4, atol=1e-5
    )


def test_online_planning_plans_in_latent_space():
    from sb3_srl.baselines import OnlinePlanningPolicy

    model = latent_model(learning_starts=10)
    model.learn(40)
    obs = np.zeros((2, 3), np.float32)
    planned = OnlinePlanningPolicy(model).predict_sequence(obs, 4)
    assert planned.shape == (2, 4, 2)
    # its first action is the actor's own
    np.testing.assert_allclose(planned[:, 0], model.predict_sequence(obs, n_actions=1)[:, 0], rtol=1e-5, atol=1e-6)


def test_the_latent_policy_round_trips_through_a_buffer():
    model = latent_model()
    buffer = io.BytesIO()
    model.save(buffer)
    buffer.seek(0)
    loaded = SRL.load(buffer)
    assert loaded.policy.encoder_net_arch == (12,) and loaded.dynamics_trainer.horizon == 5


def test_latent_srl_trains_on_float64_observations():
    """MuJoCo's observations are float64: the windows the consistency loss takes keep the buffer's dtype."""
    model = latent_model(env="InvertedPendulum-v5", learning_starts=30)
    assert model.replay_buffer.observations.dtype == np.float64
    model.learn(60)
    assert model._n_updates > 0


@pytest.mark.parametrize("sizes", [256, "big", [16, 0], [16.5]])
def test_a_bad_encoder_net_arch_is_named_before_any_network_is_built(sizes):
    with pytest.raises(ValueError, match=r"`encoder_net_arch` must be a list of hidden layer sizes, integers >= 1"):
        SRL("LatentMlpSequencePolicy", CadenceEnv(), policy_kwargs=dict(encoder_net_arch=sizes))
