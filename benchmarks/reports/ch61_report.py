"""Report, figures and claim verdicts of the ``ch61`` suite (thesis §6.1.4), from its per-seed run files.

Claims 14-17 continue the claims table. Conventions: a run's "final" accuracy is its mean over the last
:data:`FINAL_EVALS` test evaluations (batches 800-1000 of the default 1000); every statistic is computed
per seed, then averaged over the seeds that finished.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness.machine import describe_machine
from benchmarks.reports.claims import FAILS, HOLDS, NOT_RUN, Verdict
from benchmarks.suites.ch61 import config_of, curve, load

REPORT_NAME, FIGURE_NAME, SAMPLES_NAME = "report.md", "figures.png", "samples.png"
#: Rule constants (see each claim's rule text).
FINAL_EVALS = 3  # evaluations averaged into a run's final accuracy
MATCH = 0.02  # claims 14, 16: accuracies "match" within 2 percentage points
FAILS_BELOW = 0.5  # claim 16: standard PC "fails to classify" = final accuracy below 50% (chance 10%)
WINDOW = 100  # claim 15: training batches per window
FALL_RATIO, RISE_RATIO, RISE_MIN = 0.5, 2.0, 1.0  # claim 15: fall to half; rise to double and >= +1
BEATS = 0.01  # claim 17: HPC above its amortised component by >= 1 point, mean over evaluations
SIZES = {"hpc-n100": 100, "hpc-n500": 500, "hpc-n1000": 1000, "hpc": 1300}  # claim 17: training images


def final(runs: list[dict[str, Any]], key: str = "accuracy") -> float:
    """Seed mean of the mean of ``key`` over each run's last :data:`FINAL_EVALS` evaluations."""
    return float(curve(runs, key)[1][:, -FINAL_EVALS:].mean())


def _used(res: dict[str, list[dict[str, Any]]], variants: tuple[str, ...], profile: str) -> str:
    return "; ".join(
        f"ch61/{profile}/{v} seeds {','.join(str(r['seed']) for r in res[v])}" for v in variants if v in res
    )


def _missing(res: dict[str, list[dict[str, Any]]], variants: tuple[str, ...]) -> str | None:
    absent = [v for v in variants if v not in res]
    return f"suite ch61 has no finished runs of {', '.join(absent)}" if absent else None


def claim14(res: dict[str, list[dict[str, Any]]], profile: str) -> Verdict:
    statement = (
        "§6.1: HPC's test accuracy matches standard PC's, and its amortised component's converges to HPC's "
        "(Fig. 6.3A)"
    )
    rule = (
        f"with 100 iterations: holds if |HPC - PC| <= {MATCH} and HPC - amortised <= {MATCH} in final "
        f"accuracy (mean of the last {FINAL_EVALS} test evaluations)"
    )
    variants = ("hpc", "pc")
    used = _used(res, variants, profile)
    if missing := _missing(res, variants):
        return Verdict(14, statement, rule, NOT_RUN, missing, used or "none")
    hpc, pc, amort = final(res["hpc"]), final(res["pc"]), final(res["hpc"], "amortised_accuracy")
    early = (
        curve(res["hpc"], "accuracy")[1][:, 1].mean()
        - curve(res["hpc"], "amortised_accuracy")[1][:, 1].mean()
    )
    ok = abs(hpc - pc) <= MATCH and hpc - amort <= MATCH
    evidence = (
        f"final accuracy: HPC {hpc:.3f}, PC {pc:.3f}, amortised {amort:.3f}; HPC - amortised at the first "
        f"evaluation after training starts {early:.3f}"
    )
    return Verdict(14, statement, rule, HOLDS if ok else FAILS, evidence, used)


def _windows(run: dict[str, Any]) -> tuple[float, float, float]:
    """Mean training iterations over the first window, the window before the shift and the one after."""
    it, at = np.array(run["iterations"], dtype=float), run["config"]["batches"]
    width = min(WINDOW, at)
    return it[:width].mean(), it[at - width : at].mean(), it[at : at + width].mean()


