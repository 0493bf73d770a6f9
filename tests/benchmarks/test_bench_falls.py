"""The study of a run's falls (benchmarks.studies.falls): the fall, the noise floor, what moved."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.harness.store import JobRecords
from benchmarks.studies import falls


def test_largest_fall_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(50):
        values = rng.normal(size=int(rng.integers(2, 30)))
        fall, peak, trough = falls.largest_fall(values)
        brute = max(values[i] - values[j] for i in range(len(values)) for j in range(i, len(values)))
        assert fall == pytest.approx(brute)
        assert peak <= trough and values[peak] - values[trough] == pytest.approx(fall)
    assert falls.largest_fall(np.arange(5.0)) == (0.0, 0, 0)


def test_running_mean_and_residuals_by_hand():
    np.testing.assert_allclose(falls.running_mean(np.array([1.0, 2, 3, 4, 5, 6]), 5), [3.0, 4.0])
    returns = np.array([0.0, 0, 0, 9, 0, 0, 0])
    # Each return whose 3 neighbours lie in the run, minus their median: the spike stands out.
    np.testing.assert_allclose(falls.noise_residuals(returns, start=0, width=3), [0, 0, 9, 0, 0])


def test_noise_floor_scales_with_the_spread_and_grows_with_the_run():
    base = falls.noise_fall_quantile(1.0, 60, n_runs=300)
    assert falls.noise_fall_quantile(3.0, 60, n_runs=300) == pytest.approx(3 * base)
    assert falls.noise_fall_quantile(1.0, 200, n_runs=300) > base
    # For independent draws the fall of a 5-episode mean is a few of its standard errors, 1 / sqrt(5).
    assert 2 / np.sqrt(5) < base < 6 / np.sqrt(5)


def job(returns: np.ndarray, imagined: np.ndarray) -> JobRecords:
    start = dict(
        seed=3, task="t", algorithm="a", decisions_per_episode=10, commit={"commit": "x", "dirty": False},
        hyperparameters=dict(horizon=5, learning_starts=20),
    )  # fmt: skip
    episodes = [
        dict(episode=k + 1, **{"return": float(r)}, plan_best_score=float(5 * i), model_holdout_mse=0.1)
        for k, (r, i) in enumerate(zip(returns, imagined, strict=True))
    ]
    return JobRecords(Path("s/p/t/a/seed3.jsonl"), start, episodes, {"type": "done"})


def test_a_collapse_is_beyond_the_noise_and_a_noisy_plateau_is_not():
    rng = np.random.default_rng(1)
    plateau = 100 + rng.normal(0, 5, 100)
    quiet = falls.job_falls(job(plateau, plateau / 10))
    assert not quiet["beyond_noise"] and quiet["warm_up_episodes"] == 2
    assert quiet["noise_spread"] == pytest.approx(5, rel=0.35)

    collapsed = plateau.copy()
    collapsed[60:70] -= 80  # ten episodes of a worse gait, the model seeing it coming
    result = falls.job_falls(job(collapsed, collapsed / 10))
    assert result["beyond_noise"] and result["fall"] > 60
    # The peak is the best window before the drop (any of the plateau's), the trough inside it.
    assert result["peak_episode"] <= 61 and 65 <= result["trough_episode"] <= 71
    real, imagined = result["moved"]["real_per_decision"], result["moved"]["imagined_per_decision"]
    assert real[1] < real[0] - 5 and imagined[1] < imagined[0] - 1
    assert result["imagined_real_rank_correlation"] > 0.9
    assert result["moved"]["model_holdout_mse"] == pytest.approx([0.1, 0.1])
