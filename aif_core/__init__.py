"""Framework-free mathematics of the active-inference agents: imports torch only.

Both adapters, :mod:`sb3_aif` and :mod:`torchrl_aif`, use these pieces; neither re-derives a formula.
"""

from aif_core import discrete
from aif_core.compiled import CompiledRollout
from aif_core.ensemble import EnsembleLinear, GaussianEnsemble, Normalizer
from aif_core.objectives import (
    IG_ESTIMATORS,
    OBJECTIVES,
    Objective,
    efe_log_preference,
    ensemble_variance,
    feef_extrinsic_kl,
    information_gain,
    information_gain_from_variance,
    knn_information_gain,
)
from aif_core.planners import UPDATES, PlanResult, SequencePlanner, gaussian_kl, shift_plan
from aif_core.precision import MATMUL_DTYPES, check_matmul_dtype, matmul_precision
from aif_core.predictive_coding import HybridPredictiveCoding, Inference
from aif_core.reward import RewardFn, RewardModel
from aif_core.rollout import (
    SequenceScores,
    imagine_step,
    member_fixed_rollout,
    member_fixed_step,
    score_sequences,
)
from aif_core.training import (
    FitResult,
    bootstrap_indices,
    check_finite,
    ensemble_loss,
    fit_ensemble,
    fit_reward,
    gaussian_nll,
    reward_loss,
)

__all__ = [
    "IG_ESTIMATORS",
    "MATMUL_DTYPES",
    "OBJECTIVES",
    "UPDATES",
    "discrete",
    "CompiledRollout",
    "EnsembleLinear",
    "FitResult",
    "GaussianEnsemble",
    "HybridPredictiveCoding",
    "Inference",
    "Normalizer",
    "Objective",
    "PlanResult",
    "RewardFn",
    "RewardModel",
    "SequencePlanner",
    "SequenceScores",
    "bootstrap_indices",
    "check_finite",
    "check_matmul_dtype",
    "efe_log_preference",
    "ensemble_loss",
    "ensemble_variance",
    "feef_extrinsic_kl",
    "fit_ensemble",
    "fit_reward",
    "gaussian_kl",
    "gaussian_nll",
    "imagine_step",
    "information_gain",
    "information_gain_from_variance",
    "knn_information_gain",
    "matmul_precision",
    "member_fixed_rollout",
    "member_fixed_step",
    "reward_loss",
    "score_sequences",
    "shift_plan",
]
