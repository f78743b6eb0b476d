"""
The speed layer of SRL's training step: its two heavy computations, the actor's sampled GRU rollout and the frozen
critic's Q-values of the actor update's J x batch (state, action) pairs, through fused C++ kernels on CPU or through
PyTorch. Both compute the same maths (the tests hold them to the plain ``nn.GRUCell`` loop and to autograd).
"""

import warnings

import torch as th
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.type_aliases import PyTorchObs

from sb3_srl.common.precision import matmul_precision
from sb3_srl.srl.kernels.build import build_directory, load_kernels
from sb3_srl.srl.kernels.frozen_critic import frozen_critic_q, fusable_critic
from sb3_srl.srl.kernels.fused_rollout import fused_gru_rollout
from sb3_srl.srl.policies import SequenceActor
from sb3_srl.srl.rollout import gru_rollout

__all__ = ["TRAINING_KERNELS", "TrainingKernels", "build_directory", "load_kernels"]

TRAINING_KERNELS = ("auto", "fused", "torch")
# "auto" says once per process that it falls back, not at every model it trains
_fallback_warned = False


class TrainingKernels:
    """
    How one SRL model's training runs its rollouts and its frozen critic. Nothing is built when it is created:
    :meth:`prepare`, called when ``learn()`` starts, builds the C++ extension the first time on a machine.

    :param training_kernels: ``"fused"``: the C++ kernels (CPU only; an error where they do not build); ``"torch"``:
        PyTorch's operations; ``"auto"``: the C++ kernels when training on CPU where they build, else PyTorch (with
        a warning if they do not build)
    :param device: The training device
    :param precision: ``"fp32"`` or ``"bf16"`` (the rollout's hidden-side products and the critic's in bfloat16)
    :raises ValueError: for an unknown ``training_kernels``, or ``"fused"`` off the CPU
    """

    def __init__(self, training_kernels: str, device: th.device, precision: str = "fp32"):
        if training_kernels not in TRAINING_KERNELS:
            raise ValueError(f"`training_kernels` must be one of {TRAINING_KERNELS}, got {training_kernels!r}.")
        if training_kernels == "fused" and device.type != "cpu":
            raise ValueError(
                f"training_kernels='fused' is the CPU kernel, but the model is on {device}: pass training_kernels='auto' (the "
                "PyTorch implementation off the CPU; to SRL(...) or SRL.load(...)) or device='cpu'."
            )
        self.training_kernels = training_kernels
        self.device = device
        self.precision = precision
        self._fused: bool | None = None if training_kernels != "torch" and device.type == "cpu" else False

    def prepare(self, verbose: int = 0) -> None:
        """
        Build (once per machine) and load the C++ kernels where they are chosen; a no-op after the first call.

        :param verbose: SB3's verbosity: 1 or more says when the kernels are being loaded
        :raises RuntimeError: with ``training_kernels="fused"``, where they cannot be built (the reason and the fix)
        """
        if self._fused is not None:
            return
        if verbose >= 1:
            print(f"Loading the fused CPU training kernels (built once per machine, cached in {build_directory()})")
        try:
            load_kernels()
        except RuntimeError as error:
            if self.training_kernels == "fused":
                raise
            global _fallback_warned
            if not _fallback_warned:
                warnings.warn(f"{error} Training with the PyTorch implementation, which is slower.", stacklevel=3)
                _fallback_warned = True
            self._fused = False
            return
        self._fused = True

    @property
    def fused(self) -> bool:
        """Whether training runs the C++ kernels (False until :meth:`prepare` has loaded them)."""
        return bool(self._fused)

    def rollout(
        self, actor: SequenceActor, obs: PyTorchObs, prev_action: th.Tensor, n_actions: int, with_log_prob: bool = False
    ) -> tuple[th.Tensor, th.Tensor | None]:
        """
        The actor's sampled rollout of training (and of its exploration), differentiable.

        :param actor: The sequence actor
        :param obs: Observations, batch first
        :param prev_action: Scaled actions executed before the decision, shape (batch, action_dim)
        :param n_actions: Number of actions
        :param with_log_prob: Also return their log-probabilities
        :return: Scaled actions (batch, n_actions, action_dim) and log-probs (batch, n_actions) or None
        """
        node = fused_gru_rollout if self.fused else gru_rollout
        return actor.rollout(
            obs, prev_action, n_actions, with_log_prob=with_log_prob, node=node, bf16=self.precision == "bf16"
        )

    def critic_q(self, critic: ContinuousCritic, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """
        The critic's Q-values with its weights held constant: the gradient reaches the observations and actions only.

        :param critic: SB3's twin critic
        :param observations: flat states, shape (n, obs_dim)
        :param actions: scaled actions, shape (n, action_dim)
        :return: Q-values of every critic, shape (n, n_critics), in the products' dtype (float32 from the C++ passes)
        """
        if self.fused and fusable_critic(critic):
            return frozen_critic_q(critic, observations, actions, th.bfloat16 if self.precision == "bf16" else th.float32)
        constants = {name: param.detach() for name, param in critic.named_parameters()}
        with matmul_precision(self.precision, self.device):
            return th.cat(th.func.functional_call(critic, constants, (observations, actions)), dim=1)
