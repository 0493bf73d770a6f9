"""The throughput module on a tiny problem: the analytic FLOP count and the report's fields."""

from __future__ import annotations

import pytest
import torch as th

from benchmarks.studies.throughput import PlannerConfig, build_planner, planner_flops

TINY = PlannerConfig(state_dim=2, action_dim=1, ensemble_size=2, hidden=(8,), reward_hidden=(4,),
                     n_candidates=8, top_k=2, horizon=2, n_iterations=1)  # fmt: skip


def test_flop_count_hand_computed() -> None:
    _, flops = build_planner(TINY, th.device("cpu"))
    ensemble = 2 * 2 * (3 * 8 + 8 * 4)  # 2 FLOPs per MAC x members x (in 3 -> 8 -> mean and logvar of 2)
    reward = 2 * (3 * 4 + 4 * 1)
    assert flops == 1 * 2 * 8 * (ensemble + reward)  # iterations x horizon x rows x per-row FLOPs


@pytest.mark.parametrize("matmul_dtype", [None, "bfloat16"])
def test_planner_flops_fields(matmul_dtype) -> None:
    from dataclasses import replace

    result = planner_flops(replace(TINY, matmul_dtype=matmul_dtype), repeats=2)
    assert result["config"]["matmul_dtype"] == matmul_dtype
    assert len(result["times_s"]) == 2 and len(result["share_per_call"]) == 2
    assert result["flops_best"] >= result["flops_median"] > 0 and result["share_median"] > 0
    assert result["warmup_s"] > 0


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


def test_member_fixed_flop_count_hand_computed() -> None:
    from dataclasses import replace

    config = replace(TINY, propagation="mean", n_particles=4, reward_next_state=True)
    _, flops = build_planner(config, th.device("cpu"))
    # 8 candidates x 4 particles = 32 rows, 16 per member; each member on its own rows, the mean head only
    # (2 outputs), then every member on the 8 probe rows with the full head (4 outputs).
    particles = 2 * 2 * 16 * (3 * 8 + 8 * 2)
    probe = 2 * 2 * 8 * (3 * 8 + 8 * 4)
    reward = 2 * 32 * (5 * 4 + 4 * 1)  # inputs s, a, s'
    assert flops == 1 * 2 * (particles + probe + reward)


@pytest.fixture
def one_thread(threads):
    """One torch thread, as the benchmark jobs and the harness's decision timings run."""
    threads(1)


