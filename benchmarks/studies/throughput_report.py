"""The throughput measurement's markdown page (:mod:`benchmarks.studies.throughput` writes it)."""

from __future__ import annotations

from typing import Any

from benchmarks.harness.machine import describe_commit, describe_machine

#: Targets: planner FLOP/s against the peak, planning share of an acting step.
PEAK_TARGET, SHARE_TARGET = 0.70, 0.90

#: Target of a compiled benchmark decision at the cpu profile's sizes: its matmuls' FLOP/s against the
#: 1-thread fp32 peak.
DECISION_PEAK_TARGET = 0.60


def floor_lines(decisions: dict[str, Any]) -> list[str]:
    """The report's lines on each decision's matmul floor (none in a result written without it)."""
    agents = [d for d in decisions["agents"] if "floor_ms" in d]
    if not agents:
        return []
    lines = [
        "",
        "The plan's matmuls alone (recorded from an eager plan, replayed back to back at their shapes and "
        "strides, best of 10; `matmul_floor`): the floor of any plan of these sizes, and how far the "
        "compiled plan is above it.",
        "",
        "| agent | task | matmuls alone: ms / plan | their share of the 1-thread fp32 peak | "
        "compiled ms / plan | compiled / matmuls alone |",
        "|---|---|---|---|---|---|",
    ]
    for d in agents:
        lines.append(
            f"| {d['algorithm']} | {d['task']} | {d['floor_ms']:.1f} | {100 * d['floor_peak_share']:.0f}% | "
            f"{d['compiled_ms']:.1f} | {d['compiled_ms'] / d['floor_ms']:.2f} |"
        )
    return lines


def baseline_lines(decisions: dict[str, Any]) -> list[str]:
    """The report's lines on the decisions against a baseline checkout (none without one)."""
    if "baseline" not in decisions:
        return []
    base = decisions["baseline"]
    lines = [
        "",
        f"Against {describe_commit(base['commit'])} (the same agents in that checkout and in this "
        f"one, each in a "
        f"fresh worker process on 1 thread, median of {base['agents'][0]['plans']} plans interleaved one by "
        "one; target: compiled >= 2x the baseline's eager plans):",
        "",
        "| agent | task | baseline eager ms / plan | eager ms / plan | speedup | compiled ms / plan | "
        "speedup |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {d['algorithm']} | {d['task']} | {d['baseline_ms']:.1f} | {d['eager_ms']:.1f} | "
        f"{d['eager_vs_baseline']:.2f} | {d['compiled_ms']:.1f} | {d['compiled_vs_baseline']:.2f} |"
        for d in base["agents"]
    ]
    return lines


