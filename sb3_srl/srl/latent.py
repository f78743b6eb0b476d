"""
Latent SRL (Patel & Siegelmann, ICLR 2025, appendix A.8): an encoder whose latents the dynamics model predicts, trained
for temporal consistency as in TCRL (Zhao et al., "Simplified Temporal Consistency Reinforcement Learning", ICML 2023).

``SRL("LatentMlpSequencePolicy", env)``: the actor and the critics work on the encoder's latents, which they receive
detached (only the consistency loss trains the encoder); the model predicts the next latent; the deployed actor is
encoder + GRU, still without a model.
"""

import copy
from collections.abc import Sequence
from typing import Any

import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor, create_mlp
from stable_baselines3.common.type_aliases import PyTorchObs, Schedule
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from sb3_srl.common.buffers import WindowSamples
from sb3_srl.common.precision import matmul_precision
from sb3_srl.common.utils import check_layer_sizes, check_policy_class, check_positive_int
from sb3_srl.srl.buffers import SequenceReplayBuffer, SequenceReplayBufferSamples
from sb3_srl.srl.dynamics import DynamicsModelTrainer
from sb3_srl.srl.policies import SequencePolicy


class LatentEncoder(BaseFeaturesExtractor):
    """
    e_theta: flat observation -> latent, an MLP whose last layer is linear (no activation, no normalisation), as
    TCRL's and the authors' encoders.

    :param observation_space: The (flat Box) observation space
    :param latent_dim: Size of the latent (50: TCRL's default and the authors')
    :param net_arch: Hidden layers (the paper: "the same architecture as the actor", 2 x 256)
    :param activation_fn: Activation between hidden layers
    """

    def __init__(
        self,
        observation_space: spaces.Box,
        latent_dim: int = 50,
        net_arch: Sequence[int] = (256, 256),
        activation_fn: type[nn.Module] = nn.ReLU,
    ):
        check_positive_int("latent_dim", latent_dim)
        layers = check_layer_sizes("encoder_net_arch", net_arch)
        super().__init__(observation_space, latent_dim)
        self.net = nn.Sequential(*create_mlp(int(observation_space.shape[0]), latent_dim, layers, activation_fn))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        # float32 as SB3's preprocessing gives it: the consistency loss feeds the buffer's own dtype (float64 in MuJoCo)
        return self.net(observations.flatten(1).float())


