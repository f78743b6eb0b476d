"""
The Frequency-Averaged Score (FAS) for any SB3 model: the score, low-frequency execution
(:class:`SequenceVecWrapper`), evaluation, a training callback, plots, and the CLI ``python -m sb3_srl.fas``.
"""

from sb3_srl.fas.callbacks import FASEvalCallback
from sb3_srl.fas.evaluation import evaluate_fas, run_episodes
from sb3_srl.fas.score import DEFAULT_ASLS, FAS_CONSTANTS, FASResult, check_asls, fas, fas_constants
from sb3_srl.fas.sequence_wrapper import SequenceVecWrapper, uniform_steps

__all__ = [
    "DEFAULT_ASLS",
    "FAS_CONSTANTS",
    "FASEvalCallback",
    "FASResult",
    "SequenceVecWrapper",
    "check_asls",
    "evaluate_fas",
    "fas",
    "fas_constants",
    "run_episodes",
    "uniform_steps",
]
