"""The exploration validation's gain-range study: nearest distances by brute force, and a tiny run."""

from __future__ import annotations

import json
import math

import torch as th

from benchmarks.studies.gain_range import main, nearest_distance


def test_nearest_distance_matches_brute_force_across_chunks() -> None:
    generator = th.Generator().manual_seed(0)
    queries, data = th.randn(37, 3, generator=generator), th.randn(20, 3, generator=generator)
    expected = th.tensor([min(float((q - d).norm()) for d in data) for q in queries])
    assert th.allclose(nearest_distance(queries, data, chunk=8), expected, atol=1e-5)
    # A query on a data row is at distance 0.
    assert float(nearest_distance(data[:1], data)[0]) < 1e-6


def test_main_on_the_test_profile(tmp_path) -> None:
    assert main(["--profile", "test", "--tasks", "cup_catch", "--seeds", "3", "--out", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "gain_range.json").read_text())
    (run,) = result["runs"]
    assert run["settings"]["task"] == "cup_catch" and run["settings"]["seed"] == 3
    # The test profile's Cup Catch: 40 raw steps, action repeat 4 -> 10 decisions an episode.
    assert run["n_planned"] == 10 and 0 <= run["n_novel"] <= 10 and run["n_familiar"] == 20
    for estimator in ("floor", "no_floor"):
        gain = run["gain"][estimator]
        assert 0 <= gain["familiar_median"] <= 1 + 1e-6
        if run["n_novel"]:
            assert 0 <= gain["novel_above_familiar"] <= 1
        else:
            assert math.isnan(gain["novel_median"])
    # The floor only adds variance to every member, so it can only lower the gain.
    assert run["gain"]["floor"]["familiar_median"] <= run["gain"]["no_floor"]["familiar_median"] + 1e-6
    assert "| cup_catch | 3 |" in (tmp_path / "gain_range.md").read_text()
