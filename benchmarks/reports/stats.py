"""Aggregate statistics over seeds: mean and std, and rliable's IQM and mean with stratified-bootstrap
intervals (Agarwal et al. 2021, *Deep RL at the edge of the statistical precipice*).

With n seeds a bootstrap has only C(2n - 1, n) distinct resamples (10 for 3 seeds, 126 for 5), and the
IQM of fewer than 4 values is their mean, so every interval is reported with its n.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics

#: Bootstrap resamples of every interval; the generator is seeded so reports are reproducible.
BOOTSTRAP_REPS = 2000


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for a single value)."""
    x = np.asarray(values, dtype=np.float64)
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0


@dataclass(frozen=True)
class Interval:
    """A point estimate over seeds with its 95% interval, and the number of seeds behind it."""

    estimate: float
    low: float
    high: float
    n: int

    def __str__(self) -> str:
        return f"{self.estimate:.2f} [{self.low:.2f}, {self.high:.2f}] (n={self.n})"


def interval(values: Sequence[float], statistic: str = "iqm", seed: int = 0) -> Interval:
    """rliable's point estimate and 95% percentile interval of a stratified bootstrap over the seeds.

    :param values: one value per seed (a single task, so the strata are that task's runs).
    :param statistic: ``"iqm"`` (interquartile mean) or ``"mean"``.
    :param seed: seed of the resampling generator.
    """
    aggregate = {"iqm": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}[statistic]
    scores = {"x": np.asarray(values, dtype=np.float64).reshape(-1, 1)}  # (runs, tasks)
    # rliable's StratifiedBootstrap draws its resamples from numpy's global generator whatever random_state
    # says, so the interval depended on what had used that generator before: seed it for the call, then
    # restore it.
    global_state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            # rliable hands arch a RandomState, which arch deprecates; the numbers are the same.
            warnings.simplefilter("ignore", FutureWarning)
            point, bounds = rly.get_interval_estimates(
                scores,
                lambda x: np.array([aggregate(x)]),
                reps=BOOTSTRAP_REPS,
                random_state=np.random.RandomState(seed),
            )
    finally:
        np.random.set_state(global_state)
    return Interval(float(point["x"][0]), float(bounds["x"][0, 0]), float(bounds["x"][1, 0]), len(values))
