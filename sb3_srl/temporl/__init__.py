"""TempoRL (Biedenkapp et al., ICML 2021): SAC that also learns how many primitive steps to hold each action."""

from sb3_srl.temporl.buffers import SkipReplayBuffer, SkipSamples
from sb3_srl.temporl.policies import SkipNetwork
from sb3_srl.temporl.temporl import TempoRL, evaluate_own_repeats

__all__ = ["SkipNetwork", "SkipReplayBuffer", "SkipSamples", "TempoRL", "evaluate_own_repeats"]
