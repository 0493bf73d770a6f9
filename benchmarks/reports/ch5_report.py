"""Report, figures and claim verdicts of the ``ch5`` suite (thesis ch. 5), from its ``seed<k>.json`` files.

The three ch. 5 claims are numbered 18-20 in the claims table. They concern what the models predict: the
human eye-tracking data of ch. 5 are not available, so nothing here is a fit to people. Every statistic is
computed per seed (participant), then averaged over seeds; "mean - 2 SEM > 0" is over seeds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness.machine import describe_machine
from benchmarks.reports.claims import FAILS, HOLDS, NOT_RUN, Verdict
from benchmarks.suites.ch5 import STRATEGIES

REPORT_NAME, FIGURE_NAME = "report.md", "figures.png"
SHORT = {
    "expected_information": "exp. info",
    "predictive": "predictive",
    "uncertainty": "uncertainty",
    "random": "random",
}
#: Rule constants (see each claim's rule text).
CRITERION = 0.7  # claim 18: block accuracy that counts as learned (the thesis' inclusion criterion, §5.2)
HIGH_OMISSION, CHANCE_SHARE = 0.8, 1 / 3  # claim 19: two of six locations, the random share
EARLY_BLOCKS, LATE_BLOCKS = 3, 5  # claim 20: "the first three blocks" vs the last five (§5.3.3)
MIN_SEEDS = 3  # every claim: fewer seeds give no verdict


def load(results_dir: Path, profile: str) -> list[dict[str, Any]]:
    """The suite's per-seed results under ``profile``, by seed."""
    paths = sorted(Path(results_dir).glob(f"ch5/{profile}/seed*.json"), key=lambda p: int(p.stem[4:]))
    return [json.loads(p.read_text()) for p in paths]


def _blocks(res: dict[str, Any], strategy: str, key: str) -> np.ndarray:
    """Per-block means of a per-trial quantity (per-fixation lists are averaged within the trial)."""
    cfg = res["config"]
    values = np.array([np.mean(v) for v in res["strategies"][strategy][key]], dtype=np.float64)
    return values.reshape(cfg["blocks"], cfg["trials_per_block"]).mean(1)


def trials_to_criterion(res: dict[str, Any], strategy: str) -> int:
    """Trials until the end of the first block with accuracy >= CRITERION; one block past the
    experiment when never."""
    acc = _blocks(res, strategy, "correct")
    reached = np.flatnonzero(acc >= CRITERION)
    block = int(reached[0]) + 1 if reached.size else acc.size + 1
    return block * res["config"]["trials_per_block"]


def omission_share(res: dict[str, Any], strategy: str, p: float) -> float:
    """Share of all fixations on locations of omission probability ``p``."""
    om = np.array(res["strategies"][strategy]["omission"], dtype=np.float64)
    return float(np.mean(np.isclose(om, p)))


def agreement_change(res: dict[str, Any], strategy: str = "expected_information") -> tuple[float, float]:
    """Mean probability that expected-information and predictive choose alike, over the first EARLY_BLOCKS
    and the last LATE_BLOCKS blocks, under the beliefs of ``strategy``'s observer."""
    per_block = _blocks(res, strategy, "agreement")
    return float(per_block[:EARLY_BLOCKS].mean()), float(per_block[-LATE_BLOCKS:].mean())


def same_sets(res: dict[str, Any], strategy: str, other: str = "predictive") -> int:
    """Trials on which the two observers fixated the same set of locations (in any order)."""
    pairs = zip(res["strategies"][strategy]["locations"], res["strategies"][other]["locations"])
    return sum(set(a) == set(b) for a, b in pairs)


def seed_names(runs: list[dict[str, Any]]) -> str:
    """The runs' seeds, ``a-b`` when they are consecutive."""
    seeds = [r["seed"] for r in runs]
    consecutive = seeds == list(range(seeds[0], seeds[0] + len(seeds)))
    return f"{seeds[0]}-{seeds[-1]}" if consecutive and len(seeds) > 2 else ", ".join(map(str, seeds))


def _mean_sem(values: list[float]) -> tuple[float, float]:
    x = np.asarray(values, dtype=np.float64)
    return float(x.mean()), float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else float("inf")


def _positive(values: list[float]) -> tuple[bool, str]:
    """Whether mean - 2 SEM > 0, and ``mean ± SEM`` as text."""
    m, sem = _mean_sem(values)
    return m - 2 * sem > 0, f"{m:.3g} ± {sem:.2g}"


