"""Claim 5's diagnostic: rank correlation, the gain split by dimensions, and a tiny run of the experiment."""

from __future__ import annotations

import math

import numpy as np
import torch as th

from aif_core import Objective
from benchmarks.studies.ig_dimensions import gain_by_dimensions, main, rank_correlation


def test_rank_correlation_matches_the_closed_form() -> None:
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=50), rng.normal(size=50)
    # Without ties Spearman's rho is 1 - 6 sum d^2 / (n (n^2 - 1)), d the rank differences.
    d = x.argsort().argsort() - y.argsort().argsort()
    expected = 1 - 6 * np.sum(d**2) / (50 * (50**2 - 1))
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(y)), expected, rel_tol=1e-9)
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(np.exp(x))), 1.0)
    assert math.isclose(rank_correlation(th.tensor(x), th.tensor(-x)), -1.0)


def test_gain_by_dimensions_separates_torso_from_body() -> None:
    # Three members that agree on (x, y) and disagree by 3 units on one body dimension.
    mean = th.zeros(3, 4, 5)
    mean[:, :, 3] = th.tensor([-3.0, 0.0, 3.0])[:, None]
    logvar = th.full_like(mean, math.log(0.01))
    gains = gain_by_dimensions(Objective("info", ig_variance_floor=0.3), mean, logvar)
    assert th.allclose(gains["xy"], th.zeros(4), atol=1e-6)
    assert (gains["body"] > 0.9 * math.log(3)).all()
    # The gain of all dimensions is the body's here: the torso adds no disagreement.
    assert th.allclose(gains["all"], gains["body"])


def test_main_on_the_test_profile(tmp_path) -> None:
    import json

    argv = ["--episodes", "2", "--holdout-episodes", "1", "--candidates", "20", "--seeds", "3", "4"]
    assert main([*argv, "--profile", "test", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "ig_dimensions.json").read_text())
    assert [r["settings"]["seed"] for r in result["runs"]] == [3, 4]
    for run in result["runs"]:
        gains, ln_e = run["held_out_gain_median"], run["ln_members"]
        assert set(gains) == {"xy", "body", "all"}
        assert all(0 <= g <= ln_e + 1e-6 for g in gains.values())
        candidates = run["candidates"]
        assert all(-1 <= candidates[k] <= 1 for k in ("gain_vs_displacement", "gain_vs_effort"))
        assert candidates["displacement_all"] > 0 and candidates["displacement_top_gain"] > 0
        assert run["fit"]["n_transitions"] > 0
    text = (tmp_path / "ig_dimensions.md").read_text()
    assert "| seed | 3 | 4 |" in text and "torso (x, y) alone" in text
