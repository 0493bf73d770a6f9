"""TorchRL losses of the active-inference agents: one loss per module, TorchRL style."""

from torchrl_aif.losses.efe import EFELoss
from torchrl_aif.losses.ensemble_model import EnsembleModelLoss
from torchrl_aif.losses.plan_distillation import PlanDistillationLoss

__all__ = ["EFELoss", "EnsembleModelLoss", "PlanDistillationLoss"]
