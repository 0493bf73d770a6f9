"""Report, figures and claim verdicts of the ``ch4`` suite (thesis ch. 4), from ``results.json``.

The six ch. 4 claims continue the numbering of the claims table (ch. 3 and 6 have 1-7): claim 8 is ch. 4's
claim 1, ..., claim 13 its claim 6. Every statistic is a mean over the suite's agents of one strategy.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness.machine import describe_machine
from benchmarks.reports.claims import FAILS, HOLDS, NOT_RUN, Verdict

RESULTS_NAME, REPORT_NAME, FIGURE_NAME = "results.json", "report.md", "figures.png"
STRATEGIES = ("efe", "instrumental", "epistemic", "random")
GOAL, OTHERS = ("efe", "instrumental"), ("epistemic", "random")
#: Rule constants (see each claim's rule text).
CHEMOTAXIS_DISTANCE = (
    200.0  # claim 8: "prescribes chemotaxis" = mean final test distance below half the start
)
SHARE_MARGIN = 5.0  # claim 9: percentage points of over-sampling
ACTIVE_CLOSE = 1.1  # claim 10: active error within 10% of the others' mean
THIRD = (0.2, 0.5)  # claim 12: "about a third" of instrumental agents fail
RECOVERED = 0.9  # claim 13: share of maladapted models that recover
#: (action, next state, state) -> label; indices as in :mod:`sb3_aif.envs.chemotaxis`.
_NAMES = {
    (u, n, p): f"{('run', 'tumble')[u]} {('pos', 'neg')[p]}>{('pos', 'neg')[n]}"
    for u in (0, 1)
    for p in (0, 1)
    for n in (0, 1)
}


def load(results_dir: Path, profile: str) -> dict[str, Any] | None:
    """The suite's results under ``profile``, or None."""
    path = Path(results_dir) / "ch4" / profile / RESULTS_NAME
    return json.loads(path.read_text()) if path.exists() else None


def _mean(values: Any) -> float:
    return float(np.mean(values))


def _by(res: dict[str, Any], key: str, reduce: Any = _mean) -> dict[str, float]:
    return {s: reduce(res[key][s]) for s in STRATEGIES}


def _fmt(d: dict[str, float], f: str = ".2f") -> str:
    return ", ".join(f"{s} {v:{f}}" for s, v in d.items())


def _pruned_total(v: Any) -> float:
    return float(np.mean(np.sum(v, axis=(1, 2, 3))))