def claim15(res: dict[str, list[dict[str, Any]]], profile: str) -> Verdict:
    statement = (
        "§6.1: with the 0.005 threshold, the iterations HPC needs fall over training (Fig. 6.4B) and rise "
        "again when the images are turned by 90 degrees mid-run"
    )
    rule = (
        f"training iterations per batch, means over windows of {WINDOW} batches, averaged over seeds: holds "
        f"if the window before the shift is <= {FALL_RATIO} x the first window AND the window after the "
        f"shift is >= {RISE_RATIO} x the one before and at least {RISE_MIN:g} iteration above it"
    )
    used = _used(res, ("hpc-adaptive",), profile)
    if missing := _missing(res, ("hpc-adaptive",)):
        return Verdict(15, statement, rule, NOT_RUN, missing, "none")
    early, before, after = np.mean([_windows(r) for r in res["hpc-adaptive"]], axis=0)
    ok = before <= FALL_RATIO * early and after >= RISE_RATIO * before and after >= before + RISE_MIN
    acc = curve(res["hpc-adaptive"], "accuracy")[1].mean(0)
    evidence = (
        f"mean iterations: first {WINDOW} batches {early:.1f}, {WINDOW} before the shift {before:.1f}, "
        f"{WINDOW} after {after:.1f} (of at most 100); test accuracy at the end {acc[-1]:.3f}"
    )
    return Verdict(15, statement, rule, HOLDS if ok else FAILS, evidence, used)


def claim16(res: dict[str, list[dict[str, Any]]], profile: str) -> Verdict:
    statement = (
        "§6.1: at 10 fixed iterations HPC classifies while standard PC fails (Fig. 6.5A); at 100 they are "
        "equal (Fig. 6.5D)"
    )
    rule = (
        f"final accuracies: holds if HPC-10 >= HPC-100 - {MATCH} AND PC-10 < {FAILS_BELOW} AND "
        f"|HPC-100 - PC-100| <= {MATCH}"
    )
    variants = ("hpc-10", "pc-10", "hpc", "pc")
    used = _used(res, variants, profile)
    if missing := _missing(res, variants):
        return Verdict(16, statement, rule, NOT_RUN, missing, used or "none")
    acc = {v: final(res[v]) for v in variants}
    ok = (
        acc["hpc-10"] >= acc["hpc"] - MATCH
        and acc["pc-10"] < FAILS_BELOW
        and abs(acc["hpc"] - acc["pc"]) <= MATCH
    )
    peak = curve(res["pc-10"], "accuracy")[1].mean(0).max()
    evidence = (
        "final accuracy: " + ", ".join(f"{v} {a:.3f}" for v, a in acc.items()) + f"; PC-10's best test "
        f"evaluation (seed mean) {peak:.3f}"
    )
    return Verdict(16, statement, rule, HOLDS if ok else FAILS, evidence, used)


def claim17(res: dict[str, list[dict[str, Any]]], profile: str) -> Verdict:
    statement = (
        "§6.1.4: with few training examples HPC beats its amortised component (Fig. 6.6; digits: 100, 500, "
        "1000 and all 1300 training images)"
    )
    rule = (
        f"accuracy over every test evaluation after training starts (speed and level), seed means: holds if "
        f"HPC - amortised >= {BEATS} at every training-set size"
    )
    variants = tuple(SIZES)
    used = _used(res, variants, profile)
    if missing := _missing(res, variants):
        return Verdict(17, statement, rule, NOT_RUN, missing, used or "none")
    gaps = {}
    for v, n in SIZES.items():
        diff = curve(res[v], "accuracy")[1] - curve(res[v], "amortised_accuracy")[1]
        gaps[n] = float(diff[:, 1:].mean())
    ok = all(g >= BEATS for g in gaps.values())
    evidence = "HPC - amortised, mean over evaluations: " + ", ".join(
        f"{n} images {g:+.3f}" for n, g in gaps.items()
    )
    evidence += "; final HPC / amortised: " + ", ".join(
        f"{n} {final(res[v]):.3f} / {final(res[v], 'amortised_accuracy'):.3f}" for v, n in SIZES.items()
    )
    return Verdict(17, statement, rule, HOLDS if ok else FAILS, evidence, used)


def _refused_share(run: dict[str, Any]) -> float:
    """Refused example-steps over all example-iterations of a run's training batches."""
    steps = run["config"]["batch_size"] * np.sum(run["iterations"])
    return float(np.sum(run["refused"]) / max(1, steps))


def verdicts(results_dir: Path, profile: str) -> list[Verdict]:
    """Claims 14-17 from the suite's runs (``not run`` without them)."""
    res = load(results_dir, profile)
    return [claim(res, profile) for claim in (claim14, claim15, claim16, claim17)]


def _band(ax: Any, runs: list[dict[str, Any]], key: str, label: str, color: str) -> None:
    """Seed mean and standard deviation of an evaluation statistic against batches."""
    batches, values = curve(runs, key)
    mean, std = values.mean(0), values.std(0)
    ax.plot(batches, mean, color=color, label=label)
    ax.fill_between(batches, mean - std, mean + std, color=color, alpha=0.2)


