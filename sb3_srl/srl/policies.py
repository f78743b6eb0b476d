"""Policies for SRL: a GRU sequence actor and SB3's twin critic."""

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import (
    BaseFeaturesExtractor,
    FlattenExtractor,
    create_mlp,
    get_actor_critic_arch,
)
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_srl.common.utils import check_finite_input, check_positive_int
from sb3_srl.srl.rollout import gru_rollout


class SequenceActor(BasePolicy):
    """
    GRU sequence actor: one observation in, a sequence of actions out.

    The state encoder maps the observation to the GRU's initial hidden state h0 (its last layer is
    linear, no activation). Step j feeds the previous action a_{j-1} to a GRU cell, h_j = GRU(a_{j-1}, h_{j-1}),
    and a squashed Gaussian head on h_j gives a_j. The first step is fed the action executed just before
    the decision (zeros at an episode start). Actions are in SB3's scaled space [-1, 1] everywhere
    (GRU input, replay buffer, dynamics model).

    :param observation_space: Observation space
    :param action_space: Action space
    :param net_arch: Hidden layers of the state encoder (before its final linear layer to the GRU size)
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param gru_hidden_size: Size of the GRU's hidden state
    :param activation_fn: Activation function of the encoder
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: nn.Module,
        features_dim: int,
        gru_hidden_size: int = 256,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
    ):
        super().__init__(
            observation_space,
            action_space,
            features_extractor=features_extractor,
            normalize_images=normalize_images,
            squash_output=True,
        )
        self.net_arch = net_arch
        self.features_dim = features_dim
        self.gru_hidden_size = gru_hidden_size
        self.activation_fn = activation_fn
        action_dim = get_action_dim(action_space)
        self.action_dim = action_dim
        self.encoder = nn.Sequential(*create_mlp(features_dim, gru_hidden_size, net_arch, activation_fn))
        self.gru = nn.GRUCell(action_dim, gru_hidden_size)
        self.mu = nn.Linear(gru_hidden_size, action_dim)
        self.log_std = nn.Linear(gru_hidden_size, action_dim)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                features_dim=self.features_dim,
                gru_hidden_size=self.gru_hidden_size,
                activation_fn=self.activation_fn,
                features_extractor=self.features_extractor,
            )
        )
        return data

    def rollout(
        self,
        obs: PyTorchObs,
        prev_action: th.Tensor,
        n_actions: int,
        deterministic: bool = False,
        with_log_prob: bool = False,
        bf16: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        Unroll the GRU for ``n_actions`` steps (any length, also longer than the training ``seq_len``).

        :param obs: Observations, batch first
        :param prev_action: Scaled action executed before the decision, shape (batch, action_dim)
        :param n_actions: Number of actions to produce
        :param deterministic: Use the mean actions (fed back as such) instead of sampling
        :param with_log_prob: Also return the log-probability of each action
        :param bf16: The sampled or differentiated rollout's hidden-side products in bfloat16 (training with
            ``precision="bf16"``)
        :return: Scaled actions, shape (batch, n_actions, action_dim), and log-probs (batch, n_actions) or None
        """
        features = self.extract_features(obs, self.features_extractor)
        return self.rollout_from_features(features, prev_action, n_actions, deterministic, with_log_prob, bf16)  # type: ignore[arg-type]

    def rollout_from_features(
        self,
        features: th.Tensor,
        prev_action: th.Tensor,
        n_actions: int,
        deterministic: bool = False,
        with_log_prob: bool = False,
        bf16: bool = False,
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        :meth:`rollout` from the features extractor's output: what training uses, where the states are already
        encoded (the flat observations, or a latent policy's latents).

        :param features: The features extractor's output, shape (batch, features_dim)
        :param prev_action: Scaled action executed before the decision, shape (batch, action_dim)
        :param n_actions: Number of actions to produce
        :param deterministic: Use the mean actions (fed back as such) instead of sampling
        :param with_log_prob: Also return the log-probability of each action
        :param bf16: The rollout's hidden-side products in bfloat16
        :return: As :meth:`rollout`
        """
        h = self.encoder(features)
        action = prev_action.to(h.dtype)
        if deterministic and not th.is_grad_enabled() and not with_log_prob:
            # Acting: the same maths as the node with zero noise, in the fewer kernel calls of nn.GRUCell, which
            # is what a decision at batch 1 costs (docs/performance.md)
            steps = []
            for _ in range(n_actions):
                h = self.gru(action, h)
                action = th.tanh(self.mu(h))
                steps.append(action)
            return th.stack(steps, dim=1), None
        if deterministic:
            # Zero noise: the mean actions, fed back
            noise = h.new_zeros(n_actions, *action.shape)
        else:
            # One draw per step, in step order: the same random stream as sampling inside a step-by-step loop
            noise = th.stack([th.randn_like(action) for _ in range(n_actions)])
        actions, log_prob = gru_rollout(self.gru, self.mu, self.log_std, h, action, noise, bf16)
        return actions, log_prob if with_log_prob else None

    def forward(self, obs: PyTorchObs, prev_action: th.Tensor, n_actions: int = 1, deterministic: bool = False) -> th.Tensor:
        return self.rollout(obs, prev_action, n_actions, deterministic)[0]

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        batch = observation.shape[0]  # type: ignore[union-attr]
        prev_action = th.zeros(batch, self.action_dim, device=self.device)
        return self.rollout(observation, prev_action, 1, deterministic)[0][:, 0]


class SequencePolicy(BasePolicy):
    """
    Policy class for SRL: a :class:`SequenceActor` plus SB3's twin ``ContinuousCritic`` and its target.

    Built like SB3's ``SACPolicy``; the dynamics model is not part of the policy (it is only needed for
    training and lives in the algorithm's :class:`~sb3_srl.srl.dynamics.DynamicsModelTrainer`).

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: ``dict(pi=[...], qf=[...])``: hidden layers of the actor's state encoder and of each
        critic; a plain list is used for both. Default ``dict(pi=[256], qf=[256, 256])``, the reference
        networks (encoder Linear(obs, 256) -> ReLU -> Linear(256, 256)).
    :param activation_fn: Activation function
    :param gru_hidden_size: Size of the actor's GRU hidden state
    :param features_extractor_class: Features extractor to use
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer;
        ``None`` with Adam: ``dict(fused=True)``, PyTorch's fused Adam (the same update in one pass over each
        tensor instead of a dozen operations, on CPU and GPU; measured effect: docs/performance.md)
    :param n_critics: Number of critic networks to create
    :param share_features_extractor: Whether to share the features extractor between actor and critic
    """

    actor: SequenceActor
    critic: ContinuousCritic
    critic_target: ContinuousCritic

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        gru_hidden_size: int = 256,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ):
        if optimizer_kwargs is None and optimizer_class is th.optim.Adam:
            optimizer_kwargs = dict(fused=True)
        super().__init__(
            observation_space,
            action_space,
            features_extractor_class,
            features_extractor_kwargs,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            squash_output=True,
            normalize_images=normalize_images,
        )
        if net_arch is None:
            net_arch = dict(pi=[256], qf=[256, 256])
        if not isinstance(gru_hidden_size, int) or gru_hidden_size < 1:
            raise ValueError(f"`gru_hidden_size` must be a positive integer, got {gru_hidden_size!r}.")
        actor_arch, critic_arch = get_actor_critic_arch(net_arch)
        self.net_arch = net_arch
        self.activation_fn = activation_fn
        self.gru_hidden_size = gru_hidden_size
        self.net_args = {
            "observation_space": self.observation_space,
            "action_space": self.action_space,
            "activation_fn": self.activation_fn,
            "normalize_images": normalize_images,
        }
        self.actor_kwargs = {
            **self.net_args,
            "net_arch": actor_arch,
            "gru_hidden_size": gru_hidden_size,
        }
        self.critic_kwargs = {
            **self.net_args,
            "net_arch": critic_arch,
            "n_critics": n_critics,
            "share_features_extractor": share_features_extractor,
        }
        self.share_features_extractor = share_features_extractor
        self._build(lr_schedule)

    def _build(self, lr_schedule: Schedule) -> None:
        self.actor = self.make_actor()
        self.actor.optimizer = self.optimizer_class(self.actor.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        if self.share_features_extractor:
            self.critic = self.make_critic(features_extractor=self.actor.features_extractor)
            # The shared extractor is trained by the actor loss only, as in SB3's SAC
            critic_parameters = [param for name, param in self.critic.named_parameters() if "features_extractor" not in name]
        else:
            self.critic = self.make_critic(features_extractor=None)
            critic_parameters = list(self.critic.parameters())
        self.critic_target = self.make_critic(features_extractor=None)
        self.critic_target.load_state_dict(self.critic.state_dict())
        self.critic.optimizer = self.optimizer_class(critic_parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]
        self.critic_target.set_training_mode(False)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            dict(
                net_arch=self.net_arch,
                activation_fn=self.activation_fn,
                gru_hidden_size=self.gru_hidden_size,
                n_critics=self.critic_kwargs["n_critics"],
                lr_schedule=self._dummy_schedule,
                optimizer_class=self.optimizer_class,
                optimizer_kwargs=self.optimizer_kwargs,
                features_extractor_class=self.features_extractor_class,
                features_extractor_kwargs=self.features_extractor_kwargs,
                share_features_extractor=self.share_features_extractor,
            )
        )
        return data

    def make_actor(self, features_extractor: BaseFeaturesExtractor | None = None) -> SequenceActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return SequenceActor(**actor_kwargs).to(self.device)

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return ContinuousCritic(**critic_kwargs).to(self.device)

    @property
    def state_space(self) -> spaces.Box:
        """The space training works in, the critic's and the dynamics model's: here the (flat) observations."""
        return self.observation_space  # type: ignore[return-value]

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """
        :param obs: Observations, batch first
        :return: The states training works in: here the flat observations, as the actor's features extractor
            gives them (the critic's and the model's inputs, and the actor's through
            :meth:`SequenceActor.rollout_from_features`)
        """
        return self.actor.extract_features(obs, self.actor.features_extractor)

    def forward(self, obs: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        return self._predict(obs, deterministic=deterministic)

    def _predict(self, observation: PyTorchObs, deterministic: bool = False) -> th.Tensor:
        # Without a sequence state: the first action of a fresh sequence, zero previous action.
        # SRL.predict() keeps the open-loop queue and re-plans every seq_len steps.
        return self.actor._predict(observation, deterministic)

    @th.no_grad()
    def plan(self, obs: PyTorchObs, prev_action: th.Tensor, n_actions: int, deterministic: bool) -> th.Tensor:
        """
        The one place where the actor is consulted at a decision point.

        :param obs: Observations (tensor, batch first)
        :param prev_action: Scaled previous actions, shape (batch, action_dim)
        :param n_actions: Length of the sequence
        :param deterministic: Mean actions instead of samples
        :return: Scaled actions, shape (batch, n_actions, action_dim)
        """
        return self.actor(obs, prev_action, n_actions, deterministic)

    def prev_action_tensor(self, prev_action: np.ndarray | None, batch: int) -> th.Tensor:
        """
        :param prev_action: Previous actions in env units, or None (an episode start)
        :param batch: Number of envs
        :return: The scaled previous actions the GRU is fed, shape (batch, action_dim); zeros for None
        """
        action_dim = get_action_dim(self.action_space)
        if prev_action is None:
            return th.zeros(batch, action_dim, device=self.device)
        shape = (batch, *self.action_space.shape)  # type: ignore[misc]
        prev = np.asarray(prev_action, dtype=np.float32)
        if prev.size != int(np.prod(shape)):
            raise ValueError(f"`prev_action` has shape {prev.shape}; expected {shape} (one env-unit action per observation).")
        prev = prev.reshape(shape)
        low, high = self.action_space.low, self.action_space.high  # type: ignore[attr-defined]
        # A little slack: actions that went through float32 scaling round-trips sit a hair outside the bounds
        slack = 1e-4 * (high - low)
        if not np.all(np.isfinite(prev)) or np.any(prev < low - slack) or np.any(prev > high + slack):
            raise ValueError(
                f"`prev_action` must be finite and within the action bounds [{low.min()}, {high.max()}] (env units: "
                f"the action executed just before this decision, or None at an episode start); got {prev.tolist()}."
            )
        scaled = self.scale_action(prev)
        return th.as_tensor(scaled.reshape(batch, action_dim), device=self.device)

    def predict_sequence(
        self,
        observation: np.ndarray,
        n_actions: int,
        deterministic: bool = True,
        prev_action: np.ndarray | None = None,
    ) -> np.ndarray:
        """
        Open-loop action sequence from one observation, in env units.

        :param observation: Observation(s), shape (*obs_shape) or (n_envs, *obs_shape)
        :param n_actions: Number of actions (any k >= 1; the GRU keeps rolling past the training length)
        :param deterministic: Mean actions (fed back) instead of samples
        :param prev_action: Action executed before this decision, in env units; zeros (in scaled units) if None
        :return: Actions, shape (n_envs, n_actions, *action_shape) (no n_envs axis for a single observation)
        """
        check_positive_int("n_actions", n_actions)
        self.set_training_mode(False)
        check_finite_input("observation", observation)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        batch = obs_tensor.shape[0]  # type: ignore[union-attr]
        prev = self.prev_action_tensor(prev_action, batch)
        scaled = self.plan(obs_tensor, prev, int(n_actions), deterministic).cpu().numpy()
        actions = self.unscale_action(scaled.reshape(batch, int(n_actions), *self.action_space.shape))  # type: ignore[misc]
        return actions if vectorized else actions[0]

    def set_training_mode(self, mode: bool) -> None:
        """
        Put the policy in either training or evaluation mode.

        :param mode: if true, set to training mode, else set to evaluation mode
        """
        self.actor.set_training_mode(mode)
        self.critic.set_training_mode(mode)
        self.training = mode


MlpSequencePolicy = SequencePolicy
