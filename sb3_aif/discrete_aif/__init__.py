from sb3_aif.discrete_aif.discrete_aif import DiscreteAIF
from sb3_aif.discrete_aif.policies import DiscreteAIFPolicy

__all__ = ["DiscreteAIF", "DiscreteAIFPolicy"]