def markdown(result: dict[str, Any]) -> str:
    """The results as a short markdown page."""
    act, sac = result["acting"], result["sac"]
    c, a = next(iter(result["runs"][0]["planners"].values()))["config"], act["config"]
    lines = [
        "# Throughput",
        "",
        f"- date: {result['date']}; commit: {describe_commit(result['commit'])}",
        f"- machine: {describe_machine(result['machine'])}",
        f"- device: {result['device']}; load average (1, 5, 15 min) before the run: {result['load_average']}",
        "",
        "| torch threads | peak fp32 matmul (best) | planner | planner (median call) | planner / best peak | "
        "planner / peak around each call, median (target >= 70%) |",
        "|---|---|---|---|---|---|",
    ]
    for run in result["runs"]:
        peak = run["peak"]
        for label, plan in run["planners"].items():
            calls = ", ".join(f"{100 * x:.0f}%" for x in plan["share_per_call"])
            lines.append(
                f"| {run['threads']} | {peak['flops'] / 1e9:.1f} GFLOP/s | {label} | "
                f"{plan['flops_median'] / 1e9:.1f} GFLOP/s "
                f"({plan['median_s']:.1f} s per plan, {plan['matmul_flops_per_plan'] / 1e9:.0f} GFLOP; "
                f"warm-up {plan['warmup_s']:.0f} s) | "
                f"{100 * plan['flops_median'] / peak['flops']:.0f}% "
                f"(best call {100 * plan['flops_best'] / peak['flops']:.0f}%) | "
                f"{100 * plan['share_median']:.0f}% (calls: {calls}) |"
            )
    bf16 = [
        f"{r['peak_bfloat16']['flops'] / 1e9:.3g} GFLOP/s at {r['threads']} thread(s)" for r in result["runs"]
    ]
    lines += [
        "",
        "The bfloat16 form counts the same FLOPs against the fp32 peak, as the target is stated; the peak of "
        f"bfloat16 matmuls (th.mm of 2048^2) is {', '.join(bf16)}.",
    ]
    lines += [
        f"Not timed at {r['threads']} thread(s), whose bfloat16 peak is below the fp32 one (no native "
        f"bfloat16 matmuls): {'; '.join(r['skipped'])}."
        for r in result["runs"]
        if r.get("skipped")
    ]
    decisions = result["decisions"]
    lines += [
        "",
        f"## Decisions at the cpu profile's sizes ({decisions['threads']} thread(s), median of "
        f"{decisions['agents'][0]['plans']} interleaved plans each)",
        "",
        "| agent | task | GFLOP / plan | eager ms / plan | compiled ms / plan | speedup | compiled: share of "
        f"the 1-thread fp32 peak (target >= {100 * DECISION_PEAK_TARGET:.0f}%) | compile s (cold caches) | "
        "pays off after | first plan of a fresh process, warm caches: s | bfloat16 matmuls, eager: ms / plan "
        "| speedup |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for d in decisions["agents"]:
        pays = f"{d['break_even_plans']} plans" if d["break_even_plans"] is not None else "never"
        if d["fallback_reason"]:
            pays += f" (fell back to eager: {d['fallback_reason']})"
        share = (
            f"{100 * d['compiled_peak_share']:.0f}% ({d['flops'] / d['compiled_ms'] / 1e6:.1f} of "
            f"{d['peak_flops'] / 1e9:.1f} GFLOP/s)"
        )
        lines.append(
            f"| {d['algorithm']} | {d['task']} | {d['flops'] / 1e9:.2f} | {d['eager_ms']:.1f} | "
            f"{d['compiled_ms']:.1f} | {d['speedup']:.2f} | {share} | {d['compile_s']:.1f} | {pays} | "
            f"{_seconds(d.get('warm_start_s'))} | {d['bfloat16_ms']:.1f} | {d['bfloat16_speedup']:.2f} |"
        )
    lines += [
        "",
        "GFLOP / plan: the matmuls of one eager plan as torch's FlopCounterMode counts them from their "
        "shapes (2 per multiply-add; elementwise work, sampling and the refits are overhead against it). "
        "The share divides the compiled plan's FLOP/s by the 1-thread fp32 peak (th.mm of 2048^2) "
        "measured just before that agent's timed plans.",
    ]
    lines += floor_lines(decisions)
    lines += baseline_lines(decisions)
    parts = result["decision_parts"]
    lines += [
        "",
        f"## Where an AIF decision's time goes ({parts[0]['plans']} interleaved eager plans each, 1 thread)",
        "",
        "Differences of three variants of the agent: without its epistemic term, then also with a reward "
        "that costs nothing (`decision_parts`). The last column is a fourth variant, the full agent with the "
        "ensemble's activation replaced by the identity: the activation's passes, particles' and probe rows' "
        "alike, a part of the first and third columns.",
        "",
        "| task | ms / plan | each member on its own particles, and the planner | learned reward model | "
        "probe states and information gain | the ensemble's activation |",
        "|---|---|---|---|---|---|",
    ]
    for d in parts:
        keys = ["particles_ms", "reward_ms", "probe_ms"] + ["activation_ms"] * ("activation_ms" in d)
        shares = [f"{d[key]:.1f} ms ({100 * d[key] / d['full_ms']:.0f}%)" for key in keys]
        if "activation_ms" in d:
            shares[-1] = f"{d['activation']}: {shares[-1]}"
        else:
            shares.append("-")
        lines.append(f"| {d['task']} | {d['full_ms']:.1f} | " + " | ".join(shares) + " |")
    lines += [
        "",
        f"AIF acting ({act['threads']} threads): planning is {100 * act['planning_share']:.1f}% of the "
        f"acting-step time (target >= 90%): {act['plan_ms']:.1f} ms planning of {act['step_ms']:.1f} ms per "
        f"step over {act['acting_steps']} steps.",
        "",
        f"SB3 SAC ({sac['threads']} threads): {sac['steps_per_s']:.1f} training steps / s "
        f"({sac['training_steps']} steps after learning_starts, one gradient step each).",
        "",
        f"Peak: th.mm of {result['runs'][0]['peak']['n']}^2 fp32, best of 10. Planner problem: state "
        f"{c['state_dim']}, action {c['action_dim']}, ensemble {c['ensemble_size']} x {c['hidden']} SiLU, "
        f"reward model {c['reward_hidden']} ReLU, {c['n_candidates']} candidates, top {c['top_k']}, horizon "
        f"{c['horizon']}, {c['n_iterations']} iterations; the thesis' form draws one mixture particle per "
        "candidate and scores the reward of (s, a), the defaults follow one member mean per member, probe "
        "one particle per candidate for the information gain and score the reward of (s, a, s'); FEEF with "
        "preferred_reward None (expected reward), KL information gain; untrained models.",
        "",
        f"Acting run: Half-Cheetah run, {act['episode_steps']} raw steps x action repeat "
        f"{act['action_repeat']}, planner: ensemble {a['ensemble_size']} x {a['hidden']}, reward "
        f"{a['reward_hidden']}, {a['n_candidates']}/{a['top_k']}, horizon {a['horizon']}, "
        f"{a['n_iterations']} iterations; first episode random, then one fit (5 epochs) per episode; fits "
        "excluded from the step times.",
        "",
    ]
    for run in result["runs"]:
        if "profile" in run:
            lines += [
                f"## Where a plan's time goes ({run['threads']} threads; torch.profiler, the defaults' "
                "form eager, horizon 5, 1 iteration)",
                "",
                "```",
                run["profile"],
                "```",
                "",
            ]
    if "decision_profile" in result:
        d = result["decision_profile"]
        lines += [
            f"## Where a compiled {d['algorithm']} decision's time goes ({d['task']}, 1 thread; "
            f"torch.profiler over {d['plans']} plans, inductor's kernel profiling on)",
            "",
            f"The matmul calls (`aoti_torch_cpu_*mm*`) take {100 * d['matmul_share']:.0f}% of the self time; "
            "each `graph_*_cpp_fused_*` row is one generated C++ kernel, named by the operators it fuses.",
            "",
            "```",
            d["table"],
            "```",
            "",
        ]
    return "\n".join(lines)


def _seconds(value: float | None) -> str:
    return "not measured" if value is None else f"{value:.1f}"
