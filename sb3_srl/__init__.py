"""Sequence Reinforcement Learning (SRL) for Stable-Baselines3."""

from sb3_srl.common.buffers import SequenceReplayBuffer
from sb3_srl.common.dynamics import DynamicsModel, DynamicsModelLearner
from sb3_srl.srl import SRL, MlpSequencePolicy
from sb3_srl.version import __version__

__all__ = [
    "SRL",
    "DynamicsModel",
    "DynamicsModelLearner",
    "MlpSequencePolicy",
    "SequenceReplayBuffer",
    "__version__",
]
