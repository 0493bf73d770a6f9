"""Aggregate statistics over seeds, numpy only: mean and std, interquartile mean, bootstrap interval."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np


def mean_std(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (ddof 1; 0 for a single value)."""
    x = np.asarray(values, dtype=np.float64)
    return float(x.mean()), float(x.std(ddof=1)) if x.size > 1 else 0.0


def iqm(values: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray | float:
    """Interquartile mean: the mean after cutting floor(n / 4) values from each end (rliable's
    definition, ``scipy.stats.trim_mean(x, 0.25)``). With fewer than 4 values it is the mean."""
    x = np.sort(np.asarray(values, dtype=np.float64), axis=axis)
    n = x.shape[axis]
    cut = n // 4
    result = np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)
    return float(result) if np.ndim(result) == 0 else result


def bootstrap_ci(
    values: Sequence[float],
    statistic: Callable[..., np.ndarray | float] = iqm,
    n_resamples: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile bootstrap interval of ``statistic`` over resamples (with replacement) of the seeds.

    :param values: one value per seed.
    :param statistic: vectorised statistic taking ``axis=-1``.
    :param n_resamples: bootstrap resamples.
    :param confidence: coverage of the interval.
    :param seed: seed of the resampling generator, so reports are reproducible.
    """
    x = np.asarray(values, dtype=np.float64)
    rng = np.random.default_rng(seed)
    resamples = x[rng.integers(0, x.size, size=(n_resamples, x.size))]
    stats = np.asarray(statistic(resamples, axis=-1))
    alpha = (1.0 - confidence) / 2
    low, high = np.quantile(stats, [alpha, 1.0 - alpha])
    return float(low), float(high)
