"""SRL: the algorithm, its GRU sequence policy, its replay buffer, rollout and dynamics model."""

from sb3_srl.srl.buffers import SequenceReplayBuffer, SequenceReplayBufferSamples
from sb3_srl.srl.dynamics import DynamicsModel, DynamicsModelLearner, DynamicsModelTrainer
from sb3_srl.srl.policies import MlpSequencePolicy, SequenceActor, SequencePolicy
from sb3_srl.srl.srl import SRL

__all__ = [
    "SRL",
    "DynamicsModel",
    "DynamicsModelLearner",
    "DynamicsModelTrainer",
    "MlpSequencePolicy",
    "SequenceActor",
    "SequencePolicy",
    "SequenceReplayBuffer",
    "SequenceReplayBufferSamples",
]
