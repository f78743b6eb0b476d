"""GPM's networks: the recurrent plan generator (SRL's GRU actor, fed no previous action) and the prefix critic."""

from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BaseModel
from stable_baselines3.common.preprocessing import get_action_dim
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from torch import nn

from sb3_srl.srl.policies import SequencePolicy


class PrefixQNetwork(nn.Module):
    """
    One autoregressive Q-network over a plan: the state's encoding is an LSTM's initial hidden state, the LSTM steps
    over the plan's actions, and a decoder turns its output after action k into Q(s, a_0..a_k).

    :param features_dim: Size of the state's features
    :param action_dim: Action dimension
    :param net_arch: ``[width, ...]``: the encoder's one layer and the LSTM have ``net_arch[0]`` units, the decoder
        has ``net_arch`` as hidden layers (the authors': fc 100, LSTM 100, decoder 100-100)
    :param activation_fn: Activation function
    """

    def __init__(self, features_dim: int, action_dim: int, net_arch: list[int], activation_fn: type[nn.Module]):
        super().__init__()
        hidden = net_arch[0]
        self.encoder = nn.Sequential(nn.Linear(features_dim, hidden), activation_fn())
        self.lstm = nn.LSTM(action_dim, hidden, batch_first=True)
        self.decoder = nn.Sequential(*create_mlp(hidden, 1, net_arch, activation_fn))

    def forward(self, features: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        :param features: State features, shape (batch, features_dim)
        :param actions: A plan, shape (batch, k, action_dim), scaled
        :return: Q(s, a_0..a_j) for every prefix j < k, shape (batch, k)
        """
        h0 = self.encoder(features).unsqueeze(0)
        out, _ = self.lstm(actions, (h0, th.zeros_like(h0)))
        return self.decoder(out).squeeze(-1)


class PrefixCritic(BaseModel):
    """
    GPM's twin plan critic: ``n_critics`` :class:`PrefixQNetwork` on the features extractor's output, each giving
    one value per plan prefix. Causal in the plan: the value of a prefix does not depend on the actions after it,
    so a plan of any length can be scored, and a replay window's actions after the episode's end never reach the
    value of a prefix inside it.

    :param observation_space: Observation space
    :param action_space: Action space
    :param net_arch: Layer widths of each network (:class:`PrefixQNetwork`)
    :param features_extractor: Network to extract features
    :param features_dim: Number of features
    :param activation_fn: Activation function
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param n_critics: Number of critic networks
    :param share_features_extractor: Whether the features extractor is the actor's (not trained by the critic loss)
    """

    features_extractor: BaseFeaturesExtractor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        net_arch: list[int],
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = True,
        n_critics: int = 2,
        share_features_extractor: bool = False,
    ):
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        if not net_arch:
            raise ValueError("GPM's critic needs at least one layer in `net_arch` (its width is the LSTM's).")
        self.share_features_extractor = share_features_extractor
        self.n_critics = n_critics
        action_dim = get_action_dim(action_space)
        self.q_networks = nn.ModuleList(
            PrefixQNetwork(features_dim, action_dim, net_arch, activation_fn) for _ in range(n_critics)
        )

    def forward(self, obs: PyTorchObs, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        """
        :param obs: Observations, batch first
        :param actions: Plans, shape (batch, k, action_dim), scaled
        :return: Per critic, the value of every prefix, shape (batch, k)
        """
        with th.set_grad_enabled(not self.share_features_extractor):
            features = self.extract_features(obs, self.features_extractor)
        return tuple(q_net(features, actions) for q_net in self.q_networks)


class GPMPolicy(SequencePolicy):
    """
    GPM's policy: the plan generator is SRL's :class:`~sb3_srl.srl.policies.SequenceActor` (a state encoder to a
    GRU that emits one tanh-squashed Gaussian action per step, so SAC's entropy applies to every action of the
    plan), always fed a zero previous action, so that a plan depends on the state alone as in GPM; the critic is a
    :class:`PrefixCritic` and its target.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule (could be constant)
    :param net_arch: ``dict(pi=[...], qf=[...])``: the generator's state encoder and the critic's widths; default
        ``dict(pi=[100, 100], qf=[100, 100])``, the authors' Pendulum networks
    :param activation_fn: Activation function
    :param gru_hidden_size: Size of the generator's GRU hidden state (the authors' 100)
    :param features_extractor_class: Features extractor to use
    :param features_extractor_kwargs: Keyword arguments to pass to the features extractor
    :param normalize_images: Whether to normalize images or not, dividing by 255.0
    :param optimizer_class: The optimizer to use, ``th.optim.Adam`` by default
    :param optimizer_kwargs: Additional keyword arguments, excluding the learning rate, to pass to the optimizer
    :param n_critics: Number of critic networks to create
    :param share_features_extractor: Whether to share the features extractor between actor and critic
    :param use_sde: What SB3's SAC passes every policy; gSDE is not supported (False)
    """

    critic: PrefixCritic  # type: ignore[assignment]
    critic_target: PrefixCritic  # type: ignore[assignment]

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        net_arch: list[int] | dict[str, list[int]] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        gru_hidden_size: int = 100,
        features_extractor_class: type[BaseFeaturesExtractor] = FlattenExtractor,
        features_extractor_kwargs: dict[str, Any] | None = None,
        normalize_images: bool = True,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        optimizer_kwargs: dict[str, Any] | None = None,
        n_critics: int = 2,
        share_features_extractor: bool = False,
        use_sde: bool = False,
    ):
        if use_sde:
            raise ValueError("GPM does not support gSDE (`use_sde=True`): its generator samples each plan's actions.")
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            net_arch=net_arch if net_arch is not None else dict(pi=[100, 100], qf=[100, 100]),
            activation_fn=activation_fn,
            gru_hidden_size=gru_hidden_size,
            features_extractor_class=features_extractor_class,
            features_extractor_kwargs=features_extractor_kwargs,
            normalize_images=normalize_images,
            optimizer_class=optimizer_class,
            optimizer_kwargs=optimizer_kwargs,
            n_critics=n_critics,
            share_features_extractor=share_features_extractor,
        )

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> PrefixCritic:  # type: ignore[override]
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return PrefixCritic(**critic_kwargs).to(self.device)

    def generate(
        self, obs: PyTorchObs, n_actions: int, deterministic: bool = False, with_log_prob: bool = False
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        A plan from each state: the generator rolled out ``n_actions`` steps (any length, also past the plan length).

        :param obs: Observations, batch first
        :param n_actions: Actions in the plan
        :param deterministic: The mean actions, fed back, instead of samples
        :param with_log_prob: Also return each action's log-probability
        :return: Scaled actions, shape (batch, n_actions, action_dim), and log-probs (batch, n_actions) or None
        """
        batch = obs.shape[0]  # type: ignore[union-attr]
        zeros = th.zeros(batch, self.actor.action_dim, device=self.device)
        return self.actor.rollout(obs, zeros, n_actions, deterministic, with_log_prob)

    @th.no_grad()
    def plan(self, obs: PyTorchObs, prev_action: th.Tensor, n_actions: int, deterministic: bool) -> th.Tensor:
        """
        GPM's plans depend on the state alone: ``prev_action`` is ignored (see :meth:`generate`), so
        ``predict_sequence`` (FAS) gives the generator's plan rolled out k actions, also past the plan length.
        """
        return self.generate(obs, n_actions, deterministic)[0]


MlpGPMPolicy = GPMPolicy
