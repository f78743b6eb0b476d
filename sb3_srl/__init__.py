"""Sequence Reinforcement Learning (SRL) for Stable-Baselines3."""

from sb3_srl.common.buffers import SequenceReplayBuffer
from sb3_srl.common.callbacks import FASEvalCallback
from sb3_srl.common.dynamics import DynamicsModel, DynamicsModelLearner
from sb3_srl.common.fas import DEFAULT_ASLS, FAS_CONSTANTS, FASResult, evaluate_fas, fas
from sb3_srl.common.sequence_wrapper import SequenceVecWrapper, uniform_steps
from sb3_srl.srl import SRL, MlpSequencePolicy
from sb3_srl.version import __version__

__all__ = [
    "DEFAULT_ASLS",
    "FAS_CONSTANTS",
    "SRL",
    "DynamicsModel",
    "DynamicsModelLearner",
    "FASEvalCallback",
    "FASResult",
    "MlpSequencePolicy",
    "SequenceReplayBuffer",
    "SequenceVecWrapper",
    "__version__",
    "evaluate_fas",
    "fas",
    "uniform_steps",
]
