"""GPM, the Generative Planning Method (Zhang et al., ICLR 2022): the SRL paper's main-text comparison."""

from sb3_srl.gpm.gpm import GPM, evaluate_own_replanning
from sb3_srl.gpm.policies import GPMPolicy, MlpGPMPolicy, PrefixCritic

__all__ = ["GPM", "GPMPolicy", "MlpGPMPolicy", "PrefixCritic", "evaluate_own_replanning"]
