"""
GPM, the Generative Planning Method (Zhang et al., "Generative Planning for Temporally Coordinated Exploration in
Reinforcement Learning", ICLR 2022), on SB3's SAC.
"""

import io
import pathlib
from typing import Any, ClassVar, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecNormalize
from torch.nn import functional as F

from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.buffers import EpisodeReplayBuffer, WindowSamples
from sb3_srl.common.open_loop import OpenLoopSAC
from sb3_srl.common.utils import (
    check_action_space,
    check_observation_space,
    check_positive_int,
    make_env_or_explain,
)
from sb3_srl.fas.evaluation import own_rate_evaluation
from sb3_srl.gpm.policies import GPMPolicy

#: GPM's rate of the running mean of the steps executed before a switch (the authors' ``averager_update_rate``)
COMMITMENT_AVERAGING_RATE = 1e-3


class GPM(OpenLoopSAC):
    """
    GPM (Zhang et al., ICLR 2022, https://arxiv.org/abs/2201.09765) on SB3's SAC. From one state a recurrent
    generator produces a plan of ``plan_length`` (L) actions; a twin prefix critic scores every prefix of a plan,
    Q(s, a_0..a_k). While acting the agent keeps its current plan, shifted by one each step, and at every step
    compares the fresh plan's value with the old plan's remaining value at the same prefix head (m = steps left -
    1): delta = min_i Q_i(s, new_{0..m}) - min_i Q_i(s, old_{0..m}). It switches to the fresh plan with probability
    sigmoid(delta - epsilon) in training (the authors' ``stochastic_replan``, a categorical over the logits
    [epsilon, delta]) and when delta > epsilon at deterministic evaluation, and always when the old plan has run
    out or an episode starts. epsilon = softplus(e) is learned so that the running mean of the steps executed
    before a switch meets ``target_commitment``: the loss epsilon * (mean - target), on its own Adam.

    Training, one gradient step per primitive step as SAC: the critic takes windows of L consecutive replay
    transitions (the actions actually executed) and trains the head n - 1 on the n-step target
    y = sum_{k<n} gamma^k r_{t+k} + gamma^n (1 - terminated) [min_i Q_target,i(s_{t+n}, tau')[L - 1] - alpha log
    pi(tau' | s_{t+n})], tau' a fresh plan, with n = 1 for half the batch and n ~ U{1..L} for the other half (the
    authors' draw), clipped where the episode ended (terminations and time-limit truncations told apart: a
    truncation bootstraps). The generator ascends sum_k min_i Q_i(s, tau_{0..k}) - alpha log pi(tau | s); the
    entropy coefficient is SAC's, its target entropy per action (the plan's log-probability averaged over its
    actions against SAC's ``target_entropy``). ``num_timesteps``, budgets, callbacks and Monitor count primitive
    steps. :meth:`predict_sequence` rolls the generator out any number of actions (FAS, the SRL paper's protocol
    for GPM: "the action sequences for SRL and GPM are generated using the recurrent actor").

    The defaults are the authors' Pendulum configuration (``gpm_pendulum.gin``): 100-unit networks (the policy's),
    learning rate 5e-4, batch 64, tau 0.005, two critics. Where this differs from their code
    (Haichao-Zhang/generative-planning, on ALF): the generator is SRL's GRU actor, an encoder to a GRU emitting
    one squashed Gaussian per action, where theirs is a recurrent Gaussian projection of K anchor actions
    interpolated to L (the identity for K = L, their Pendulum setting); the critic's LSTM takes the state's
    encoding as its initial hidden state, a reading of their autoregressive Q-network, whose class is not in their
    snapshot; SAC's target entropy -dim(A) per action instead of ALF's default; the generator's gradient is taken
    through the critic directly, equal to their dQ/da surrogate; the commitment's running mean skips the switches
    at an episode start (their reset state counts a full plan there); SB3's replay buffer (1M) instead of their 10k
    ring, which for their 10k-step Pendulum run held the whole history as SB3's does for the budgets here.
    Observations are Box, flattened as SAC's ``MlpPolicy`` does (images included); Dict spaces are refused.

    :param policy: The policy model to use (``"MlpPolicy"``: :class:`~sb3_srl.gpm.policies.GPMPolicy`)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param plan_length: L, the actions in a plan (the SRL paper's comparison and the authors' Pendulum: 3)
    :param target_commitment: The mean number of a plan's actions to execute before switching, which epsilon is
        learned to meet, in 1..L (the authors' 1.5 for L = 3)
    :param epsilon_learning_rate: The learning rate of epsilon's Adam (the authors' 1e-3)
    :param learning_rate: SAC's learning rate, schedule or constant (the authors' 5e-4)
    :param batch_size: Minibatch size of each gradient step, in windows (the authors' 64)
    :param kwargs: SB3 SAC's other arguments (``replay_buffer_class`` must be an
        :class:`~sb3_srl.common.buffers.EpisodeReplayBuffer`, the default)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": GPMPolicy}  # type: ignore[assignment]
    policy_base = GPMPolicy
    observation_note = "It takes Box observations: flatten Dict observations with gymnasium.wrappers.FlattenObservation."
    policy: GPMPolicy  # type: ignore[assignment]
    replay_buffer: EpisodeReplayBuffer  # type: ignore[assignment]

    def __init__(
        self,
        policy: str | type[GPMPolicy],
        env: Any,
        plan_length: int = 3,
        target_commitment: float = 1.5,
        epsilon_learning_rate: float = 1e-3,
        learning_rate: float | Schedule = 5e-4,
        batch_size: int = 64,
        **kwargs: Any,
    ):
        self.plan_length = check_positive_int("plan_length", plan_length, "the actions in a plan")
        if self.plan_length > 1024:
            raise ValueError(f"`plan_length` must be at most 1024, got {plan_length}.")
        if not (
            isinstance(target_commitment, (int, float))
            and not isinstance(target_commitment, bool)
            and 1.0 <= target_commitment <= self.plan_length
        ):
            raise ValueError(
                f"`target_commitment` must be a number of steps in [1, plan_length={self.plan_length}] (the mean number "
                f"of a plan's actions executed before switching), got {target_commitment!r}."
            )
        if not (isinstance(epsilon_learning_rate, (int, float)) and epsilon_learning_rate > 0):
            raise ValueError(f"`epsilon_learning_rate` must be a positive number, got {epsilon_learning_rate!r}.")
        replay_buffer_class = kwargs.setdefault("replay_buffer_class", EpisodeReplayBuffer)
        if not (isinstance(replay_buffer_class, type) and issubclass(replay_buffer_class, EpisodeReplayBuffer)):
            raise ValueError(
                f"GPM's critic learns from windows of consecutive transitions, which an EpisodeReplayBuffer draws; got "
                f"replay_buffer_class={replay_buffer_class!r}. Leave it unset (or pass a subclass of EpisodeReplayBuffer)."
            )
        self.target_commitment = float(target_commitment)
        self.epsilon_learning_rate = float(epsilon_learning_rate)
        self._episode_starts: np.ndarray | None = None
        # The bias-corrected running mean of the steps executed before a switch, as sum and weight (saved)
        self.commitment_sum, self.commitment_weight = 0.0, 0.0
        if env is not None:
            env = make_env_or_explain(env, "GPM", kwargs.get("verbose", 0))
            check_action_space("GPM", env.action_space)
            check_observation_space("GPM", env.observation_space, "its policy is an MLP, as SAC's MlpPolicy", images=True)
        # SAC's signature names its own policy class; SB3 builds whichever class the alias gives
        super().__init__(policy, env, learning_rate=learning_rate, batch_size=batch_size, **kwargs)  # type: ignore[arg-type]

    def _setup_model(self) -> None:
        super()._setup_model()
        # epsilon = softplus(switch_epsilon_param), initialised at 0 as the authors' init_epsilon
        self.switch_epsilon_param = th.zeros(1, device=self.device, requires_grad=True)
        self.epsilon_optimizer = th.optim.Adam([self.switch_epsilon_param], lr=self.epsilon_learning_rate)

    @property
    def switch_epsilon(self) -> float:
        """The current switching threshold epsilon."""
        return float(F.softplus(self.switch_epsilon_param.detach()).item())

    @property
    def mean_commitment(self) -> float:
        """The running mean of the steps executed before a switch while training (nan before the first)."""
        return self.commitment_sum / self.commitment_weight if self.commitment_weight > 0 else float("nan")

    # ------------------------------------------------------------------ acting

    def _commitment_capacity(self) -> int:
        return self.plan_length

    @th.no_grad()
    def step_plans(
        self, obs: np.ndarray, state: ActionQueue, deterministic: bool
    ) -> tuple[np.ndarray, ActionQueue, np.ndarray, np.ndarray]:
        """
        One primitive step of GPM's acting: per env, keep the current plan or switch to a fresh one, and take the
        plan's next action.

        :param obs: Observations, shape (n_envs, *obs_shape)
        :param state: The plans in progress (``remaining`` 0 where a plan has run out or an episode starts); not
            modified
        :param deterministic: The mean plan and the greedy switch (delta > epsilon) instead of a sampled plan and
            a switch drawn with probability sigmoid(delta - epsilon)
        :return: The scaled actions (n_envs, action_dim), the next state, which envs switched, and how many of the
            old plan's actions each had executed (L - steps left)
        """
        policy = self.policy
        policy.set_training_mode(False)
        obs_tensor, _ = policy.obs_to_tensor(obs)
        fresh = policy.generate(obs_tensor, self.plan_length, deterministic)[0]
        queue = ActionQueue(*(np.array(part) for part in state))
        remaining = queue.remaining
        switch = remaining <= 0
        if not switch.all():
            old = th.as_tensor(queue.pending(), device=self.device)
            head = th.as_tensor(np.maximum(remaining - 1, 0), device=self.device).unsqueeze(1)
            q_new = th.min(th.stack(self.critic(obs_tensor, fresh), dim=0), dim=0).values.gather(1, head).squeeze(1)
            q_old = th.min(th.stack(self.critic(obs_tensor, old), dim=0), dim=0).values.gather(1, head).squeeze(1)
            delta = (q_new - q_old).cpu().numpy()
            epsilon = self.switch_epsilon
            if deterministic:
                decided = delta > epsilon
            else:
                # Clipped where the probability is 0 or 1 to float precision anyway, so that exp cannot overflow
                gain = np.clip(delta - epsilon, -60.0, 60.0)
                decided = np.random.random(len(delta)) < 1.0 / (1.0 + np.exp(-gain))
            switch |= decided
        executed = self.plan_length - remaining
        queue.push(switch, fresh[th.as_tensor(switch, device=self.device)].cpu().numpy())
        return queue.pop(), queue, switch, executed

    def _act(self, observations: np.ndarray, queue: ActionQueue, deterministic: bool) -> np.ndarray:
        """
        ``predict``'s step: GPM's replanning. (FAS evaluation uses :meth:`predict_sequence` instead: one plan per
        observation.)
        """
        scaled, new_queue, _, _ = self.step_plans(observations, queue, deterministic)
        for part, new_part in zip(queue, new_queue):
            part[...] = new_part
        return self.policy.unscale_action(scaled.reshape(len(observations), *self.action_space.shape))  # type: ignore[misc]

    def _sequence(
        self, observation: np.ndarray, n_actions: int, deterministic: bool, prev_action: np.ndarray | None
    ) -> np.ndarray:
        """The generator's plan of ``n_actions`` from one observation (past L too); ``prev_action`` is ignored."""
        return self.policy.predict_sequence(observation, n_actions, deterministic)

    def _sample_action(
        self, learning_starts: int, action_noise: ActionNoise | None = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_timesteps < learning_starts and not (self.use_sde and self.use_sde_at_warmup):
            # SB3's uniform warm-up; the first plan is drawn at learning_starts
            return super()._sample_action(learning_starts, action_noise, n_envs)
        assert self._action_queue is not None and self._episode_starts is not None
        state = self._action_queue
        state.restart(self._episode_starts)
        scaled, self._action_queue, switched, executed = self.step_plans(self._last_obs, state, deterministic=False)  # type: ignore[arg-type]
        counted = switched & ~self._episode_starts
        if counted.any():
            rate = COMMITMENT_AVERAGING_RATE
            self.commitment_sum = (1 - rate) * self.commitment_sum + rate * float(executed[counted].mean())
            self.commitment_weight = (1 - rate) * self.commitment_weight + rate
        self._episode_starts = np.zeros(n_envs, dtype=bool)
        if action_noise is not None:
            scaled = np.clip(scaled + action_noise(), -1, 1)
        buffer_action = scaled.reshape(n_envs, *self.action_space.shape).astype(np.float32)  # type: ignore[misc]
        return self.policy.unscale_action(buffer_action), buffer_action

    def _transition_stored(self, buffer_action: np.ndarray, dones: np.ndarray) -> None:
        if self._episode_starts is not None:
            # An episode that ended cuts its plan: the next step starts with a fresh one
            self._episode_starts |= np.asarray(dones, dtype=bool)

    def _start_episodes(self) -> None:
        # No plan is in progress, and no window may join the old and the new episodes
        super()._start_episodes()
        self._episode_starts = np.ones(self.n_envs, dtype=bool)
        self.replay_buffer.start_episodes()

    # ------------------------------------------------------------------ training

    def draw_horizons(self, windows: WindowSamples) -> th.Tensor:
        """
        :param windows: L-step replay windows
        :return: n per window: 1 for the first half, uniform in 1..L for the second, clipped at the episode's end
        """
        batch = windows.mask.shape[0]
        drawn = th.randint(1, self.plan_length + 1, (batch,), device=windows.mask.device)
        drawn[: batch // 2] = 1
        in_episode = windows.mask[:, 1:].cumprod(dim=1).sum(dim=1).long()
        return th.minimum(drawn, in_episode)

    def critic_target_values(self, windows: WindowSamples, horizons: th.Tensor, ent_coef: th.Tensor) -> th.Tensor:
        """
        :param windows: L-step replay windows
        :param horizons: n per window, 1..L, inside the window's episode
        :param ent_coef: alpha
        :return: y = sum_{k<n} gamma^k r_{t+k} + gamma^n (1 - terminated_{t+n-1}) [min_i Q_target,i(s_{t+n},
            tau')[L - 1] - alpha log pi(tau')], tau' ~ pi(s_{t+n}), shape (batch,)
        """
        batch = horizons.shape[0]
        rows = th.arange(batch, device=horizons.device)
        steps = th.arange(self.plan_length, device=horizons.device)
        discounts = self.gamma ** steps.float()
        inside = (steps.unsqueeze(0) < horizons.unsqueeze(1)).float()
        returns = (windows.rewards * discounts * inside).sum(dim=1)
        next_obs = windows.observations[rows, horizons]
        with th.no_grad():
            next_plans, next_log_prob = self.policy.generate(next_obs, self.plan_length, with_log_prob=True)
            next_q = th.min(th.stack(self.critic_target(next_obs, next_plans), dim=0), dim=0).values[:, -1]
            value = next_q - ent_coef * next_log_prob.sum(dim=1)  # type: ignore[union-attr]
        terminated = windows.terminated[rows, horizons - 1]
        return returns + (1.0 - terminated) * self.gamma ** horizons.float() * value

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)
        ent_coef_losses, ent_coefs, actor_losses, critic_losses = [], [], [], []
        for gradient_step in range(gradient_steps):
            windows = self.replay_buffer.sample_windows(batch_size, self.plan_length, env=self._vec_normalize_env)
            observations = windows.observations[:, 0]
            plans, log_prob = self.policy.generate(observations, self.plan_length, with_log_prob=True)
            assert log_prob is not None
            # Per action: the plan's log-probability averaged over its actions, against SAC's target entropy
            log_prob_per_action = log_prob.mean(dim=1, keepdim=True)
            if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
                assert isinstance(self.target_entropy, float)
                ent_coef_loss = -(self.log_ent_coef * (log_prob_per_action + self.target_entropy).detach()).mean()
                ent_coef_losses.append(ent_coef_loss.item())
                self.ent_coef_optimizer.zero_grad()
                ent_coef_loss.backward()
                self.ent_coef_optimizer.step()
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef.item())

            horizons = self.draw_horizons(windows)
            target = self.critic_target_values(windows, horizons, ent_coef)
            head = (horizons - 1).unsqueeze(1)
            current = [q.gather(1, head).squeeze(1) for q in self.critic(observations, windows.actions)]
            critic_loss = 0.5 * sum(F.mse_loss(q, target) for q in current)
            assert isinstance(critic_loss, th.Tensor)
            critic_losses.append(critic_loss.item())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            q_plan = th.min(th.stack(self.critic(observations, plans), dim=0), dim=0).values
            actor_loss = (ent_coef * log_prob.sum(dim=1) - q_plan.sum(dim=1)).mean()
            actor_losses.append(actor_loss.item())
            self.actor.optimizer.zero_grad()
            actor_loss.backward()
            self.actor.optimizer.step()

            if self.commitment_weight > 0:
                epsilon_loss = F.softplus(self.switch_epsilon_param) * (self.mean_commitment - self.target_commitment)
                self.epsilon_optimizer.zero_grad()
                epsilon_loss.sum().backward()
                self.epsilon_optimizer.step()

            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", np.mean(ent_coefs))
        self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", np.mean(ent_coef_losses))
        self.logger.record("train/switch_epsilon", self.switch_epsilon)
        self.logger.record("train/mean_commitment", self.mean_commitment)

    # ------------------------------------------------------------------ save / load

    def _checked_replay_buffer(self, loaded: Any, path: str | pathlib.Path | io.BufferedIOBase) -> ReplayBuffer:
        """
        A replay buffer that records episode starts (an :class:`~sb3_srl.common.buffers.EpisodeReplayBuffer`, saved
        by GPM or SRL) of this model's spaces; any other is refused and the current buffer kept. The next transition
        starts an episode, so that no window joins the file's last transition to a new one.

        :param loaded: The replay buffer read from ``path``
        :param path: Where it was read from, for the messages
        :return: The buffer to train on
        """
        if not isinstance(loaded, EpisodeReplayBuffer):
            raise TypeError(
                f"{path} holds a {type(loaded).__name__}, not an EpisodeReplayBuffer: GPM's critic learns from windows "
                "of consecutive transitions of one episode, and other buffers do not record where episodes start. The "
                "current buffer is kept; collect new data with GPM (or load a buffer saved by a GPM or SRL model)."
            )
        return super()._checked_replay_buffer(loaded, path)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_episode_starts"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "epsilon_optimizer"], [*variables, "switch_epsilon_param"]


