"""
TempoRL (Biedenkapp et al., "TempoRL: Learning When to Act", ICML 2021) on SB3's SAC: beside its action, the
agent learns how many primitive steps to hold it.
"""

import io
import pathlib
import warnings
from typing import Any, ClassVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.sac.policies import SACPolicy
from torch.nn import functional as F

from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.open_loop import OpenLoopSAC
from sb3_srl.common.utils import (
    check_action_space,
    check_finite_input,
    check_layer_sizes,
    check_observation_space,
    check_positive_int,
    make_env_or_explain,
)
from sb3_srl.fas.evaluation import own_rate_evaluation
from sb3_srl.temporl.buffers import SkipReplayBuffer, SkipSamples
from sb3_srl.temporl.policies import SkipNetwork

#: The attribute of the replay buffer that carries the skip buffer in a file written by TempoRL.save_replay_buffer
SKIP_BUFFER_ATTRIBUTE = "temporl_skip_buffer"


class TempoRL(OpenLoopSAC):
    """
    TempoRL (Biedenkapp et al., ICML 2021, https://arxiv.org/abs/2106.05262) on SB3's SAC: at each decision the agent
    picks its action a ~ pi(s) and a repeat length j = argmax_j Q_skip(s, a) (epsilon-greedy in training, uniform
    before ``learning_starts``), and the action is held for j primitive steps. SAC itself is unchanged: it trains on
    every primitive transition, one update per primitive step; ``num_timesteps``, budgets, callbacks and Monitor
    count primitive steps.

    The skip network Q_skip(s, a) has one output per length 1..``max_skip`` and learns from a second buffer that
    receives, after each primitive step of a repetition, every sub-segment ending there (n (n + 1) / 2 entries for a
    repeat of n), with the target y = R_{0..j} + (1 - terminated) gamma^j V(s'), V(s') = min Q_target(s', a') -
    alpha log pi(a'|s'), a' ~ pi(s'): SAC's soft value where the authors' DDPG has Q_target(s', mu_target(s')). One
    skip update per SAC update, on its own Adam.

    Where this differs from the authors' code (automl/TempoRL, ``DDPG/TempoRL.py``): the base agent is SAC, not
    DDPG, so exploration of the action is SAC's sampling instead of Gaussian noise, and the skip target uses SAC's
    soft value; time-limit truncations are told apart from terminations (their code stores a timeout as terminal),
    so a truncated repetition bootstraps; the skip network has SAC's critic size and the training learning rate.
    Like theirs it has no target network of its own: its target comes from SAC's target critics. Observations are
    flat Box states (the authors' image variant shares a convolutional encoder, which this port does not have).

    :param policy: The policy model to use (``"MlpPolicy"``: SAC's)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param max_skip: The longest repeat, in primitive steps (the paper's table A.13: 6 on Pendulum, 10 on
        InvertedPendulum, 9 on Hopper)
    :param skip_exploration: Probability of a uniformly random repeat at a decision during training (the authors' 0.1)
    :param skip_net_arch: Hidden layers of the skip network (default: the critic's, 256-256)
    :param kwargs: SB3 SAC's arguments
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": SACPolicy}  # type: ignore[assignment]
    policy_base = SACPolicy
    observation_note = (
        "It takes flat Box observations only: flatten Dict observations with gymnasium.wrappers.FlattenObservation."
    )

    def __init__(
        self,
        policy: str | type[SACPolicy],
        env: Any,
        max_skip: int = 10,
        skip_exploration: float = 0.1,
        skip_net_arch: list[int] | None = None,
        **kwargs: Any,
    ):
        self.max_skip = check_positive_int("max_skip", max_skip, "the longest repeat, in primitive steps")
        if not (isinstance(skip_exploration, (int, float)) and 0.0 <= skip_exploration <= 1.0):
            raise ValueError(f"`skip_exploration` must be a probability in [0, 1], got {skip_exploration!r}.")
        self.skip_exploration = float(skip_exploration)
        self.skip_net_arch = check_layer_sizes("skip_net_arch", skip_net_arch) if skip_net_arch is not None else [256, 256]
        if env is not None:
            env = make_env_or_explain(env, "TempoRL", kwargs.get("verbose", 0))
            check_action_space("TempoRL", env.action_space)
            check_observation_space("TempoRL", env.observation_space, "its skip network is an MLP on the flat state")
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        self.skip_net = SkipNetwork(self.observation_space, self.action_space, self.max_skip, self.skip_net_arch).to(
            self.device
        )
        self.skip_optimizer = th.optim.Adam(self.skip_net.parameters(), lr=self.lr_schedule(1))
        self.skip_buffer = SkipReplayBuffer(self.buffer_size, self.observation_space, self.action_space, self.device)
        # Per env, the repetition in progress: its start observations and rewards so far
        self._segments: list[list[tuple[np.ndarray, float]]] = [[] for _ in range(self.n_envs)]

    # ------------------------------------------------------------------ acting

    @th.no_grad()
    def _choose_repeat(self, obs: np.ndarray, scaled_actions: np.ndarray) -> np.ndarray:
        """:return: argmax_j Q_skip(s, a) + 1 per row"""
        obs_tensor, _ = self.policy.obs_to_tensor(obs)
        actions = th.as_tensor(scaled_actions, device=self.device, dtype=th.float32)
        return self.skip_net(obs_tensor, actions).argmax(dim=1).cpu().numpy() + 1  # type: ignore[arg-type]

    def predict_skip(self, observation: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """
        :param observation: Observation(s)
        :param deterministic: SAC's mean action instead of a sample
        :return: The action (env units) and the greedy repeat length in primitive steps, per observation
        """
        check_finite_input("observation", observation)
        actions, _ = self.policy.predict(observation, deterministic=deterministic)
        batch_actions = actions.reshape(-1, *self.action_space.shape)  # type: ignore[misc]
        obs = np.asarray(observation).reshape(len(batch_actions), -1)
        repeats = self._choose_repeat(obs, self.policy.scale_action(batch_actions))
        return actions, repeats if np.asarray(observation).ndim > 1 else repeats[0]

    def _commitment_capacity(self) -> int:
        return self.max_skip

    def _act(self, observations: np.ndarray, queue: ActionQueue, deterministic: bool) -> np.ndarray:
        """
        ``predict``'s step: a new action and its repeat length where the last one has been held for its length (or
        an episode starts). (FAS evaluation uses :meth:`predict_sequence` instead: the action chosen at each
        observation, held for the forced ASL.)
        """
        due = queue.due()
        if len(due) > 0:
            new_actions, repeats = self.predict_skip(observations[due], deterministic)
            flat = new_actions.reshape(len(due), -1)
            for i, action, repeat in zip(due, flat, repeats):
                queue.hold(i, action, int(repeat))
        return queue.pop()

    def _sequence(
        self, observation: np.ndarray, n_actions: int, deterministic: bool, prev_action: np.ndarray | None
    ) -> np.ndarray:
        """
        The action chosen at the observation, held for ``n_actions`` steps whatever repeat length the skip network
        would pick, so that FAS forces the interval. (The paper gives TempoRL no FAS, since it picks its own
        durations; this puts it in the FAS tables, named as such.) ``prev_action`` is ignored.
        """
        actions, _ = self.policy.predict(observation, deterministic=deterministic)
        action_shape = self.action_space.shape
        assert action_shape is not None
        batch = actions.reshape(-1, *action_shape)
        held = np.repeat(batch[:, None], n_actions, axis=1)
        return held if actions.ndim > len(action_shape) else held[0]

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        assert self._action_queue is not None
        due = self._action_queue.due()
        if len(due) > 0:
            _, scaled = super()._sample_action(learning_starts, action_noise, n_envs)
            scaled = scaled.reshape(n_envs, -1)
            if self.num_timesteps < learning_starts:
                repeats = np.random.randint(1, self.max_skip + 1, size=n_envs)
            else:
                repeats = self._choose_repeat(self._last_obs, scaled)  # type: ignore[arg-type]
                explore = np.random.random(n_envs) < self.skip_exploration
                repeats[explore] = np.random.randint(1, self.max_skip + 1, size=int(explore.sum()))
            for i in due:
                self._action_queue.hold(i, scaled[i], int(repeats[i]))
                self._segments[i] = []
        buffer_actions = self._action_queue.pop().reshape(n_envs, *self.action_space.shape)  # type: ignore[misc]
        return self.policy.unscale_action(buffer_actions), buffer_actions

    def _store_transition(
        self,
        replay_buffer: ReplayBuffer,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        # The skip buffer takes the unnormalized observations and rewards, as SB3's buffer does
        if self._vec_normalize_env is not None:
            last_obs, next_obs = self._last_original_obs, self._vec_normalize_env.get_original_obs()
            rewards = self._vec_normalize_env.get_original_reward()
        else:
            last_obs, next_obs, rewards = self._last_obs, new_obs, reward
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        assert self._action_queue is not None
        for i in range(len(dones)):
            segment = self._segments[i]
            segment.append((np.array(last_obs[i]), float(rewards[i])))  # type: ignore[index]
            real_next = infos[i]["terminal_observation"] if dones[i] and "terminal_observation" in infos[i] else next_obs[i]  # type: ignore[index]
            if self._vec_normalize_env is not None and dones[i] and "terminal_observation" in infos[i]:
                real_next = self._vec_normalize_env.unnormalize_obs(real_next)
            terminated = bool(dones[i]) and not infos[i].get("TimeLimit.truncated", False)
            # Every sub-segment of the repetition that ends at this step, with its discounted reward
            discounted = 0.0
            for k in range(len(segment) - 1, -1, -1):
                discounted = segment[k][1] + self.gamma * discounted
                self.skip_buffer.add(segment[k][0], buffer_action[i], len(segment) - k, real_next, discounted, terminated)
            if dones[i]:
                # The episode ended inside the repetition: the next step starts a new decision
                self._action_queue.restart([i])
                self._segments[i] = []

    def _start_episodes(self) -> None:
        super()._start_episodes()
        self._segments = [[] for _ in range(self.n_envs)]

    # ------------------------------------------------------------------ training

    def skip_loss(self, samples: SkipSamples) -> th.Tensor:
        """
        :param samples: A minibatch of the skip buffer
        :return: MSE of Q_skip(s, a)[j - 1] against R + (1 - terminated) gamma^j (min Q_target(s', a') - alpha log pi(a'|s'))
        """
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(samples.next_observations)
            next_q = th.min(th.cat(self.critic_target(samples.next_observations, next_actions), dim=1), dim=1).values
            ent_coef = th.exp(self.log_ent_coef.detach()) if self.log_ent_coef is not None else self.ent_coef_tensor
            value = next_q - ent_coef.flatten() * next_log_prob.flatten()
            discount = self.gamma ** samples.lengths.float()
            target = samples.rewards + (1.0 - samples.terminated) * discount * value
        q_skip = self.skip_net(samples.observations, samples.actions).gather(1, (samples.lengths - 1).unsqueeze(1)).squeeze(1)
        return F.mse_loss(q_skip, target)

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        super().train(gradient_steps, batch_size)
        losses = []
        for _ in range(gradient_steps):
            loss = self.skip_loss(self.skip_buffer.sample(batch_size, self._vec_normalize_env))
            self.skip_optimizer.zero_grad()
            loss.backward()
            self.skip_optimizer.step()
            losses.append(loss.item())
        self.logger.record("train/skip_loss", float(np.mean(losses)))

    # ------------------------------------------------------------------ save / load

    def save_replay_buffer(self, path: str | pathlib.Path | io.BufferedIOBase) -> None:
        """
        Save the replay buffer and, with it in the same file, the skip buffer: a run continued from them (the RL Zoo's
        ``--save-replay-buffer``, a checkpoint) trains the skip network on all its data, not on new repetitions only.

        :param path: Where to pickle them
        """
        # SB3 pickles the replay buffer object whole, so the skip buffer rides on it (and its spaces are the buffer's);
        # SAC can still load the file
        setattr(self.replay_buffer, SKIP_BUFFER_ATTRIBUTE, self.skip_buffer)
        try:
            super().save_replay_buffer(path)
        finally:
            delattr(self.replay_buffer, SKIP_BUFFER_ATTRIBUTE)

    def _checked_replay_buffer(self, loaded: Any, path: str | pathlib.Path | io.BufferedIOBase) -> ReplayBuffer:
        """
        The replay buffer and the skip buffer saved with it by :meth:`save_replay_buffer`. A buffer saved by SAC loads
        with a warning and an empty skip buffer: the skip network then learns from new repetitions only. A buffer of
        other spaces or another number of envs is refused and the current buffers kept.

        :param loaded: The replay buffer read from ``path``
        :param path: Where it was read from, for the messages
        :return: The buffer to train on
        """
        skip_buffer = loaded.__dict__.pop(SKIP_BUFFER_ATTRIBUTE, None)
        loaded = super()._checked_replay_buffer(loaded, path)
        if skip_buffer is None:
            warnings.warn(
                f"{path} holds no skip buffer (it was saved by another algorithm, such as SAC): the skip buffer starts "
                "empty, and the skip network learns from new repetitions only.",
                stacklevel=3,
            )
            skip_buffer = SkipReplayBuffer(self.buffer_size, self.observation_space, self.action_space, self.device)
        skip_buffer.device = self.device
        self.skip_buffer = skip_buffer
        return loaded

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "skip_buffer", "_segments"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "skip_net", "skip_optimizer"], variables


def evaluate_own_repeats(
    model: TempoRL, env: Any, n_eval_episodes: int = 10, vec_normalize: VecNormalize | str | None = None
) -> dict[str, float]:
    """
    What the paper's table A.13 reports for TempoRL: the deterministic policy with its own repeat lengths. A model
    trained on a VecNormalize sees its observation statistics, frozen, and is scored on the env's own rewards, as in
    :func:`~sb3_srl.fas.evaluate_fas`.

    :param model: A trained :class:`TempoRL`
    :param env: A VecEnv of one env, or a VecNormalize around one (its ``dt`` attribute, where it has one, gives the
        durations in ms)
    :param n_eval_episodes: Episodes
    :param vec_normalize: The VecNormalize (or its pickle's path) the model was trained with (default: ``env`` if it
        is one, else the model's env's)
    :return: ``mean_return``, ``std_return``, ``mean_repeat`` (primitive steps per decision), ``mean_repeat_ms``
        (nan without ``dt``) and ``decisions_per_episode``
    """
    normalizer, env = own_rate_evaluation(model, TempoRL, "evaluate_own_repeats", env, n_eval_episodes, vec_normalize)
    returns: list[float] = []
    decisions: list[int] = []
    repeats: list[int] = []
    obs = env.reset()
    episode_return, episode_decisions = 0.0, 0
    while len(returns) < n_eval_episodes:
        seen = cast(np.ndarray, normalizer.normalize_obs(obs)) if normalizer is not None else obs
        action, repeat = model.predict_skip(seen, deterministic=True)
        repeats.append(int(repeat[0]))
        episode_decisions += 1
        for _ in range(int(repeat[0])):
            obs, reward, done, _ = env.step(action)
            episode_return += float(reward[0])
            if done[0]:
                break
        if done[0]:
            returns.append(episode_return)
            decisions.append(episode_decisions)
            episode_return, episode_decisions = 0.0, 0
    dt = env.get_attr("dt")[0] if env.has_attr("dt") else float("nan")
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "mean_repeat": float(np.mean(repeats)),
        "mean_repeat_ms": float(np.mean(repeats) * dt * 1000),
        "decisions_per_episode": float(np.mean(decisions)),
    }
