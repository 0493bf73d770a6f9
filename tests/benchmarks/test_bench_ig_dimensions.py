"""Claim 5's diagnostic: the gain split by dimensions, open-loop displacements, and a tiny run of the
experiment."""

from __future__ import annotations

import math

import torch as th

from aif_core import Objective
from benchmarks.studies.ig_dimensions import gain_by_dimensions, main, real_displacement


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
    # The split is the same for the place agent, whose objective restricts its own gain to (x, y).
    placed = gain_by_dimensions(Objective("info", ig_variance_floor=0.3, ig_dims=(0, 1)), mean, logvar)
    assert all(th.equal(placed[k], gains[k]) for k in gains)


def test_real_displacement_repeats_and_tells_sequences_apart() -> None:
    from benchmarks.suites.profiles import PROFILES
    from benchmarks.suites.tasks import TASKS, make_env

    env = make_env(TASKS["ant_maze"], PROFILES["test"].settings("ant_maze"))
    generator = th.Generator().manual_seed(0)
    actions = th.rand(3, 4, env.action_space.shape[0], generator=generator) * 2 - 1
    actions[1] = actions[0]
    moved = real_displacement(env, actions, seed=7)
    env.close()
    # Each sequence starts from the same reset, so equal sequences move the torso equally, others not.
    assert moved[0] == moved[1] and moved[0] != moved[2]
    assert (moved > 0).all()


def test_main_on_the_test_profile(tmp_path) -> None:
    import json

    argv = ["--episodes", "2", "--holdout-episodes", "1", "--candidates", "20", "--seeds", "3", "4"]
    assert main([*argv, "--profile", "test", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "ig_dimensions.json").read_text())
    settings = [r["settings"] for r in result["runs"]]
    assert [(s["algorithm"], s["seed"]) for s in settings] == [
        ("aif-info", 3),
        ("aif-info", 4),
        ("aif-info-place", 3),
        ("aif-info-place", 4),
    ]
    assert [s["ig_dims"] for s in settings] == [None, None, [0, 1], [0, 1]]
    for run in result["runs"]:
        gains, ln_e = run["held_out_gain_median"], run["ln_members"]
        assert set(gains) == {"xy", "body", "all"}
        assert all(0 <= g <= ln_e + 1e-6 for g in gains.values())
        candidates = run["candidates"]
        correlations = [k for k in candidates if "_vs_" in k]
        assert len(correlations) == 4 and all(-1 <= candidates[k] <= 1 for k in correlations)
        assert all(candidates[k] > 0 for k in candidates if "displacement_" in k and "_vs_" not in k)
        assert candidates["real_displacement_max"] >= candidates["real_displacement_top_gain"]
        assert run["fit"]["n_transitions"] > 0
    text = (tmp_path / "ig_dimensions.md").read_text()
    assert "| agent, seed | aif-info, 3 | aif-info, 4 | aif-info-place, 3 |" in text
    assert "torso (x, y) alone" in text and "real displacement" in text
