from sb3_aif.chi.chi import CHI
from sb3_aif.chi.policies import CHIPolicy, MlpPolicy

__all__ = ["CHI", "CHIPolicy", "MlpPolicy"]
