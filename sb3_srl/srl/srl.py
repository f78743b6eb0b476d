"""Sequence Reinforcement Learning (SRL): SAC with a GRU sequence actor trained through a learned model."""

import contextlib
import functools
from collections.abc import Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update
from torch.nn import functional as F

from sb3_srl.common.action_queue import ActionQueue
from sb3_srl.common.open_loop import OpenLoopSAC
from sb3_srl.common.precision import matmul_precision, resolve_precision
from sb3_srl.common.save_util import check_load_env
from sb3_srl.common.utils import (
    make_env_or_explain,
)
from sb3_srl.srl.buffers import SequenceReplayBuffer, SequenceReplayBufferSamples
from sb3_srl.srl.checks import (
    check_load,
    check_replay_buffer,
    check_sac_args,
    check_spaces,
    check_srl_args,
)
from sb3_srl.srl.dynamics import DynamicsModelTrainer, check_dynamics_args
from sb3_srl.srl.latent import LatentDynamicsTrainer, LatentSequencePolicy, check_policy_kwargs
from sb3_srl.srl.micro_batches import backward_in_parts
from sb3_srl.srl.policies import MlpSequencePolicy, SequenceActor, SequencePolicy

SelfSRL = TypeVar("SelfSRL", bound="SRL")


class SRL(OpenLoopSAC):
    """
    Sequence Reinforcement Learning (SRL), Patel & Siegelmann, ICLR 2025: https://arxiv.org/abs/2410.08979

    A GRU actor turns one observation into ``seq_len`` primitive actions, executed open loop. The twin
    critics are trained model-free on real primitive transitions, exactly as in SAC. A learned dynamics
    model (``dynamics_trainer``, a :class:`~sb3_srl.srl.dynamics.DynamicsModelTrainer`) fills in the states
    between the actions of a sequence, so the critic can score each of them when the actor is trained. After
    training the actor runs alone: no model calls at deployment. ``train()`` runs one gradient step as in
    SB3's SAC, in the reference's order: critic, model, actor and entropy coefficient (every ``policy_delay``
    steps), target networks.

    Every argument shared with SB3's ``SAC`` has SAC's meaning and default; ``num_timesteps``,
    ``learning_starts``, ``train_freq`` and ``gradient_steps`` count primitive env steps.

    :param policy: The policy model to use: ``"MlpSequencePolicy"`` (or ``"MlpPolicy"``, its alias)
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param learning_rate: learning rate for adam optimizer of actor, critics and entropy coefficient,
        it can be a function of the current progress remaining (from 1 to 0)
    :param buffer_size: size of the replay buffer
    :param learning_starts: how many steps of the model to collect transitions for before learning starts
    :param batch_size: Minibatch size for each gradient update
    :param tau: the soft update coefficient of the target critics ("Polyak update", between 0 and 1)
    :param gamma: the discount factor (per primitive step)
    :param train_freq: Update the model every ``train_freq`` steps. Alternatively pass a tuple of frequency and unit
        like ``(5, "step")`` or ``(2, "episode")``.
    :param gradient_steps: How many gradient steps to do after each rollout (see ``train_freq``);
        ``-1`` means as many gradient steps as steps done in the environment during the rollout.
    :param action_noise: the action noise type (None by default), added to every primitive action
    :param replay_buffer_class: Replay buffer class to use: :class:`~sb3_srl.srl.buffers.SequenceReplayBuffer`
        (the default) or a subclass of it, since the actor needs the previous actions.
    :param replay_buffer_kwargs: Keyword arguments to pass to the replay buffer on creation.
    :param optimize_memory_usage: Only False is supported: SB3's memory-efficient buffer overwrites the next
        observation of every transition that ends an episode, which the dynamics and termination models learn from
    :param n_steps: Only 1 is supported (the critic is trained on single primitive transitions)
    :param ent_coef: Entropy regularization coefficient; ``'auto'`` to learn it (``'auto_0.1'`` for 0.1 as initial value)
    :param target_update_interval: update the target critics every ``target_update_interval`` gradient steps.
    :param target_entropy: target entropy per primitive action when learning ``ent_coef`` (``'auto'``: -action_dim)
    :param use_sde: not supported by SRL (must be False)
    :param sde_sample_freq: unused (gSDE is not supported)
    :param use_sde_at_warmup: unused (gSDE is not supported)
    :param stats_window_size: Window size for the rollout logging, specifying the number of episodes to average
        the reported success rate, mean episode length, and mean reward over
    :param tensorboard_log: the log location for tensorboard (if None, no logging)
    :param policy_kwargs: additional arguments to be passed to the policy on creation
        (``net_arch``, ``gru_hidden_size``, ``activation_fn``, ...), see :class:`~sb3_srl.srl.policies.SequencePolicy`
    :param verbose: Verbosity level: 0 for no output, 1 for info messages, 2 for debug messages
    :param seed: Seed for the pseudo random generators
    :param device: Device (cpu, cuda, ...) on which the code should be run; ``"auto"`` picks the GPU if there is one.
    :param seq_len: J, the number of primitive actions the actor produces per decision (at most ``MAX_SEQ_LEN``)
    :param policy_delay: the actor and the entropy coefficient are updated every ``policy_delay`` gradient steps,
        counted on the global update counter (update 0 included)
    :param dynamics_net_arch: hidden layers of the dynamics model
    :param dynamics_learning_rate: learning rate of the dynamics model
    :param dynamics_tau: soft update coefficient of the target dynamics model (used in the actor's rollout)
    :param actor_micro_batch_size: the actor update runs its minibatch in micro-batches of this many rows and
        sums their gradients: the same gradient as one pass, with less memory, for large batches or long
        sequences on a small GPU; ``None``: one pass
    :param backprop_through_model: differentiate the actor loss through the target model's states as well
        (s~_{j+1} = model(s~_j, a_j) keeps its graph; the model's weights stay fixed), so that each action is
        also scored by how the states it leads to are valued later in the sequence. ``False``: the paper's
        loss, whose model states carry no gradient
    :param termination_model: learn P(terminated | s') beside the dynamics model (a classifier fitted to the replay
        buffer's terminations; time-limit truncations do not count) and weight step j of the actor loss by the
        predicted probability that the episode is still running at s~_j, so that states past a predicted
        termination, which neither the model nor the critic has seen, stop steering the actor. Where nothing
        terminates the classifier predicts no termination and the loss is the paper's. ``False``: the paper's loss
        (terminations inside the rollout ignored)
    :param precision: ``"fp32"``, or ``"bf16"``: the matrix products of training (critic and model updates, the
        model rollout, the actor update's critic evaluations, the GRU's hidden-side products) in bfloat16, with
        fp32 weights, optimizer states, losses, log-probs, targets and entropy coefficient; acting stays fp32.
        Where the device has no native bf16 (CPU without AVX512-BF16/AMX, GPU before Ampere) it warns and trains
        in fp32
    :param _init_setup_model: Whether or not to build the network at the creation of the instance
    """

    # "MlpPolicy" as in sb3-contrib, whose algorithms name their own policies so: SRL is a drop-in for SAC
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {  # type: ignore[assignment]
        "MlpSequencePolicy": MlpSequencePolicy,
        "MlpPolicy": MlpSequencePolicy,
        "LatentMlpSequencePolicy": LatentSequencePolicy,
    }
    policy_base = SequencePolicy
    default_policy = "MlpSequencePolicy"
    observation_note = (
        "It takes flat Box observations only: flatten Dict observations with gymnasium.wrappers.FlattenObservation "
        "and use 'MlpSequencePolicy'; image observations are not supported."
    )
    policy: SequencePolicy  # type: ignore[assignment]
    actor: SequenceActor  # type: ignore[assignment]
    replay_buffer: SequenceReplayBuffer  # type: ignore[assignment]
    dynamics_trainer: DynamicsModelTrainer

    def __init__(
        self,
        policy: str | type[SequencePolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 3e-4,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        ent_coef: str | float = "auto",
        target_update_interval: int = 1,
        target_entropy: str | float = "auto",
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        use_sde_at_warmup: bool = False,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        seq_len: int = 4,
        policy_delay: int = 4,
        dynamics_net_arch: Sequence[int] = (400, 300),
        dynamics_learning_rate: float = 3e-4,
        dynamics_tau: float = 0.005,
        actor_micro_batch_size: int | None = None,
        backprop_through_model: bool = False,
        termination_model: bool = True,
        precision: str = "fp32",
        _init_setup_model: bool = True,
    ):
        # Checked before the env is built, so that bad settings fail at once
        check_srl_args(
            seq_len=seq_len,
            policy_delay=policy_delay,
            batch_size=batch_size,
            actor_micro_batch_size=actor_micro_batch_size,
            backprop_through_model=backprop_through_model,
            termination_model=termination_model,
            precision=precision,
        )
        # A copy: SB3 writes into the policy's keyword arguments, which must not reach a dict the caller shares
        policy_kwargs = dict(policy_kwargs or {})
        check_sac_args(use_sde, n_steps, replay_buffer_class, optimize_memory_usage)
        if env is not None:
            # SB3's base class would only assert on the action space: check every space here, with the fix
            env = make_env_or_explain(env, "SRL", verbose)
            check_spaces(env.observation_space, env.action_space)
        self.seq_len = int(seq_len)
        self.policy_delay = int(policy_delay)
        self.dynamics_net_arch = check_dynamics_args(dynamics_net_arch, dynamics_learning_rate, dynamics_tau)
        self.dynamics_learning_rate = dynamics_learning_rate
        self.dynamics_tau = dynamics_tau
        self.actor_micro_batch_size = None if actor_micro_batch_size is None else int(actor_micro_batch_size)
        self.backprop_through_model = bool(backprop_through_model)
        self.termination_model = bool(termination_model)
        self.precision = precision

        super().__init__(
            policy,  # type: ignore[arg-type]
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class or SequenceReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            ent_coef=ent_coef,
            target_update_interval=target_update_interval,
            target_entropy=target_entropy,
            use_sde=False,
            sde_sample_freq=sde_sample_freq,
            use_sde_at_warmup=use_sde_at_warmup,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        check_policy_kwargs(self.policy_class, self.policy_kwargs)
        # OffPolicyAlgorithm adds SAC's gSDE flag, which the sequence policy does not take
        self.policy_kwargs.pop("use_sde", None)
        super()._setup_model()
        # Saved by the versions that had C++ training kernels (SB3's load sets the saved attributes first)
        self.__dict__.pop("training_kernels", None)
        self.precision = resolve_precision(self.precision, self.device)
        model_args = (
            self.dynamics_net_arch,
            self.dynamics_learning_rate,
            self.dynamics_tau,
            self.device,
            self.termination_model,
            self.precision,
        )
        if isinstance(self.policy, LatentSequencePolicy):
            # Latent SRL: the model predicts the encoder's latents, and trains the encoder
            encoder = self.policy.encoder
            self.dynamics_trainer = LatentDynamicsTrainer(encoder, self.action_space, *model_args, gamma=self.gamma)  # type: ignore[arg-type]
        else:
            self.dynamics_trainer = DynamicsModelTrainer(self.observation_space, self.action_space, *model_args)  # type: ignore[arg-type]

    @property
    def dynamics(self) -> th.nn.Module:
        """The learned dynamics model (the online one; ``dynamics_trainer.dynamics_target`` is its EMA)."""
        return self.dynamics_trainer.dynamics

    # ------------------------------------------------------------------ training

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        # Switch to train mode (this affects batch norm / dropout)
        self.policy.set_training_mode(True)
        # Update optimizers learning rate
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        ent_coef_losses, ent_coefs, actor_losses, critic_losses, dynamics_losses = [], [], [], [], []
        for gradient_step in range(gradient_steps):
            replay_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            if self.log_ent_coef is not None:
                ent_coef = th.exp(self.log_ent_coef.detach())
            else:
                ent_coef = self.ent_coef_tensor
            ent_coefs.append(ent_coef)

            # The critics: SAC's, model-free, on real primitive transitions
            critic_loss = self.critic_loss(replay_data, ent_coef)  # type: ignore[arg-type]
            critic_losses.append(critic_loss.detach())
            self.critic.optimizer.zero_grad()
            critic_loss.backward()
            self.critic.optimizer.step()

            # The model and the actor share a second, independent minibatch (as in the authors' code)
            model_data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            dynamics_losses.append(self.dynamics_trainer.update(self.replay_buffer, model_data, self._vec_normalize_env))

            # The actor and the entropy coefficient, every policy_delay updates (counted over all train() calls)
            if self._n_updates % self.policy_delay == 0:
                self.actor.optimizer.zero_grad()
                actor_loss, log_prob = backward_in_parts(
                    functools.partial(self.actor_loss, ent_coef=ent_coef),
                    model_data,  # type: ignore[arg-type]
                    self.actor_micro_batch_size or batch_size,
                )
                self.actor.optimizer.step()
                actor_losses.append(actor_loss)
                if self.ent_coef_optimizer is not None and self.log_ent_coef is not None:
                    assert isinstance(self.target_entropy, float)
                    # Target entropy is -d per primitive action: log pi averaged over the J steps
                    ent_coef_loss = -(self.log_ent_coef * (log_prob.mean(dim=1) + self.target_entropy)).mean()
                    ent_coef_losses.append(ent_coef_loss.detach())
                    self.ent_coef_optimizer.zero_grad()
                    ent_coef_loss.backward()
                    self.ent_coef_optimizer.step()

            # Update target networks
            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                # Copy running stats, as SB3's SAC does
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)
            self._n_updates += 1

        def mean(values: list[th.Tensor]) -> float:
            # One device sync per train() call instead of one per loss and step
            return th.stack(values).mean().item()

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/ent_coef", mean(ent_coefs))
        self.logger.record("train/critic_loss", mean(critic_losses))
        self.logger.record("train/dynamics_loss", mean(dynamics_losses))
        if actor_losses:
            self.logger.record("train/actor_loss", mean(actor_losses))
        if ent_coef_losses:
            self.logger.record("train/ent_coef_loss", mean(ent_coef_losses))

    def critic_loss(self, replay_data: SequenceReplayBufferSamples, ent_coef: th.Tensor) -> th.Tensor:
        """
        SAC's critic loss on primitive transitions; the bootstrap action is the first action of a fresh sequence
        from s' (whose previous action is a_t itself).

        :param replay_data: Minibatch
        :param ent_coef: Current entropy coefficient (detached)
        :return: The loss of the twin critics
        """
        with th.no_grad():
            next_states = self.policy.encode(replay_data.next_observations)
            next_actions, next_log_prob = self._sample_sequences(next_states, replay_data.actions, 1)
            with self._matmul_precision():
                next_q_values = th.cat(self.critic_target(next_states, next_actions[:, 0]), dim=1)
            next_q_values, _ = th.min(next_q_values.float(), dim=1, keepdim=True)
            next_q_values = next_q_values - ent_coef * next_log_prob
            target_q_values = replay_data.rewards + (1 - replay_data.dones) * self.gamma * next_q_values
        states = self.policy.encode(replay_data.observations)
        with self._matmul_precision():
            current_q_values = self.critic(states, replay_data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(current_q.float(), target_q_values) for current_q in current_q_values)
        assert isinstance(critic_loss, th.Tensor)
        return critic_loss

    def actor_loss(self, replay_data: SequenceReplayBufferSamples, ent_coef: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        The temporal-recall actor loss: sum over the J = ``seq_len`` actions of the per-step SAC actor loss, the
        critic's weights held constant.

        The states between the actions come from the target dynamics model, without gradient (with
        ``backprop_through_model``, with the actions' gradient); with ``termination_model`` each step's term is
        weighted by the predicted probability that the episode is still running there.

        :param replay_data: Minibatch (observations and previous actions are used)
        :param ent_coef: Current entropy coefficient (detached)
        :return: The actor loss and the log-probs of the sampled sequence, shape (batch, J)
        """
        states = self.policy.encode(replay_data.observations)
        actions, log_prob = self._sample_sequences(states, replay_data.prev_actions, self.seq_len)
        q_values, alive = self._sequence_min_q(states, actions)
        # Mean over the batch, sum over the sequence: no discount over j, no division by J
        loss = (alive * (ent_coef * log_prob - q_values)).mean(dim=0).sum()
        return loss, log_prob

    def _sequence_min_q(self, observations: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        """
        :param observations: The states the sequences start from (``policy.encode``'s), shape (batch, state_dim)
        :param actions: Scaled action sequences, shape (batch, J, action_dim)
        :return: min over the critics of Q(s~_j, a_j), with s~_j the target model's states, and the predicted
            probability that the episode is still running at s~_j (ones without ``termination_model``), both
            of shape (batch, J)
        """
        target_model = self.dynamics_trainer.dynamics_target
        dtype = th.bfloat16 if self.precision == "bf16" else th.float32
        # The paper's states carry no gradient; with backprop_through_model they keep the actions' graph
        with th.set_grad_enabled(self.backprop_through_model and th.is_grad_enabled()):
            states = [observations.float(), *target_model.rollout(observations, actions[:, :-1], dtype)]
        # All J (state, action) pairs through the critic in one call, its weights held constant: the gradient reaches
        # the states and actions only
        sequence_states = th.stack(states, dim=1)
        constants = {name: param.detach() for name, param in self.critic.named_parameters()}
        with self._matmul_precision():
            critic_inputs = (sequence_states.flatten(0, 1), actions.flatten(0, 1))
            q_values = th.cat(th.func.functional_call(self.critic, constants, critic_inputs), dim=1)
        min_q = th.min(q_values.float(), dim=1).values.view(actions.shape[0], actions.shape[1])
        return min_q, self.dynamics_trainer.survival(sequence_states.detach())

    def _sample_sequences(self, states: th.Tensor, prev_actions: th.Tensor, n_actions: int) -> tuple[th.Tensor, th.Tensor]:
        """
        The actor's sampled rollout of training and exploration, differentiable, in the training precision.

        :param states: The states the sequences start from (``policy.encode``'s), batch first
        :param prev_actions: Scaled actions executed before the decision, shape (batch, action_dim)
        :param n_actions: Number of actions
        :return: Scaled actions (batch, n_actions, action_dim) and their log-probs (batch, n_actions)
        """
        actions, log_prob = self.actor.rollout_from_features(
            states, prev_actions, n_actions, with_log_prob=True, bf16=self.precision == "bf16"
        )
        assert log_prob is not None
        return actions, log_prob

    def _matmul_precision(self) -> contextlib.AbstractContextManager:
        """The context of the critic's and the model's products: bfloat16 with ``precision="bf16"``."""
        return matmul_precision(self.precision, self.device)

    # ------------------------------------------------------------------ acting

    def _commitment_capacity(self) -> int:
        return self.seq_len

    def _act(self, observations: np.ndarray, queue: ActionQueue, deterministic: bool) -> np.ndarray:
        """``predict``'s step: a new sequence of ``seq_len`` actions where the last one has been executed."""
        self.policy.set_training_mode(False)
        obs_tensor = self.policy.obs_to_tensor(observations)[0]

        def plan(envs: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
            prev = th.as_tensor(prev_action, device=self.device)
            return self.policy.plan(obs_tensor[envs], prev, self.seq_len, deterministic).cpu().numpy()  # type: ignore[index]

        return self.policy.unscale_action(queue.next_actions(plan).reshape((-1, *self.action_space.shape)))  # type: ignore[misc, arg-type]

    def _sequence(
        self, observation: np.ndarray, n_actions: int, deterministic: bool, prev_action: np.ndarray | None
    ) -> np.ndarray:
        """The GRU's open-loop sequence, rolled past ``seq_len`` for k > J."""
        return self.policy.predict_sequence(observation, n_actions, deterministic, prev_action)

    def _sample_action(
        self,
        learning_starts: int,
        action_noise: ActionNoise | None = None,
        n_envs: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_timesteps < learning_starts:
            # Warm-up: uniform random primitive actions, the policy is not consulted
            scaled_action = self.policy.scale_action(np.array([self.action_space.sample() for _ in range(n_envs)]))
        else:
            assert self._action_queue is not None
            self.policy.set_training_mode(False)
            obs_tensor = self.policy.obs_to_tensor(self._last_obs)[0]  # type: ignore[arg-type]

            def plan(envs: np.ndarray, prev_action: np.ndarray) -> np.ndarray:
                prev = th.as_tensor(prev_action, device=self.device)
                return self._plan_exploration(obs_tensor[envs], prev).cpu().numpy()  # type: ignore[index]

            # The queue is flat (n_envs, action_dim); SB3's noise, bounds and buffer take the env's action shape
            scaled_action = self._action_queue.next_actions(plan).reshape((n_envs, *self.action_space.shape))  # type: ignore[misc, arg-type]
        if action_noise is not None:
            scaled_action = np.clip(scaled_action + action_noise(), -1, 1)
        return self.policy.unscale_action(scaled_action), scaled_action

    @th.no_grad()
    def _plan_exploration(self, observations: th.Tensor, prev_actions: th.Tensor) -> th.Tensor:
        """:return: The sequences exploration executes, sampled as training samples them (in the training precision)"""
        return self._sample_sequences(self.policy.encode(observations), prev_actions, self.seq_len)[0]

    def _transition_stored(self, buffer_action: np.ndarray, dones: np.ndarray) -> None:
        # The buffer derives each transition's previous action from its own previous row; the GRU is fed at the next
        # decision the action executed (with its noise), none after an episode end
        assert self._action_queue is not None
        self._action_queue.executed(buffer_action, dones)

    def _start_episodes(self) -> None:
        # Every env starts with an empty sequence and a zero previous action; no window joins the old episodes
        super()._start_episodes()
        self.replay_buffer.start_episodes()

    @classmethod
    def _check_load(cls, path: Any, env: Any, custom_objects: dict[str, Any] | None, kwargs: dict) -> dict[str, Any]:
        """An SRL file; the overrides checked as the constructor checks them (``seq_len`` may change, with a warning)."""
        check_load_env(env)
        return check_load(path, custom_objects, kwargs)

    def _checked_replay_buffer(self, loaded: Any, path: Any) -> ReplayBuffer:
        """A :class:`SequenceReplayBuffer` of this model's spaces; its next transition starts an episode."""
        check_replay_buffer(loaded, self.replay_buffer, path)
        return super()._checked_replay_buffer(loaded, path)

    def _excluded_save_params(self) -> list[str]:
        # The dynamics trainer is saved as its state dicts (_get_torch_save_params) and rebuilt at load
        return [*super()._excluded_save_params(), "dynamics_trainer"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, *(f"dynamics_trainer.{name}" for name in self.dynamics_trainer.saved_members())], variables
