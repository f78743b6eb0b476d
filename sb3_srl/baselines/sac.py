"""SB3 SAC with SRL's precision option, so that SAC-J, chunked SAC and SRL can be compared at equal precision."""

from typing import Any, ClassVar

import torch as th
from stable_baselines3 import SAC
from stable_baselines3.common.policies import BasePolicy, ContinuousCritic
from stable_baselines3.common.type_aliases import PyTorchObs
from stable_baselines3.sac.policies import LOG_STD_MAX, LOG_STD_MIN, Actor, SACPolicy

from sb3_srl.common.precision import PRECISIONS, matmul_precision, resolve_precision


class _PrecisionSwitch:
    """The precision a network's products run in now, set by :meth:`MixedPrecisionSACPolicy.set_training_mode`."""

    #: the policy's precision while training, fp32 while acting (at a batch of one, autocast only adds casts)
    active_precision = "fp32"


class MixedPrecisionActor(_PrecisionSwitch, Actor):
    """
    SB3's SAC actor whose hidden layers run in ``active_precision``; the mean and log-std heads, the clamp and
    everything after them (sampling, tanh, log-prob) stay float32.
    """

    def get_action_dist_params(self, obs: PyTorchObs) -> tuple[th.Tensor, th.Tensor, dict[str, th.Tensor]]:
        features = self.extract_features(obs, self.features_extractor)
        with matmul_precision(self.active_precision, self.device):
            latent_pi = self.latent_pi(features)
        latent_pi = latent_pi.float()
        mean_actions = self.mu(latent_pi)
        if self.use_sde:
            return mean_actions, self.log_std, dict(latent_sde=latent_pi)
        log_std = th.clamp(self.log_std(latent_pi), LOG_STD_MIN, LOG_STD_MAX)  # type: ignore[operator]
        return mean_actions, log_std, {}


class MixedPrecisionCritic(_PrecisionSwitch, ContinuousCritic):
    """SB3's twin Q critic whose products run in ``active_precision``; the Q-values come out as float32."""

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        with matmul_precision(self.active_precision, self.device):
            q_values = super().forward(obs, actions)
        return tuple(q.float() for q in q_values)

    def q1_forward(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        with matmul_precision(self.active_precision, self.device):
            return super().q1_forward(obs, actions).float()


class MixedPrecisionSACPolicy(SACPolicy):
    """
    SB3's SAC ``MlpPolicy`` with a ``precision`` option; the networks and their ``state_dict`` are SB3's own, so
    its weights load into SB3 SAC as well (``sac.policy.load_state_dict``).

    :param args: SB3's :class:`~stable_baselines3.sac.policies.SACPolicy` arguments
    :param precision: ``"fp32"`` or ``"bf16"`` (already resolved for the device)
    :param kwargs: SB3's :class:`~stable_baselines3.sac.policies.SACPolicy` keyword arguments
    """

    def __init__(self, *args: Any, precision: str = "fp32", **kwargs: Any):
        self.precision = precision
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor: Any = None) -> MixedPrecisionActor:
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return MixedPrecisionActor(**actor_kwargs).to(self.device)

    def make_critic(self, features_extractor: Any = None) -> MixedPrecisionCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        return MixedPrecisionCritic(**critic_kwargs).to(self.device)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        # The target critic too: SB3 keeps it in eval mode, but it computes the TD targets of train()
        for net in (self.actor, self.critic, self.critic_target):
            net.active_precision = self.precision if mode else "fp32"  # type: ignore[assignment]

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(precision=self.precision)
        return data


class MixedPrecisionSAC(SAC):
    """
    SB3 SAC with SRL's ``precision`` option, for side-by-side tables at equal precision (SAC-J through
    :class:`~sb3_srl.fas.SequenceVecWrapper`, chunked SAC with :class:`~sb3_srl.baselines.ChunkReplayBuffer`).
    ``precision="fp32"`` is SB3 SAC exactly; ``"bf16"`` runs the critic's, the target critic's and the actor's
    hidden layers in bfloat16 (autocast) during ``train()``, with float32 weights, optimizer states, heads,
    log-probs, TD targets, Q outputs and entropy coefficient; acting stays fp32. It falls back to fp32 with a
    warning where bf16 is not native.

    :param policy: ``"MlpPolicy"`` or a :class:`MixedPrecisionSACPolicy` subclass
    :param env: The environment to learn from (if registered in Gym, can be str)
    :param precision: ``"fp32"`` or ``"bf16"``; measured effect: docs/performance.md
    :param kwargs: SB3 SAC's arguments
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MixedPrecisionSACPolicy}  # type: ignore[assignment]
    policy: MixedPrecisionSACPolicy

    def __init__(self, policy: str | type[MixedPrecisionSACPolicy], env: Any, precision: str = "fp32", **kwargs: Any):
        if precision not in PRECISIONS:
            raise ValueError(f"`precision` must be one of {PRECISIONS}, got {precision!r}.")
        if "precision" in (kwargs.get("policy_kwargs") or {}):
            raise ValueError("Set the precision with MixedPrecisionSAC's `precision`, not with policy_kwargs['precision'].")
        self.precision = precision
        # A copy: the precision is written into the policy's keyword arguments, which must not reach the caller's dict
        kwargs["policy_kwargs"] = dict(kwargs.get("policy_kwargs") or {})
        super().__init__(policy, env, **kwargs)

    def _setup_model(self) -> None:
        self.precision = resolve_precision(self.precision, self.device)
        self.policy_kwargs["precision"] = self.precision
        super()._setup_model()