def test_a_decisions_flops_are_those_of_its_models_at_the_planners_sizes(one_thread) -> None:
    from benchmarks.studies.agent_timing import benchmark_agent
    from benchmarks.studies.matmul_floor import recorded_products

    policy, obs, env = benchmark_agent("aif", "half_cheetah_run", "test", "cpu")
    env.close()
    planner, ensemble = policy.planner, policy.ensemble
    rows = planner.n_candidates * policy.n_particles  # member-mean particles, n_particles / E per member
    # Per imagined step: each member's mean head on its own particles, every member (full head) on one
    # probe row per candidate, and the reward model on every particle's (s, a, s').
    step = (
        ensemble.matmul_flops(rows // ensemble.n_members, mean_only=True)
        + ensemble.matmul_flops(planner.n_candidates)
        + policy.reward_model.matmul_flops(rows)
    )
    assert policy.objective.uses_members and policy.propagation == "mean"
    flops = sum(p.flops for p in recorded_products(policy, obs))
    assert flops == planner.n_iterations * planner.horizon * step


def test_the_recorded_products_of_a_plan_are_those_flopcountermode_counts(one_thread) -> None:
    from torch.utils.flop_counter import FlopCounterMode

    from benchmarks.studies.agent_timing import benchmark_agent
    from benchmarks.studies.matmul_floor import recorded_products

    policy, obs, env = benchmark_agent("aif", "half_cheetah_run", "test", "cpu")
    env.close()
    products = recorded_products(policy, obs)
    with FlopCounterMode(display=False) as counter:  # the same eager plan, counted by torch
        policy.plan(obs)
    assert sum(p.flops for p in products) == counter.get_total_flops()
    # The ensemble's layers are batched over its members, the reward model's are nn.Linear's.
    assert {len(p.a_shape) for p in products} == {2, 3}
    assert policy.compiled_rollout is None


def test_a_recorded_product_keeps_its_factors_shapes_and_strides() -> None:
    from benchmarks.studies.matmul_floor import _Recorder, floor_seconds

    layer, x, w = th.nn.Linear(4, 5), th.randn(3, 4), th.randn(2, 4, 6)
    with _Recorder() as recorder:
        layer(x)  # addmm(bias, x, weight.T)
        th.bmm(w.transpose(1, 2), th.randn(2, 4, 7))
    linear, batched = recorder.products
    assert (linear.a_shape, linear.b_shape, linear.b_stride) == ((3, 4), (4, 5), (1, 4))
    assert (batched.a_shape, batched.a_stride, batched.b_shape) == ((2, 6, 4), (24, 1, 6), (2, 4, 7))
    assert linear.flops == 2 * 3 * 4 * 5 and batched.flops == 2 * 2 * 6 * 4 * 7
    assert floor_seconds(recorder.products, repeats=2) > 0


def test_a_compiled_decisions_kernel_profile_names_its_matmuls_and_fused_kernels(one_thread) -> None:
    from benchmarks.studies.throughput import profile_decision

    result = profile_decision("aif", "mountain_car", profile="test", plans=2, rows=200)
    assert "aoti_torch_cpu_bmm_out" in result["table"] and "cpp_fused" in result["table"]
    assert 0 < result["matmul_share"] < 1


def test_a_first_plan_compiles_into_the_cache_folder_it_is_given(tmp_path) -> None:
    # The study's cold compile runs in a fresh process with an empty cache folder: that process must use
    # it (its graph file lands there), and an eager first plan must leave it empty.
    from aif_core.precompiled import PRECOMPILED_DIR
    from benchmarks.studies.agent_timing import first_plan

    eager, compiled = tmp_path / "eager", tmp_path / "compiled"
    assert first_plan("aif", "mountain_car", "test", compiled=False, cache_dir=str(eager)) > 0
    assert not eager.exists() or not list(eager.rglob("*.bin"))
    assert first_plan("aif", "mountain_car", "test", cache_dir=str(compiled)) > 0
    assert len(list((compiled / PRECOMPILED_DIR).glob("*.bin"))) == 1


def test_decision_times_compare_eager_and_compiled_plans_of_a_benchmark_agent(one_thread) -> None:
    from benchmarks.studies.throughput import decision_times

    result = decision_times("aif", "mountain_car", profile="test", plans=2)
    assert result["fallback_reason"] is None
    assert result["eager_ms"] > 0 and result["compiled_ms"] > 0 and result["compile_s"] >= 0
    assert result["warm_start_s"] > 0  # a fresh process's first compiled plan answered
    assert result["speedup"] == result["eager_ms"] / result["compiled_ms"]
    assert result["flops"] > 0 and result["peak_flops"] > 0
    assert (
        result["compiled_peak_share"]
        == result["flops"] / (result["compiled_ms"] / 1e3) / result["peak_flops"]
    )
    assert (
        result["bfloat16_ms"] > 0 and result["bfloat16_speedup"] == result["eager_ms"] / result["bfloat16_ms"]
    )
    saved = result["eager_ms"] - result["compiled_ms"]
    assert (result["break_even_plans"] is None) == (saved <= 0)
    # The products alone are a part of the eager plan, with the same count of FLOPs.
    assert 0 < result["floor_ms"] < result["eager_ms"]
    assert result["floor_peak_share"] == result["flops"] / (result["floor_ms"] / 1e3) / result["peak_flops"]


def test_decision_parts_split_an_aif_decision_into_particles_reward_and_probe(one_thread) -> None:
    from benchmarks.studies.throughput import decision_parts

    result = decision_parts("aif", "half_cheetah_run", profile="test", plans=3)
    parts = result["particles_ms"] + result["reward_ms"] + result["probe_ms"]
    assert abs(parts - result["full_ms"]) < 1e-6 * result["full_ms"]
    assert result["particles_ms"] > 0 and result["full_ms"] > 0
    assert result["activation"] == "SiLU" and result["activation_ms"] < result["full_ms"]


def test_baseline_times_run_both_checkouts_in_workers_and_report_the_speedups() -> None:
    from benchmarks.harness.runners import REPO
    from benchmarks.studies.throughput import baseline_times
    from benchmarks.studies.throughput_report import baseline_lines

    # This checkout as its own baseline: its workers build the same agent and plan as this process does.
    result = baseline_times("aif", "mountain_car", REPO, profile="test", plans=2)
    assert result["baseline_ms"] > 0 and result["eager_ms"] > 0 and result["compiled_ms"] > 0
    assert result["eager_vs_baseline"] == result["baseline_ms"] / result["eager_ms"]
    assert result["compiled_vs_baseline"] == result["baseline_ms"] / result["compiled_ms"]
    base = dict(commit=dict(commit="0" * 40, dirty=False), agents=[result])
    page = "\n".join(baseline_lines(dict(agents=[], baseline=base)))
    assert "Against `000000000000`" in page and f"{result['baseline_ms']:.1f}" in page
    assert baseline_lines(dict(agents=[])) == []  # no baseline, no section


def test_bfloat16_planner_forms_are_left_out_where_bfloat16_matmuls_are_slower() -> None:
    from benchmarks.studies.throughput import PLANNER_FORMS, planner_forms

    forms, skipped = planner_forms(peak_flops=90e9, peak_bfloat16_flops=300e9)
    assert forms == PLANNER_FORMS and skipped == []
    forms, skipped = planner_forms(peak_flops=90e9, peak_bfloat16_flops=3e9)
    assert skipped == [label for label in PLANNER_FORMS if "bfloat16" in label] and len(skipped) == 2
    assert all(config.matmul_dtype is None for config, _ in forms.values()) and len(forms) == 3


def test_the_peak_stops_repeating_once_its_time_is_spent() -> None:
    from benchmarks.studies.throughput import peak_matmul_flops

    once = peak_matmul_flops(n=64, repeats=5, max_s=0.0)  # one timed call: its best is its median
    assert once["best_s"] == once["median_s"] and once["flops"] == 2 * 64**3 / once["best_s"]
    many = peak_matmul_flops(n=64, repeats=5, max_s=60.0)
    assert many["best_s"] <= many["median_s"] and many["flops"] > 0