def _legend(ax: Any, **kwargs: Any) -> None:
    """A legend where the panel has labelled lines (a suite run in part leaves some panels empty)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def plot(res: dict[str, list[dict[str, Any]]], path: Path) -> None:
    """Fig. 6.3A-B, 6.4B, 6.5A/D and 6.6 on one page."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5))
    (a, b, c), (d, e, f) = axes
    panels = (
        (
            a,
            "A. 100 iterations (Fig. 6.3A, 6.5D)",
            (
                ("hpc", "accuracy", "HPC", "C0"),
                ("hpc", "amortised_accuracy", "HPC amortised", "C2"),
                ("pc", "accuracy", "standard PC", "C1"),
            ),
        ),
        (
            c,
            "C. 10 iterations (Fig. 6.5A)",
            (
                ("hpc-10", "accuracy", "HPC", "C0"),
                ("hpc-10", "amortised_accuracy", "HPC amortised", "C2"),
                ("pc-10", "accuracy", "standard PC", "C1"),
            ),
        ),
    )
    for ax, title, lines in panels:
        for variant, key, label, color in lines:
            if variant in res:
                _band(ax, res[variant], key, label, color)
        ax.set(title=title, xlabel="training batch", ylabel="test accuracy", ylim=(0, 1))
        _legend(ax, fontsize=8)
    for variant, label, color in (("hpc", "HPC", "C0"), ("pc", "standard PC", "C1")):
        if variant in res:
            _band(b, res[variant], "generative_mse", label, color)
    b.set(
        title="B. bottom-layer squared error at test (Fig. 6.3B)",
        xlabel="training batch",
        yscale="log",
        ylabel="mean squared error",
    )
    _legend(b, fontsize=8)
    if "hpc-adaptive" in res:
        runs = res["hpc-adaptive"]
        its = np.array([r["iterations"] for r in runs], dtype=float)
        width = 20
        smooth = np.array([np.convolve(i, np.ones(width) / width, mode="valid") for i in its])
        x = np.arange(smooth.shape[1]) + width
        d.plot(x, smooth.mean(0), color="C0", label=f"training batches ({width}-batch mean)")
        d.fill_between(x, smooth.min(0), smooth.max(0), color="C0", alpha=0.2)
        d.axvline(runs[0]["config"]["batches"], color="k", ls="--", lw=1, label="images turned 90°")
        d2 = d.twinx()
        _band(d2, runs, "accuracy", "test accuracy", "C3")
        d2.set(ylim=(0, 1), ylabel="test accuracy")
        d2.legend(fontsize=8, loc="center right")
        d.legend(fontsize=8, loc="center left")
    d.set(
        title="D. iterations to the 0.005 threshold (Fig. 6.4B)",
        xlabel="training batch",
        ylabel="iterations (of 100)",
    )
    for (variant, n), color in zip(SIZES.items(), ("C0", "C1", "C2", "C3")):
        if variant in res:
            _band(e, res[variant], "accuracy", f"HPC, {n}", color)
            batches, values = curve(res[variant], "amortised_accuracy")
            e.plot(batches, values.mean(0), color=color, ls=":", label=f"amortised, {n}")
    e.set(
        title="E. training images: HPC (solid) vs amortised (dotted) (Fig. 6.6)",
        xlabel="training batch",
        ylabel="test accuracy",
        ylim=(0, 1),
    )
    _legend(e, fontsize=7, ncol=2)
    gaps = [
        (n, curve(res[v], "accuracy")[1] - curve(res[v], "amortised_accuracy")[1])
        for v, n in SIZES.items()
        if v in res
    ]
    if gaps:
        f.bar(
            [str(n) for n, _ in gaps],
            [g[:, 1:].mean() for _, g in gaps],
            yerr=[g[:, 1:].mean(1).std() for _, g in gaps],
            color="C0",
        )
    f.axhline(BEATS, color="k", ls="--", lw=1, label=f"claim 17's margin {BEATS}")
    f.set(
        title="F. HPC - amortised, mean over evaluations",
        xlabel="training images",
        ylabel="accuracy difference",
    )
    f.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_samples(res: dict[str, list[dict[str, Any]]], path: Path) -> None:
    """Images generated from each clamped label by seed 0's HPC and standard PC (Fig. 6.3C-D)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(v, label) for v, label in (("hpc", "HPC"), ("pc", "standard PC")) if v in res]
    fig, axes = plt.subplots(len(rows), 10, figsize=(10, 1.2 * len(rows) + 0.4), squeeze=False)
    for (variant, label), row in zip(rows, axes):
        samples = np.array(res[variant][0]["samples"]).reshape(-1, 8, 8)
        for digit, ax in enumerate(row):
            ax.imshow(samples[digit], cmap="gray_r", vmin=0, vmax=1)
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_title(str(digit), fontsize=8)
        row[0].set_ylabel(label, fontsize=8)
    fig.suptitle(f"generated from each clamped label, seed {res[rows[0][0]][0]['seed']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_report(results_dir: Path, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md``, ``figures.png`` and ``samples.png`` in ``<results>/ch61/<profile>/``."""

    out = Path(results_dir) / "ch61" / profile
    res = load(results_dir, profile)
    if not res:
        raise FileNotFoundError(f"no ch61 runs in {out}")
    first = next(iter(res.values()))[0]
    cfg = config_of("hpc", profile)
    commits = sorted(
        {r["commit"]["commit"][:7] if r.get("commit") else "?" for rs in res.values() for r in rs}
    )
    seconds = sum(r["seconds"] for rs in res.values() for r in rs)
    lines = [
        f"# Suite `ch61`, profile `{profile}`",
        "",
        "- ran: hybrid and standard predictive coding (aif_core/predictive_coding.py) on scikit-learn's 8x8 "
        f"digits (1300 training, 497 test images), sizes {'-'.join(map(str, cfg.sizes))}, batch "
        f"{cfg.batch_size}, {cfg.batches} batches (hpc-adaptive: {2 * cfg.batches}, images turned 90° from "
        f"batch {cfg.batches}), test every {cfg.eval_every} batches, kappa {cfg.step_size} "
        f"({'Euler steps with the monotone safeguard' if cfg.monotone else 'plain Euler steps'}), Adam "
        f"{cfg.lr}, labels clamped at the top in training",
        f"- commit(s) {', '.join(commits)}; {describe_machine(first['machine'])}; torch threads "
        f"{first['threads']}; {seconds / 60:.1f} CPU-minutes over all runs",
        "",
        "| variant | iterations | threshold | training images | seeds | final accuracy | final amortised "
        "| mean iterations, last 100 batches | largest bottom-layer error at test "
        "| steps refused in training | s per run |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, runs in res.items():
        c = config_of(variant, profile)
        accs = curve(runs, "accuracy")[1][:, -FINAL_EVALS:].mean(1)
        amort = (
            f"{final(runs, 'amortised_accuracy'):.3f}" if "amortised_accuracy" in runs[0]["evals"][0] else "-"
        )
        its = np.mean([np.mean(r["iterations"][-100:]) for r in runs])
        worst = curve(runs, "generative_mse")[1].max()
        seconds = np.mean([r["seconds"] for r in runs])
        refused = (
            f"{np.mean([_refused_share(r) for r in runs]):.2%}" if all("refused" in r for r in runs) else "-"
        )
        lines.append(
            f"| {variant} | {c.iterations} | {c.threshold if c.threshold is not None else '-'} | "
            f"{c.n_train or 1300} | {','.join(str(r['seed']) for r in runs)} | {accs.mean():.3f} ± "
            f"{accs.std():.3f} | {amort} | {its:.1f} | {worst:.2g} | {refused} | {seconds:.0f} |"
        )
    lines += [
        "",
        f"Final: mean of the last {FINAL_EVALS} test evaluations; ± the standard deviation over seeds. "
        "Largest bottom-layer error: the largest mean squared error between the data and its top-down "
        "prediction after test inference, over seeds and evaluations (a diverging inference shows here). "
        "Steps refused: the share of example-iterations in training whose Euler step the safeguard refused "
        "because it would have raised that example's free energy (seed mean; 0 where plain Euler steps "
        "would have run unchanged).",
        "",
        "| claim | verdict | evidence |",
        "|---|---|---|",
    ]
    lines += [
        f"| {v.claim}. {v.statement} | **{v.verdict}** | {v.evidence} |"
        for v in verdicts(results_dir, profile)
    ]
    lines += ["", f"![figures]({FIGURE_NAME})", "", f"![samples]({SAMPLES_NAME})", ""]
    text = "\n".join(lines)
    (out / REPORT_NAME).write_text(text)
    plot(res, out / FIGURE_NAME)
    plot_samples(res, out / SAMPLES_NAME)
    return out / REPORT_NAME, out / FIGURE_NAME, text