class LatentSequencePolicy(SequencePolicy):
    """
    :class:`~sb3_srl.srl.policies.SequencePolicy` on latents: the actor's features extractor is a
    :class:`LatentEncoder`, so that the actor acts (and is exported) from observations, and the twin critic and its
    target take the latent. Everything else as for ``MlpSequencePolicy``.

    :param observation_space: Observation space
    :param action_space: Action space
    :param lr_schedule: Learning rate schedule
    :param latent_dim: Size of the latent
    :param encoder_net_arch: Hidden layers of the encoder
    :param kwargs: :class:`~sb3_srl.srl.policies.SequencePolicy`'s arguments (``net_arch``, ``gru_hidden_size``,
        ...), except the features extractor, which is the encoder
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        lr_schedule: Schedule,
        latent_dim: int = 50,
        encoder_net_arch: Sequence[int] = (256, 256),
        **kwargs: Any,
    ):
        for name in ("features_extractor_class", "features_extractor_kwargs", "share_features_extractor"):
            if kwargs.get(name) not in (None, False):
                raise ValueError(f"LatentMlpSequencePolicy's features extractor is its encoder: `{name}` cannot be set.")
            kwargs.pop(name, None)
        self.latent_dim = check_positive_int("latent_dim", latent_dim)
        self.encoder_net_arch = tuple(check_layer_sizes("encoder_net_arch", encoder_net_arch))
        self.latent_space = spaces.Box(-float("inf"), float("inf"), shape=(self.latent_dim,))
        super().__init__(
            observation_space,
            action_space,
            lr_schedule,
            features_extractor_class=LatentEncoder,
            features_extractor_kwargs=dict(latent_dim=self.latent_dim, net_arch=self.encoder_net_arch),
            **kwargs,
        )

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        # The encoder is trained by the consistency loss alone: the actor's optimizer leaves it out
        parameters = [param for name, param in self.actor.named_parameters() if not name.startswith("features_extractor.")]
        self.actor.optimizer = self.optimizer_class(parameters, lr=lr_schedule(1), **self.optimizer_kwargs)  # type: ignore[call-arg]

    def make_critic(self, features_extractor: BaseFeaturesExtractor | None = None) -> ContinuousCritic:
        kwargs: dict[str, Any] = {
            **self.critic_kwargs,
            "observation_space": self.latent_space,
            "features_extractor": FlattenExtractor(self.latent_space),
            "features_dim": self.latent_dim,
        }
        return ContinuousCritic(**kwargs).to(self.device)

    @property
    def encoder(self) -> LatentEncoder:
        """e_theta, the online encoder (the actor's features extractor)."""
        return self.actor.features_extractor  # type: ignore[return-value]

    @property
    def state_space(self) -> spaces.Box:
        return self.latent_space

    def encode(self, obs: PyTorchObs) -> th.Tensor:
        """:return: The online encoder's latents, detached: the critic's and the actor's losses never reach it"""
        with th.no_grad():
            return super().encode(obs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        for name in ("features_extractor_class", "features_extractor_kwargs", "share_features_extractor"):
            data.pop(name, None)
        data.update(latent_dim=self.latent_dim, encoder_net_arch=self.encoder_net_arch)
        return data


LatentMlpSequencePolicy = LatentSequencePolicy


def consistency_loss(
    encoder: nn.Module,
    encoder_target: nn.Module,
    model: nn.Module,
    windows: WindowSamples,
    gamma: float,
    precision: str = "fp32",
) -> th.Tensor:
    """
    The paper's temporal-consistency loss: the model rolled from e~_t = e_theta(o_t) along the stored actions,
    e~_{t+h} = m(e~_{t+h-1}, a_{t+h-1}), against the target encoder's latents of the real observations,
    ``mean over the batch of sum_{h=0..H} -gamma^h cos(e~_{t+h}, e_target(o_{t+h}))``, the terms outside o_t's
    episode masked out.

    :param encoder: e_theta, the online encoder
    :param encoder_target: Its EMA, which gives the targets (no gradient)
    :param model: The latent model m(e, a) -> e'
    :param windows: H-step windows of the replay buffer
    :param gamma: The discount of the terms
    :param precision: ``"bf16"``: the products in bfloat16
    :return: The loss, differentiable with respect to the encoder and the model
    """
    observations, actions, mask = windows.observations, windows.actions, windows.mask
    batch, steps = observations.shape[:2]
    device = observations.device
    with th.no_grad(), matmul_precision(precision, device):
        targets = encoder_target(observations.flatten(0, 1)).float().view(batch, steps, -1)
    with matmul_precision(precision, device):
        latent = encoder(observations[:, 0])
        terms = [-F.cosine_similarity(latent.float(), targets[:, 0], dim=-1)]
        for h in range(1, steps):
            latent = model(latent, actions[:, h - 1])
            terms.append(-F.cosine_similarity(latent.float(), targets[:, h], dim=-1))
    weights = gamma ** th.arange(steps, device=device, dtype=th.float32)
    return (th.stack(terms, dim=1) * mask * weights).sum(dim=1).mean()


class LatentDynamicsTrainer(DynamicsModelTrainer):
    """
    The latent model m(e, a) -> e' with its EMA target (the one the actor's rollout uses), the target encoder
    e_theta- (an EMA of the policy's encoder) and one optimizer for the encoder and the model, fitted by
    :func:`consistency_loss` on H-step windows of the replay buffer; the termination model, if any, predicts from
    latents.

    :param encoder: The policy's online encoder (trained here, and only here)
    :param action_space: Action space
    :param net_arch: Hidden layers of the latent model
    :param learning_rate: Adam learning rate of the encoder and the model
    :param tau: Soft-update coefficient of the target model and of the target encoder
    :param device: Torch device
    :param termination: Also learn a termination model on latents
    :param precision: ``"fp32"`` or ``"bf16"``
    :param horizon: H, the steps of each window
    :param gamma: The discount of the consistency terms
    """

    def __init__(
        self,
        encoder: LatentEncoder,
        action_space: spaces.Box,
        net_arch: Sequence[int] = (400, 300),
        learning_rate: float = 3e-4,
        tau: float = 0.005,
        device: th.device | str = "auto",
        termination: bool = False,
        precision: str = "fp32",
        horizon: int = 5,
        gamma: float = 0.99,
    ):
        latent_space = spaces.Box(-float("inf"), float("inf"), shape=(encoder.features_dim,))
        super().__init__(latent_space, action_space, net_arch, learning_rate, tau, device, termination, precision)
        self.encoder = encoder
        self.encoder_target = copy.deepcopy(encoder).requires_grad_(False)
        self.horizon = check_positive_int("horizon", horizon)
        self.gamma = gamma
        parameters = [*encoder.parameters(), *self.dynamics.parameters()]
        self.optimizer = th.optim.Adam(parameters, lr=learning_rate, fused=True)

    def saved_members(self) -> list[str]:
        return [*super().saved_members(), "encoder_target"]

    def update(  # type: ignore[override]
        self, replay_buffer: SequenceReplayBuffer, replay_data: SequenceReplayBufferSamples, env: VecNormalize | None = None
    ) -> th.Tensor:
        """
        One consistency step on fresh windows, the EMA updates of the target model and the target encoder, and a
        termination step on the latents of ``replay_data``.

        :param replay_buffer: The buffer the windows are drawn from
        :param replay_data: The minibatch the actor is trained on (its next observations and terminations)
        :param env: VecNormalize of the observations
        :return: The consistency loss (detached)
        """
        windows = replay_buffer.sample_windows(replay_data.observations.shape[0], self.horizon, env)
        loss = consistency_loss(self.encoder, self.encoder_target, self.dynamics, windows, self.gamma, self.precision)
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        polyak_update(self.dynamics.parameters(), self.dynamics_target.parameters(), self.tau)
        polyak_update(self.encoder.parameters(), self.encoder_target.parameters(), self.tau)
        with th.no_grad():
            next_latents = self.encoder(replay_data.next_observations)
        self.termination_step(next_latents, replay_data.dones)
        return loss.detach()


__all__ = [
    "LatentDynamicsTrainer",
    "LatentEncoder",
    "LatentMlpSequencePolicy",
    "LatentSequencePolicy",
    "consistency_loss",
]


def check_policy_kwargs(policy_class: Any, policy_kwargs: dict[str, Any]) -> None:
    """
    :param policy_class: The policy class SRL is about to build
    :param policy_kwargs: Its keyword arguments
    :raises TypeError: for a class that is no :class:`SequencePolicy`
    :raises ValueError: for latent SRL's arguments given to another policy (rather than Python's "unexpected keyword
        argument" from deep in SB3)
    """
    check_policy_class("SRL", policy_class, SequencePolicy, "MlpSequencePolicy")
    latent_only = sorted({"latent_dim", "encoder_net_arch"} & set(policy_kwargs))
    if latent_only and not issubclass(policy_class, LatentSequencePolicy):
        raise ValueError(
            f'policy_kwargs {", ".join(latent_only)} are latent SRL\'s: use SRL("LatentMlpSequencePolicy", env, '
            f"policy_kwargs=...), not {policy_class.__name__}."
        )