def verdicts(results_dir: Path, profile: str) -> list[Verdict]:
    """Claims 8-13 from the suite's results (``not run`` without them)."""
    res = load(results_dir, profile)
    rules = [
        f"holds if the mean KL(true || E[theta]) after the longest learning of both EFE and instrumental "
        f"exceeds both epistemic's and random's, and EFE's mean final test distance is "
        f"< {CHEMOTAXIS_DISTANCE:g}",
        f"holds if the share of run pos>pos transitions (first 1000 learning steps) of EFE and instrumental "
        f"exceeds epistemic's and random's by >= {SHARE_MARGIN:g} points, and with reversed preferences "
        "likewise for run neg>neg",
        "holds if the cumulative passive error of EFE and instrumental exceeds both epistemic's and "
        "random's, "
        f"and their active errors are <= {ACTIVE_CLOSE} x the mean active error of epistemic and random",
        "holds if the mean number of pruned transition parameters (of 8) of EFE and instrumental exceeds "
        "both epistemic's and random's",
        "holds if the share of instrumental agents that move < 50 units towards the source in the test "
        f"is in [{THIRD[0]}, {THIRD[1]}] and that of EFE, epistemic and random is 0",
        f"holds if >= {RECOVERED:.0%} of the failed instrumental models pass the chemotaxis test after EFE "
        "learning from them",
    ]
    statements = [
        "Ch. 4: EFE and instrumental models are less accurate than epistemic and random ones, yet EFE's "
        "prescribe chemotaxis (Fig. 4.3A, 4.4A)",
        "Ch. 4: goal-directed agents over-sample running in positive gradients; with reversed preferences, "
        "running in negative (Fig. 4.4B-E)",
        "Ch. 4: active accuracy of EFE/instrumental models close to the others', passive accuracy lower "
        "(§4.4.3)",
        "Ch. 4: BMR prunes more parameters from EFE/instrumental models than from epistemic/random "
        "(Fig. 4.5)",
        "Ch. 4: after 4000 steps about a third (36%) of instrumental agents do no chemotaxis; no EFE, "
        "epistemic or random agent fails (§4.4.5)",
        "Ch. 4: an EFE agent started from a maladapted model recovers (Fig. 4.6)",
    ]
    if res is None:
        why = f"no ch4 results under profile {profile}"
        return [
            Verdict(8 + i, st, r, NOT_RUN, why, "none") for i, (st, r) in enumerate(zip(statements, rules))
        ]
    cfg = res["config"]
    used = f"ch4/{profile}: {cfg['n_agents']} agents per strategy, seed {cfg['seed']}"
    last = str(cfg["learn_steps"])
    kl = {s: _mean(res["kl_true"][last][s]) for s in STRATEGIES}
    dist = {s: _mean(res["distance"][last][s]) for s in STRATEGIES}
    ok = [min(kl[g] for g in GOAL) > max(kl[o] for o in OTHERS) and dist["efe"] < CHEMOTAXIS_DISTANCE]
    ev = [f"KL after {last} steps: {_fmt(kl, '.3f')}; final test distance: {_fmt(dist, '.0f')}"]

    def share(key: str, t: tuple[int, int, int]) -> dict[str, float]:
        return {s: res[key][s]["share"][t[0]][t[1]][t[2]] for s in STRATEGIES}

    pos, neg = share("transitions", (0, 0, 0)), share("transitions_reversed", (0, 1, 1))
    ok.append(all(min(d[g] for g in GOAL) >= max(d[o] for o in OTHERS) + SHARE_MARGIN for d in (pos, neg)))
    ev.append(f"run pos>pos %: {_fmt(pos, '.1f')}; reversed, run neg>neg %: {_fmt(neg, '.1f')}")
    act, pas = _by(res, "active_error"), _by(res, "passive_error")
    ok.append(
        min(pas[g] for g in GOAL) > max(pas[o] for o in OTHERS)
        and max(act[g] for g in GOAL) <= ACTIVE_CLOSE * np.mean([act[o] for o in OTHERS])
    )
    ev.append(f"active: {_fmt(act, '.1f')}; passive: {_fmt(pas, '.1f')}")
    pruned = _by(res, "pruned", _pruned_total)
    ok.append(min(pruned[g] for g in GOAL) > max(pruned[o] for o in OTHERS))
    ev.append(f"pruned of 8: {_fmt(pruned)}")
    failed = _by(res, "failed")
    ok.append(
        THIRD[0] <= failed["instrumental"] <= THIRD[1] and all(failed[s] == 0 for s in ("efe", *OTHERS))
    )
    ev.append(f"share failing: {_fmt(failed, '.3f')}")
    rec = res.get("recovery")
    if rec is None:
        ok.append(None)
        ev.append("no instrumental model failed: nothing to recover from")
    else:
        share_rec = float(np.mean(np.array(rec["moved"]) >= cfg["bootstrap_distance"]))
        ok.append(share_rec >= RECOVERED)
        ev.append(
            f"{share_rec:.0%} of {rec['n_models']} failed models pass after {cfg['recovery_steps']} EFE steps"
        )
    return [
        Verdict(8 + i, st, r, NOT_RUN if o is None else HOLDS if o else FAILS, e, used)
        for i, (st, r, o, e) in enumerate(zip(statements, rules, ok, ev))
    ]


