from sb3_srl.srl.policies import MlpSequencePolicy, SequenceActor, SequencePolicy
from sb3_srl.srl.srl import SRL

__all__ = ["SRL", "MlpSequencePolicy", "SequenceActor", "SequencePolicy"]
