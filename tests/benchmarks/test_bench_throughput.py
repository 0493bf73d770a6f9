"""The throughput module on a tiny problem: the analytic FLOP count and the report's fields."""

from __future__ import annotations

import torch as th

from benchmarks.throughput import PlannerConfig, build_planner, planner_flops

TINY = PlannerConfig(state_dim=2, action_dim=1, ensemble_size=2, hidden=(8,), reward_hidden=(4,),
                     n_candidates=8, top_k=2, horizon=2, n_iterations=1)  # fmt: skip


def test_flop_count_hand_computed() -> None:
    _, flops = build_planner(TINY, th.device("cpu"))
    ensemble = 2 * 2 * (3 * 8 + 8 * 4)  # 2 FLOPs per MAC x members x (in 3 -> 8 -> mean and logvar of 2)
    reward = 2 * (3 * 4 + 4 * 1)
    assert flops == 1 * 2 * 8 * (ensemble + reward)  # iterations x horizon x rows x per-row FLOPs


def test_planner_flops_fields() -> None:
    result = planner_flops(TINY, repeats=2)
    assert len(result["times_s"]) == 2 and len(result["share_per_call"]) == 2
    assert result["flops_best"] >= result["flops_median"] > 0 and result["share_median"] > 0


def test_throughput_suite_test_profile(tmp_path) -> None:
    import json

    from benchmarks.__main__ import main

    assert main(["run", "--suite", "throughput", "--profile", "test", "--results-dir", str(tmp_path)]) == 0
    result = json.loads((tmp_path / "throughput" / "test" / "steps.json").read_text())
    assert [r["algorithm"] for r in result["steps"]] == ["aif", "chi", "sac"]
    assert all(r["steps"] > 0 and r["steps_per_s"] > 0 for r in result["steps"])
    planners = result["torchrl_planners"]
    assert planners["available"] is False and planners["reason"] or planners["efe_planner_s"] > 0
    assert "steps / s" in (tmp_path / "throughput" / "test" / "steps.md").read_text()
