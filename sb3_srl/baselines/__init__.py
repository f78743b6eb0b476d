"""
Baselines that SRL is compared with, as policy-like objects that :func:`~sb3_srl.fas.evaluate_fas`
and ``python -m sb3_srl.fas`` take:

- :class:`OnlinePlanningPolicy`: model-based online planning with SRL's own learned model;
- chunked SAC (action chunking): :class:`ChunkReplayBuffer` to train SB3 SAC on whole J-action chunks
  through :class:`~sb3_srl.fas.SequenceVecWrapper`, and :class:`ChunkedPolicy` to act.

SAC-J needs no code of its own: SB3 SAC trained through ``SequenceVecWrapper(venv, steps_per_decision=J, mode="repeat")``;
SAC-R (randomized frame-skipping) is SB3 SAC trained through :class:`RandomFrameSkip`.
:class:`MixedPrecisionSAC` is SB3 SAC with SRL's ``precision`` option, for comparisons at equal precision.
The comparisons that are algorithms of their own have their folders beside SRL's: :class:`sb3_srl.TempoRL`
(``sb3_srl/temporl/``) and :class:`sb3_srl.GPM` (``sb3_srl/gpm/``).
"""

from sb3_srl.baselines.chunked import ChunkReplayBuffer
from sb3_srl.baselines.frame_skip import RandomFrameSkip
from sb3_srl.baselines.planning import OnlinePlanningPolicy
from sb3_srl.baselines.sac import MixedPrecisionSAC, MixedPrecisionSACPolicy
from sb3_srl.common.chunks import ChunkedPolicy

__all__ = [
    "ChunkReplayBuffer",
    "ChunkedPolicy",
    "MixedPrecisionSAC",
    "MixedPrecisionSACPolicy",
    "OnlinePlanningPolicy",
    "RandomFrameSkip",
]
