"""Sequence Reinforcement Learning (SRL) for Stable-Baselines3."""

from sb3_srl.fas import (
    DEFAULT_ASLS,
    FAS_CONSTANTS,
    FASEvalCallback,
    FASResult,
    SequenceVecWrapper,
    evaluate_fas,
    fas,
    uniform_steps,
)
from sb3_srl.gpm import GPM
from sb3_srl.srl import SRL, DynamicsModel, DynamicsModelLearner, DynamicsModelTrainer, MlpSequencePolicy, SequenceReplayBuffer
from sb3_srl.temporl import TempoRL
from sb3_srl.version import __version__

__all__ = [
    "DEFAULT_ASLS",
    "FAS_CONSTANTS",
    "GPM",
    "SRL",
    "DynamicsModel",
    "DynamicsModelLearner",
    "DynamicsModelTrainer",
    "FASEvalCallback",
    "FASResult",
    "MlpSequencePolicy",
    "SequenceReplayBuffer",
    "SequenceVecWrapper",
    "TempoRL",
    "__version__",
    "evaluate_fas",
    "fas",
    "uniform_steps",
]