STATEMENTS = (
    "Ch. 5: expected-information sampling reaches a given accuracy in fewer trials than predictive and "
    "uncertainty sampling (§5.3.3, Fig. 5.4A)",
    "Ch. 5: uncertainty sampling over-samples the 0.8-omission locations, predictive sampling avoids them "
    "(§5.1, §5.3.1)",
    "Ch. 5: early in learning (high model uncertainty) expected-information and predictive sampling choose "
    "alike more often than late (§5.3.3)",
)
RULES = (
    f"per seed, trials to criterion = 15 x the first block with accuracy >= {CRITERION} (16 blocks when "
    "never); holds if for both predictive and uncertainty the paired difference (theirs - expected "
    "information's) has mean - 2 SEM > 0 over seeds",
    f"per seed, share of all fixations on the two {HIGH_OMISSION}-omission locations; holds if uncertainty's "
    f"share - 1/3 (the random share) has mean - 2 SEM > 0 AND 1/3 - predictive's share has mean - 2 SEM > 0",
    f"per fixation, the probability that the expected-information and predictive argmax coincide (each "
    f"breaking ties at random) under the expected-information observer's beliefs; per seed, its mean over "
    f"blocks 1-{EARLY_BLOCKS} minus its mean over the last {LATE_BLOCKS} blocks; holds if that difference "
    "has mean - 2 SEM > 0",
)


def verdicts(results_dir: Path, profile: str) -> list[Verdict]:
    """Claims 18-20 from the suite's results (``not run`` without them)."""
    runs = load(results_dir, profile)
    if len(runs) < MIN_SEEDS:
        why = f"{len(runs)} < {MIN_SEEDS} seeds of ch5 results under profile {profile}"
        return [
            Verdict(18 + i, s, r, NOT_RUN, why, "none") for i, (s, r) in enumerate(zip(STATEMENTS, RULES))
        ]
    cfg = runs[0]["config"]
    used = f"ch5/{profile}: seeds {seed_names(runs)}, {cfg['blocks']} x {cfg['trials_per_block']} trials"
    ttc = {s: [trials_to_criterion(r, s) for r in runs] for s in STRATEGIES}
    parts = [
        _positive([a - b for a, b in zip(ttc[o], ttc["expected_information"])])
        for o in ("predictive", "uncertainty")
    ]
    ties = sum(a == b for a, b in zip(ttc["predictive"], ttc["expected_information"]))
    ev = [
        "trials to criterion (mean over seeds): "
        + ", ".join(f"{SHORT[s]} {np.mean(v):.1f}" for s, v in ttc.items())
        + f"; predictive - exp. info {parts[0][1]}, uncertainty - exp. info {parts[1][1]}; "
        f"predictive ties exp. info on {ties}/{len(runs)} seeds; the two fixate the same set of locations on "
        f"{sum(same_sets(r, 'expected_information') for r in runs)}/"
        f"{sum(len(r['strategies']['predictive']['locations']) for r in runs)} trials"
    ]
    ok = [parts[0][0] and parts[1][0]]
    share = {s: [omission_share(r, s, HIGH_OMISSION) for r in runs] for s in STRATEGIES}
    unc, unc_text = _positive([v - CHANCE_SHARE for v in share["uncertainty"]])
    pred, pred_text = _positive([CHANCE_SHARE - v for v in share["predictive"]])
    ok.append(unc and pred)
    ev.append(
        f"share of fixations on {HIGH_OMISSION}-omission locations: "
        + ", ".join(f"{SHORT[s]} {np.mean(v):.3f}" for s, v in share.items())
        + f"; uncertainty - 1/3 {unc_text}, 1/3 - predictive {pred_text}"
    )
    changes = [agreement_change(r) for r in runs]
    holds, text = _positive([e - late for e, late in changes])
    ok.append(holds)
    early, late = np.mean(changes, axis=0)
    ev.append(
        f"agreement blocks 1-{EARLY_BLOCKS} {early:.3f}, last {LATE_BLOCKS} {late:.3f}; early - late {text}"
    )
    return [
        Verdict(18 + i, st, r, HOLDS if o else FAILS, e, used)
        for i, (st, r, o, e) in enumerate(zip(STATEMENTS, RULES, ok, ev))
    ]


