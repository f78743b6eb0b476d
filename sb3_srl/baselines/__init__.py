"""
Baselines that SRL is compared with, as policy-like objects that :func:`~sb3_srl.fas.evaluate_fas`
and ``python -m sb3_srl.fas`` take:

- :class:`OnlinePlanningPolicy`: model-based online planning with SRL's own learned model;
- chunked SAC (action chunking): :class:`ChunkReplayBuffer` to train SB3 SAC on whole J-action chunks
  through :class:`~sb3_srl.fas.SequenceVecWrapper`, and :class:`ChunkedPolicy` to act.

SAC-J needs no code of its own: SB3 SAC trained through ``SequenceVecWrapper(venv, steps_per_decision=J, mode="repeat")``;
SAC-R (randomized frame-skipping) is SB3 SAC trained through :class:`RandomFrameSkip`.
:class:`MixedPrecisionSAC` is SB3 SAC with SRL's ``precision`` option, for comparisons at equal precision.
:class:`TempoRL` is SAC that also learns how many steps to hold each action (Biedenkapp et al., ICML 2021).
:class:`GPM` plans L actions from one state with a recurrent generator and a prefix critic, and replans when a
fresh plan is worth more (Zhang et al., ICLR 2022).
"""

from sb3_srl.baselines.chunked import ChunkedPolicy, ChunkReplayBuffer
from sb3_srl.baselines.frame_skip import RandomFrameSkip
from sb3_srl.baselines.gpm import GPM, GPMPolicy, evaluate_own_replanning
from sb3_srl.baselines.planning import OnlinePlanningPolicy
from sb3_srl.baselines.sac import MixedPrecisionSAC, MixedPrecisionSACPolicy
from sb3_srl.baselines.temporl import SkipReplayBuffer, TempoRL, evaluate_own_repeats

__all__ = [
    "GPM",
    "ChunkReplayBuffer",
    "ChunkedPolicy",
    "GPMPolicy",
    "MixedPrecisionSAC",
    "MixedPrecisionSACPolicy",
    "OnlinePlanningPolicy",
    "RandomFrameSkip",
    "SkipReplayBuffer",
    "TempoRL",
    "evaluate_own_repeats",
    "evaluate_own_replanning",
]
