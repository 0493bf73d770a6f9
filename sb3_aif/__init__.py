"""Active inference and control as hybrid inference for Stable-Baselines3.

Importing the package registers its tasks with gymnasium (ids in the docs' tasks guide).
"""

from sb3_aif.aif import AIF
from sb3_aif.chi import CHI
from sb3_aif.discrete_aif import DiscreteAIF
from sb3_aif.envs import register_envs

register_envs()

__all__ = ["AIF", "CHI", "DiscreteAIF", "register_envs"]
