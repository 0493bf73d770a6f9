"""Falls of a run's return: how large they are, how much of them episode noise explains, what moves with them.

A planner that has reached a good return on a dense task should keep it. For each finished job of a task
this study finds the largest fall of the 5-episode mean return (the largest drop from a running peak to a
later trough) among the windows after the random warm-up (``learning_starts``; the first planned episodes
may return less than random ones, which is not a fall from a return reached), and sets it against two
things:

- **A noise floor.** The returns of neighbouring episodes differ even where the agent does not change (the
  start state is random). The residuals of each return about the median of its 11-episode neighbourhood
  (from the job's 20th episode on, after the steep start) estimate that spread; it also holds whatever the
  agent changes between neighbouring episodes, so it is an upper bound of the start-state noise. The
  largest fall of a 5-episode mean of as many independent draws of that spread about a flat mean is then
  simulated; a fall above its 95th percentile is more than episode noise.
- **What moves with it.** Between the peak's window and the trough's, the change of the imagined return
  per decision (the chosen plan's score over the horizon, for the reward objective the model's predicted
  return), of the real return per decision, of the model's and the reward model's held-out errors, of
  SAC's temperature and of the plan's KL(initial || final), where the job records them. The per-episode
  rank correlation of imagined and real return says whether the model's optimism follows the real return.

Run ``python -m benchmarks.studies.falls`` (default: the ch6 suite's Half-Cheetah run at the cpu profile);
it writes ``falls.md`` and ``falls.json`` beside the task's job folders, in
``<suite>/<profile>/<task>/``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

from benchmarks.harness.store import JobRecords, load_results, now
from benchmarks.studies.samples import rank_correlation

#: Episodes of the running mean whose fall is measured, and of the neighbourhood of the noise residuals.
WINDOW, NEIGHBOURHOOD = 5, 11
#: The first episodes (the random warm-up and the steep start) are left out of the noise estimate.
NOISE_FROM = 20
#: The per-episode signals compared at the peak and at the trough, where a job records them.
SIGNALS = ("model_holdout_mse", "reward_holdout_mse", "ent_coef", "plan_kl_init_final", "plan_amortised_std")


def running_mean(values: np.ndarray, width: int = WINDOW) -> np.ndarray:
    """Means of each ``width`` consecutive values (at the window's last episode), (N - width + 1,)."""
    return np.convolve(values, np.ones(width) / width, mode="valid")


def largest_fall(values: np.ndarray) -> tuple[float, int, int]:
    """The largest drop max_{i <= j} (v_i - v_j) of a sequence, with the indices of its peak and trough
    (0, 0, 0 for a sequence that never falls)."""
    peaks = np.maximum.accumulate(values)
    trough = int(np.argmax(peaks - values))
    fall = float(peaks[trough] - values[trough])
    if fall <= 0:
        return 0.0, 0, 0
    return fall, int(np.argmax(values[: trough + 1])), trough


def noise_residuals(returns: np.ndarray, start: int = NOISE_FROM, width: int = NEIGHBOURHOOD) -> np.ndarray:
    """Each return from episode ``start`` on minus the median of its ``width`` neighbours (itself included),
    where the whole neighbourhood lies within the run."""
    half = width // 2
    return np.array(
        [
            returns[i] - np.median(returns[i - half : i + half + 1])
            for i in range(max(start, half), len(returns) - half)
        ]
    )


def noise_fall_quantile(
    spread: float, n_episodes: int, quantile: float = 0.95, n_runs: int = 2000, seed: int = 0
) -> float:
    """The ``quantile`` of the largest fall of a :data:`WINDOW`-episode mean of ``n_episodes`` independent
    normal returns of standard deviation ``spread`` about a flat mean, over ``n_runs`` simulated runs."""
    rng = np.random.default_rng(seed)
    falls = [largest_fall(running_mean(rng.normal(0.0, spread, n_episodes)))[0] for _ in range(n_runs)]
    return float(np.quantile(falls, quantile))


def _per_decision_imagined(episode: dict[str, Any], horizon: int) -> float:
    score = episode.get("plan_extrinsic", episode.get("plan_best_score"))
    return float("nan") if score is None else score / horizon


def job_falls(job: JobRecords) -> dict[str, Any]:
    """The largest fall of one finished job, its noise floor, and what moved between peak and trough."""
    assert job.start is not None
    returns = np.array([e["return"] for e in job.episodes], dtype=float)
    hyperparameters, decisions = job.start["hyperparameters"], job.start["decisions_per_episode"]
    warm_up = -(-hyperparameters.get("learning_starts", 100) // decisions)  # SB3's default learning_starts
    means = running_mean(returns[warm_up:])
    fall, peak, trough = largest_fall(means)
    # The running mean's index i ends at episode warm_up + i + WINDOW (1-based).
    peak_episode, trough_episode = warm_up + peak + WINDOW, warm_up + trough + WINDOW
    residuals = noise_residuals(returns)
    spread = float(residuals.std(ddof=1)) if len(residuals) > 1 else float("nan")
    floor = noise_fall_quantile(spread, len(returns) - warm_up) if np.isfinite(spread) else float("nan")
    horizon = hyperparameters.get("horizon", 1)
    imagined = np.array([_per_decision_imagined(e, horizon) for e in job.episodes])
    real = returns / decisions

    def window(values: np.ndarray, end_episode: int) -> float:
        part = values[end_episode - WINDOW : end_episode]
        return float(np.nanmean(part)) if np.isfinite(part).any() else float("nan")

    moved = {"real_per_decision": [window(real, peak_episode), window(real, trough_episode)]}
    if np.isfinite(imagined).any():
        moved["imagined_per_decision"] = [window(imagined, peak_episode), window(imagined, trough_episode)]
    for key in SIGNALS:
        values = np.array([e.get(key, np.nan) for e in job.episodes], dtype=float)
        if np.isfinite(values).any():
            moved[key] = [window(values, peak_episode), window(values, trough_episode)]
    planned = np.isfinite(imagined)
    correlation = (
        rank_correlation(th.as_tensor(imagined[planned]), th.as_tensor(real[planned]))
        if planned.sum() > 2
        else float("nan")
    )
    return dict(
        seed=job.start["seed"], warm_up_episodes=warm_up, fall=fall, peak_episode=peak_episode,
        trough_episode=trough_episode,
        peak_mean=float(means[peak]), trough_mean=float(means[trough]), noise_spread=spread,
        noise_fall_95=floor, beyond_noise=bool(fall > floor), moved=moved,
        imagined_real_rank_correlation=correlation, commit=job.start["commit"],
    )  # fmt: skip


def study(results_dir: Path, suite: str, task: str, profile: str) -> dict[str, Any]:
    """:func:`job_falls` of every finished job of ``suite``'s ``task`` at ``profile``, by algorithm."""
    jobs = [
        j for j in load_results(results_dir, suite, profile)
        if j.finished and j.start is not None and j.start["task"] == task
    ]  # fmt: skip
    if not jobs:
        raise SystemExit(f"no finished {suite} jobs of {task} at the {profile} profile in {results_dir}")
    out: dict[str, list[dict[str, Any]]] = {}
    for job in sorted(jobs, key=lambda j: (j.start["algorithm"], j.start["seed"])):
        out.setdefault(job.start["algorithm"], []).append(job_falls(job))
    return dict(suite=suite, task=task, profile=profile, date=now(), algorithms=out)


def _fmt(pair: list[float], digits: int = 3) -> str:
    return f"{pair[0]:.{digits}g} -> {pair[1]:.{digits}g}"


def markdown(result: dict[str, Any]) -> str:
    """The study as a table per algorithm: one row per seed."""
    lines = [
        f"# Falls of the return: {result['suite']} {result['task']} ({result['profile']} profile)", "",
        f"- date: {result['date']}; job files read: every finished job of the task",
        f"- fall: the largest drop of the {WINDOW}-episode mean return from a running peak to a later trough,"
        " among the windows after the random warm-up (episodes are the windows' last)",
        "- noise 95%: the 95th percentile of that fall for independent returns of the residual spread (each"
        f" return minus its {NEIGHBOURHOOD}-episode median, from episode {NOISE_FROM}) about a flat mean",
        f"- peak -> trough: each signal's mean over the {WINDOW} episodes of the peak's window and of the"
        " trough's; imagined: the chosen plan's score (AIF: its extrinsic term) over the horizon",
        "- rho: Spearman's rank correlation of the imagined and the real return per decision over the"
        " planned episodes", "",
    ]  # fmt: skip
    for algorithm, rows in result["algorithms"].items():
        keys = sorted({k for r in rows for k in r["moved"] if k != "real_per_decision"})
        lines += [f"## {algorithm}", ""]
        header = ["seed", "fall (episodes)", "noise spread", "noise 95%", "real / decision", *keys, "rho"]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in rows:
            cells = [
                str(r["seed"]),
                f"{r['fall']:.1f} ({r['peak_episode']} -> {r['trough_episode']})",
                f"{r['noise_spread']:.1f}",
                f"{r['noise_fall_95']:.1f}" + (" (fall beyond)" if r["beyond_noise"] else ""),
                _fmt(r["moved"]["real_per_decision"]),
                *(_fmt(r["moved"][k]) if k in r["moved"] else "-" for k in keys),
                f"{r['imagined_real_rank_correlation']:.2f}",
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--results-dir", type=Path, default=Path(__file__).parents[1] / "results")
    parser.add_argument("--suite", default="ch6")
    parser.add_argument("--task", default="half_cheetah_run")
    parser.add_argument("--profile", default="cpu")
    args = parser.parse_args(argv)
    result = study(args.results_dir, args.suite, args.task, args.profile)
    folder = args.results_dir / args.suite / args.profile / args.task  # beside the task's job folders
    (folder / "falls.json").write_text(json.dumps(result, indent=1) + "\n")
    (folder / "falls.md").write_text(markdown(result))
    print(markdown(result))


if __name__ == "__main__":
    main()
