"""Argument and input checks every adapter shares: a ``ValueError`` naming what is wrong before any damage,
or a warning for a legal setting that cannot do what it is usually meant to.

The SB3 algorithms and policies, :class:`torchrl_aif.EFEPlanner` and :class:`torchrl_aif.EFELoss` call
these, so a bad value gets the same message whichever framework it is given to.
"""

from __future__ import annotations

import math
import numbers
import warnings

import torch as th

from aif_core.objectives import Objective


def check_int(name: str, value: object, minimum: int = 1) -> int:
    """``value`` as an int, or ``ValueError`` unless it is an integer >= ``minimum`` (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive(name: str, value: object) -> float:
    """``value`` as a float, or ``ValueError`` unless it is a finite number > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 < value < math.inf:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def check_nonnegative(name: str, value: object) -> float:
    """``value`` as a float, or ``ValueError`` unless it is a finite number >= 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 <= value < math.inf:
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


def check_fraction(name: str, value: object) -> float:
    """``value`` as a float, or ``ValueError`` unless it is a number in [0, 1)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0 <= value < 1:
        raise ValueError(f"{name} must be a number in [0, 1), got {value!r}")
    return float(value)


def check_tolerance(name: str, value: float | None) -> float | None:
    """An early-stopping tolerance: None (off) or a finite number > 0 (``ValueError`` otherwise)."""
    return None if value is None else check_positive(f"{name} (or None)", value)


def check_planning(
    n_particles: int | None, kl_tol: float | None = None, std_tol: float | None = None
) -> None:
    """The particle count (None: one per member, resolved with the ensemble) and early-stopping tolerances
    of a planner (SB3 policies and ``EFEPlanner``)."""
    if n_particles is not None:
        check_int("n_particles", n_particles)
    check_tolerance("kl_tol", kl_tol)
    check_tolerance("std_tol", std_tol)


def warn_pointless(objective: Objective, ensemble_size: int, n_epochs: int | None = None) -> None:
    """Warn about legal settings that silently switch a part of the agent off.

    :param objective: the scoring objective.
    :param ensemble_size: members E of the transition ensemble.
    :param n_epochs: training epochs per model fit, where the adapter has such an argument.
    """
    if ensemble_size == 1 and objective.uses_members and objective.name != "variance":
        warnings.warn(
            f"ensemble_size=1 with objective {objective.name!r}: one member cannot disagree with itself, so "
            "the information gain is always 0; use ensemble_size >= 2 to explore",
            UserWarning,
            stacklevel=3,
        )
    if objective.info_weight < 0 and objective.name in ("feef", "efe", "info", "variance"):
        warnings.warn(
            f"info_weight={objective.info_weight} < 0 penalises the epistemic value: plans avoid what the "
            "model does not know instead of exploring it",
            UserWarning,
            stacklevel=3,
        )
    if n_epochs == 0:
        warnings.warn(
            "n_epochs=0: the models are never trained, so every plan is made with random weights",
            UserWarning,
            stacklevel=3,
        )


def check_finite_observation(observation: th.Tensor, what: str = "observation") -> None:
    """``ValueError`` naming ``what`` and the batch rows when a (..., S) observation holds NaN or inf.

    Planning from a non-finite state would score every candidate NaN and return an arbitrary action.
    """
    bad = ~th.isfinite(observation).reshape(-1, observation.shape[-1] if observation.dim() else 1).all(-1)
    if bool(bad.any()):
        rows = bad.nonzero().squeeze(1).tolist()
        raise ValueError(f"non-finite {what} (NaN or inf) at batch index {rows}; cannot plan from it")


def warn_non_finite_scores(best_score: th.Tensor) -> None:
    """Warn (once per call site, Python's default) when a plan's best score is not finite: every candidate
    then had the same weight and the plan is arbitrary. Skipped states (NaN by design) are excluded by the
    caller."""
    if not bool(th.isfinite(best_score).all()):
        warnings.warn(
            "a plan's best score is NaN or inf: every candidate scored non-finite, so the action is "
            "arbitrary; check the reward scale, preferred_reward and the models' training data",
            RuntimeWarning,
            stacklevel=3,
        )