def plot(res: dict[str, Any], path: Path) -> None:
    """The figures' quantities: Fig. 4.3A, 4.4A, 4.4B/D, 4.4F, 4.5B, 4.6A."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(16, 9))
    durations = sorted(int(d) for d in res["distance"])
    for key, ax, label in (
        ("distance", axes[0, 0], "final test distance"),
        ("kl_true", axes[0, 1], "KL(true || model)"),
    ):
        for s in STRATEGIES:
            v = np.array([res[key][str(d)][s] for d in durations])
            m, sem = v.mean(1), v.std(1, ddof=1) / np.sqrt(v.shape[1])
            ax.plot(durations, m, marker="o", label=s)
            ax.fill_between(durations, m - sem, m + sem, alpha=0.2)
        ax.set(xlabel="learning steps", ylabel=label, title=f"{label} (mean ± SEM)")
        ax.legend(fontsize=8)
    ax = axes[0, 2]
    width = 0.2
    keys = list(_NAMES)
    for i, s in enumerate(STRATEGIES):
        for j, (tkey, hatch) in enumerate((("transitions", None), ("transitions_reversed", "//"))):
            shares = [res[tkey][s]["share"][u][a][b] for u, a, b in keys]
            x = np.arange(len(keys)) * 2 + j
            ax.bar(x + i * width, shares, width, color=f"C{i}", hatch=hatch, label=s if j == 0 else None)
    ax.set_xticks(
        np.arange(len(keys)) * 2 + 0.8, [_NAMES[k] for k in keys], rotation=45, ha="right", fontsize=7
    )
    ax.set(ylabel="% of transitions", title="transitions in 1000 steps (hatched: reversed prefs)")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    act, pas = _by(res, "active_error"), _by(res, "passive_error")
    x = np.arange(len(STRATEGIES))
    ax.bar(x - 0.2, list(act.values()), 0.4, label="active")
    ax.bar(x + 0.2, list(pas.values()), 0.4, label="passive")
    ax.set_xticks(x, STRATEGIES)
    ax.set(ylabel="cumulative squared error", title="active / passive prediction error (§4.4.3)")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    for i, s in enumerate(STRATEGIES):
        per = np.mean(res["pruned"][s], axis=0)
        ax.bar(np.arange(8) + i * width, [per[u][a][b] * 100 for u, a, b in keys], width, label=s)
    ax.set_xticks(np.arange(8) + 0.3, [_NAMES[k] for k in keys], rotation=45, ha="right", fontsize=7)
    totals = _fmt(_by(res, "pruned", _pruned_total))
    ax.set(ylabel="% of agents pruning", title=f"BMR pruned parameters (total: {totals})")
    ax.title.set_fontsize(8)
    ax.legend(fontsize=8)
    ax = axes[1, 2]
    rec = res.get("recovery")
    if rec is not None:
        tr = {k: np.array(v) for k, v in rec["trace"].items()}
        ax.plot(tr["nov_run"] + tr["ins_run"], label="-G run")
        ax.plot(tr["nov_tumble"] + tr["ins_tumble"], label="-G tumble")
        for k, style in (("nov_run", ":"), ("nov_tumble", ":"), ("ins_run", "--"), ("ins_tumble", "--")):
            ax.plot(tr[k], style, label=k.replace("nov", "epistemic").replace("ins", "instrumental"))
        ax.set(xlabel="step", ylabel="value", title="EFE from a maladapted model (agent 0), current state")
        ax.legend(fontsize=7)
    fig.suptitle(
        f"ch4 suite: {res['config']['n_agents']} agents per strategy, seed {res['config']['seed']}",
        fontsize=11,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(results_dir: Path, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md`` and ``figures.png`` in ``<results>/ch4/<profile>/``."""

    out = Path(results_dir) / "ch4" / profile
    res = load(results_dir, profile)
    if res is None:
        raise FileNotFoundError(f"no {RESULTS_NAME} in {out}")
    cfg, sp, m = res["config"], res["speed"], res["machine"]
    lines = [
        f"# Suite `ch4`, profile `{profile}`",
        "",
        f"- ran: the chemotaxis world (sb3_aif/envs/chemotaxis.py), {cfg['n_agents']} agents per strategy "
        f"({', '.join(cfg['strategies'])}), seed {cfg['seed']}, {cfg['learn_steps']} learning steps, "
        f"tests of {cfg['test_steps']} EFE steps from {cfg['start_distance']:g} units at durations "
        f"{', '.join(map(str, cfg['durations']))}",
        f"- settings: xi {cfg['lr']}, delta {cfg['delta']}, preference log-odds {cfg['preference']}, "
        "priors U(0, 1), argmax actions, one-step policies",
        f"- date {res['date']}; commit {res['commit'].get('commit', '?')[:7]}; {describe_machine(m)}; "
        f"torch threads {res['threads']}",
        f"- speed: {sp['agent_steps']} agent-steps of learning in {sp['learn_seconds']:.1f} s = "
        f"{sp['s_per_agent_step'] * 1e6:.2f} µs per agent-step; one agent in a Python loop "
        f"{sp['one_agent_s_per_step'] * 1e6:.0f} µs per step: speed-up {sp['speedup']:.0f}x; whole suite "
        f"{res['wall_seconds']:.0f} s",
        "",
        "| strategy | test distance after 0 / "
        + " / ".join(str(d) for d in cfg["durations"][1:])
        + " steps | KL(true‖model) at end | failing (§4.4.5) | pruned of 8 | active err | passive err |",
        "|---|---|---|---|---|---|---|",
    ]
    last = str(cfg["learn_steps"])
    for s in STRATEGIES:
        d = " / ".join(f"{_mean(res['distance'][str(k)][s]):.0f}" for k in cfg["durations"])
        lines.append(
            f"| {s} | {d} | {_mean(res['kl_true'][last][s]):.3f} | {_mean(res['failed'][s]):.1%} | "
            f"{_pruned_total(res['pruned'][s]):.2f} | {_mean(res['active_error'][s]):.1f} | "
            f"{_mean(res['passive_error'][s]):.1f} |"
        )
    lines += ["", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [
        f"| {v.claim}. {v.statement} | **{v.verdict}** | {v.evidence} |"
        for v in verdicts(results_dir, profile)
    ]
    lines += ["", f"![figures]({FIGURE_NAME})", ""]
    from benchmarks.suites import toy_text

    toy = toy_text.write_report(out)
    if toy:
        lines += ["## DiscreteAIF vs DQN and PPO on toy-text tasks", "", toy.read_text()]
        lines += ["![toy-text learning curves](toy_text.png)", ""]
    text = "\n".join(lines)
    (out / REPORT_NAME).write_text(text)
    plot(res, out / FIGURE_NAME)
    return out / REPORT_NAME, out / FIGURE_NAME, text