def plot(runs: list[dict[str, Any]], path: Path) -> None:
    """Accuracy, information per trial (Fig. 5.4A), fixations by omission probability and the
    agreement of expected information with predictive, per block."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(19, 4.4))
    blocks = np.arange(1, runs[0]["config"]["blocks"] + 1)
    for ax, key, label in (
        (axes[0], "correct", "accuracy"),
        (axes[1], "gain", "information gained per trial (bits, eq. 5.7)"),
    ):
        for i, s in enumerate(STRATEGIES):
            v = np.array([_blocks(r, s, key) for r in runs])
            m, sem = v.mean(0), v.std(0, ddof=1) / np.sqrt(len(runs)) if len(runs) > 1 else 0 * v[0]
            ax.plot(
                blocks,
                m,
                marker="o",
                ms=3,
                color=f"C{i}",
                label=SHORT[s],
                ls="--" if s == "predictive" else "-",
            )
            ax.fill_between(blocks, m - sem, m + sem, color=f"C{i}", alpha=0.2)
        ax.set(xlabel="block (15 trials)", ylabel=label, title=f"{label} (mean ± SEM)")
        ax.legend(fontsize=8)
    axes[0].axhline(CRITERION, color="grey", lw=0.8, ls=":")
    ax = axes[2]
    levels = (0.2, 0.5, 0.8)
    for i, s in enumerate(STRATEGIES):
        v = np.array([[omission_share(r, s, p) for p in levels] for r in runs])
        ax.bar(
            np.arange(3) + (i - 1.5) * 0.2,
            v.mean(0),
            0.2,
            yerr=v.std(0) / np.sqrt(len(runs)),
            color=f"C{i}",
            label=SHORT[s],
        )
    ax.axhline(CHANCE_SHARE, color="grey", lw=0.8, ls=":")
    ax.set_xticks(np.arange(3), [f"omission {p}" for p in levels])
    ax.set(ylabel="share of fixations", title="fixations by omission probability (all trials)")
    ax.legend(fontsize=8, loc="upper center")
    ax = axes[3]
    for i, s in enumerate(STRATEGIES):
        v = np.array([_blocks(r, s, "agreement") for r in runs])
        ax.plot(blocks, v.mean(0), marker="o", ms=3, color=f"C{i}", label=f"{SHORT[s]}'s beliefs")
    ax.set(
        xlabel="block", ylabel="P(same choice)", ylim=(0, 1.05), title="exp. info and predictive choose alike"
    )
    ax.legend(fontsize=8)
    fig.suptitle(f"ch5 suite: {len(runs)} simulated participants (seeds), mean over seeds", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_report(results_dir: Path, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md`` and ``figures.png`` in ``<results>/ch5/<profile>/``."""

    out = Path(results_dir) / "ch5" / profile
    runs = load(results_dir, profile)
    if not runs:
        raise FileNotFoundError(f"no seed*.json in {out}")
    cfg, first = runs[0]["config"], runs[0]
    commits = sorted(
        {
            (r["commit"] or {}).get("commit", "?")[:12]
            + (" (uncommitted changes)" if (r["commit"] or {}).get("dirty") else "")
            for r in runs
        }
    )
    wall = sum(r["wall_seconds"] for r in runs)
    lines = [
        f"# Suite `ch5`, profile `{profile}`",
        "",
        f"- ran: the categorisation task (sb3_aif/envs/information_sampling.py), {len(runs)} simulated "
        f"participants (seeds {seed_names(runs)}), each {cfg['blocks']} blocks x "
        f"{cfg['trials_per_block']} trials, one observer per strategy on the same stimuli; learner prior "
        f"count {cfg['concentration']:g} per cell; argmax fixations and answers, ties at random",
        "- the human eye-tracking data of ch. 5 are not available: these are the models' own predictions, "
        "not their fit to people",
        f"- commit {', '.join(commits)}; {describe_machine(first['machine'])}; torch threads "
        f"{first['threads']}; {wall:.0f} s in all",
        "",
        f"| strategy | accuracy by thirds of the {cfg['blocks']} blocks | bits per trial after block 2 | "
        f"trials to accuracy {CRITERION} | fixations on omission 0.2 / 0.5 / 0.8 | P(same choice as "
        f"predictive), blocks 1-{EARLY_BLOCKS} / last {LATE_BLOCKS} | trials fixating predictive's set |",
        "|---|---|---|---|---|---|---|",
    ]
    for s in STRATEGIES:
        acc = np.mean([_blocks(r, s, "correct") for r in runs], axis=0)
        thirds = " / ".join(f"{part.mean():.2f}" for part in np.array_split(acc, 3))
        bits = np.mean([_blocks(r, s, "gain")[2:].mean() for r in runs])
        ttc = np.mean([trials_to_criterion(r, s) for r in runs])
        shares = " / ".join(
            f"{np.mean([omission_share(r, s, p) for r in runs]):.2f}" for p in (0.2, 0.5, 0.8)
        )
        early, late = np.mean([agreement_change(r, s) for r in runs], axis=0)
        same = np.mean([same_sets(r, s) / len(r["strategies"][s]["locations"]) for r in runs])
        lines.append(
            f"| {SHORT[s]} | {thirds} | {bits:.2f} | {ttc:.1f} | {shares} | {early:.2f} / {late:.2f} | "
            f"{same:.1%} |"
        )
    lines += ["", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [
        f"| {v.claim}. {v.statement} | **{v.verdict}** | {v.evidence} |"
        for v in verdicts(results_dir, profile)
    ]
    lines += ["", f"![figures]({FIGURE_NAME})", ""]
    text = "\n".join(lines)
    (out / REPORT_NAME).write_text(text)
    plot(runs, out / FIGURE_NAME)
    return out / REPORT_NAME, out / FIGURE_NAME, text
