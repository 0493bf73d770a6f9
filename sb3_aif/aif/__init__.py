from sb3_aif.aif.aif import AIF
from sb3_aif.aif.policies import AIFPolicy, MlpPolicy

__all__ = ["AIF", "AIFPolicy", "MlpPolicy"]