def evaluate_own_replanning(
    model: GPM, env: Any, n_eval_episodes: int = 10, vec_normalize: VecNormalize | str | None = None
) -> dict[str, float]:
    """
    GPM as it acts by itself: the deterministic plans with its replanning rule (greedy switch), one observation per
    primitive step. A model trained on a VecNormalize sees its observation statistics, frozen, and is scored on the
    env's own rewards, as in :func:`~sb3_srl.fas.evaluate_fas`.

    :param model: A trained :class:`GPM`
    :param env: A VecEnv of one env, or a VecNormalize around one
    :param n_eval_episodes: Episodes
    :param vec_normalize: The VecNormalize (or its pickle's path) the model was trained with (default: ``env`` if it
        is one, else the model's env's)
    :return: ``mean_return``, ``std_return``, ``steps_per_plan`` (primitive steps per plan started, a plan cut by an
        episode's end counting the steps it ran) and ``plans_per_episode``
    """
    normalizer, env = own_rate_evaluation(model, GPM, "evaluate_own_replanning", env, n_eval_episodes, vec_normalize)
    returns: list[float] = []
    plans: list[int] = []
    lengths: list[int] = []
    obs = env.reset()
    state = model.empty_queue(1)
    episode_return, episode_plans, episode_length = 0.0, 0, 0
    while len(returns) < n_eval_episodes:
        seen = cast(np.ndarray, normalizer.normalize_obs(obs)) if normalizer is not None else obs
        scaled, state, switched, _ = model.step_plans(seen, state, deterministic=True)
        episode_plans += int(switched[0])
        action = model.policy.unscale_action(scaled.reshape(1, *model.action_space.shape))  # type: ignore[misc]
        obs, reward, done, _ = env.step(action)
        episode_return += float(reward[0])
        episode_length += 1
        if done[0]:
            returns.append(episode_return)
            plans.append(episode_plans)
            lengths.append(episode_length)
            state = model.empty_queue(1)
            episode_return, episode_plans, episode_length = 0.0, 0, 0
    return {
        "mean_return": float(np.mean(returns)),
        "std_return": float(np.std(returns)),
        "steps_per_plan": float(np.sum(lengths) / np.sum(plans)),
        "plans_per_episode": float(np.mean(plans)),
    }
