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
