"""TorchRL adapters of the active-inference agents (Tschantz 2022, ch. 3 and 6.2).

All mathematics lives in :mod:`aif_core`; this package maps it onto TensorDicts, TorchRL specs, planners
and losses. It does not import Stable-Baselines3.
"""

from torchrl_aif.envs import AIFModelEnv
from torchrl_aif.losses import EFELoss, EnsembleModelLoss, PlanDistillationLoss
from torchrl_aif.planners import EFEPlanner
from torchrl_aif.world_model import EnsembleWorldModel

__all__ = [
    "AIFModelEnv",
    "EFELoss",
    "EFEPlanner",
    "EnsembleModelLoss",
    "EnsembleWorldModel",
    "PlanDistillationLoss",
]
