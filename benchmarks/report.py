"""Reports: markdown tables headed by what ran, and learning-curve PNGs, from the job files.

Per (task, algorithm) every finished seed gives one number per statistic (its mean return per episode,
its success rate, ...); the table shows their mean ± sample std over seeds, and for the return also the
interquartile mean with a 95% percentile-bootstrap interval over seeds. Unfinished jobs are listed, not
counted.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks import ch4_report, store
from benchmarks.claims import Verdict, claims_markdown, evaluate
from benchmarks.stats import bootstrap_ci, iqm, mean_std
from benchmarks.store import JobRecords

REPORT_NAME = "report.md"
CURVES_NAME = "curves.png"


@dataclass
class SeedSummary:
    """Statistics of one finished job; None where the task or agent does not provide them."""

    seed: int
    episodes: int
    env_steps: int
    mean_return: float
    success_rate: float | None
    first_success: int | None
    final_coverage: float | None
    plan_time_ms: float | None
    wall_time: float
    final_maze_coverage: float | None = None


def summarise_seed(job: JobRecords) -> SeedSummary:
    """One job's statistics; episodes are numbered from 1."""
    eps = job.episodes
    returns = [e["return"] for e in eps]
    flags = [e["success"] for e in eps if e.get("success") is not None]
    first = next((e["episode"] for e in eps if e.get("success")), None)
    coverage = [e["coverage"] for e in eps if "coverage" in e]
    maze = [e["maze_coverage"] for e in eps if "maze_coverage" in e]
    planned = [(e["plan_time_ms"], e["length"]) for e in eps if "plan_time_ms" in e]
    # Mean per planned step: episodes weighted by their length.
    plan = sum(t * n for t, n in planned) / sum(n for _, n in planned) if planned else None
    done = job.done or {}
    return SeedSummary(
        seed=int((job.start or eps[0])["seed"]),
        episodes=len(eps),
        env_steps=int(done.get("env_steps", eps[-1]["env_steps"] if eps else 0)),
        mean_return=float(np.mean(returns)) if returns else float("nan"),
        success_rate=float(np.mean(flags)) if flags else None,
        first_success=first,
        final_coverage=coverage[-1] if coverage else None,
        plan_time_ms=plan,
        wall_time=float(done.get("wall_time", eps[-1]["wall_time"] if eps else 0.0)),
        final_maze_coverage=maze[-1] if maze else None,
    )


def _first_success(seed: SeedSummary) -> str:
    """The episode of first success, ``never``, or a dash where the task records no success."""
    if seed.first_success is not None:
        return str(seed.first_success)
    return "never" if seed.success_rate is not None else "–"


def _pm(values: Sequence[float | None], fmt: str = ".2f") -> str:
    """``mean ± std`` of the non-None values, or a dash."""
    x = [v for v in values if v is not None]
    if not x:
        return "–"
    mean, std = mean_std(x)
    return f"{mean:{fmt}} ± {std:{fmt}}"


def table_rows(by_algorithm: dict[str, list[SeedSummary]]) -> list[dict[str, str]]:
    """One formatted row per algorithm."""
    rows = []
    for algorithm, seeds in by_algorithm.items():
        seeds = sorted(seeds, key=lambda s: s.seed)
        returns = [s.mean_return for s in seeds]
        low, high = bootstrap_ci(returns)
        rows.append(
            {
                "algorithm": algorithm,
                "seeds": ", ".join(str(s.seed) for s in seeds),
                "episodes": ", ".join(str(s.episodes) for s in seeds),
                "first success (episode, per seed)": ", ".join(_first_success(s) for s in seeds),
                "return / episode": _pm(returns),
                "IQM [95% CI]": f"{iqm(returns):.2f} [{low:.2f}, {high:.2f}]",
                "success rate": _pm([s.success_rate for s in seeds]),
                "final coverage": _pm([s.final_coverage for s in seeds]),
                "plan ms / step": _pm([s.plan_time_ms for s in seeds], ".1f"),
                "wall time s": _pm([s.wall_time for s in seeds], ".0f"),
                "final maze coverage": _pm([s.final_maze_coverage for s in seeds]),
            }
        )
    if all(r["final maze coverage"] == "–" for r in rows):  # only Ant Maze records it
        for r in rows:
            del r["final maze coverage"]
    return rows


def markdown_table(rows: list[dict[str, str]]) -> str:
    """A GitHub markdown table of rows sharing the same keys."""
    if not rows:
        return "(no finished jobs)\n"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "|".join("---" for _ in keys) + "|"]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _unique(values: list[Any]) -> list[Any]:
    out: list[Any] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def _machine_line(machine: dict[str, Any]) -> str:
    gpu = machine.get("gpu") or "none"
    return (
        f"{machine.get('platform')}, {machine.get('cpu_count')} CPUs, Python {machine.get('python')}, "
        f"torch {machine.get('torch')}, GPU: {gpu}"
    )


def header(suite: str, profile: str, jobs: list[JobRecords]) -> str:
    """What ran: profile, machines, dates, commits, devices and threads, job counts."""
    starts = [j.start for j in jobs if j.start]
    finished = [j for j in jobs if j.finished]
    commits = _unique([s.get("commit") for s in starts])
    commit_text = ", ".join(
        "unknown (no git)"
        if c is None
        else f"`{c['commit'][:12]}`" + (" (uncommitted changes)" if c["dirty"] else "")
        for c in commits
    )
    began = min((s["started_at"] for s in starts), default="?")
    ended = max((j.done["finished_at"] for j in finished), default="?")
    lines = [
        f"# Benchmark report: suite `{suite}`, profile `{profile}`",
        "",
        f"- generated: {store.now()} by `python -m benchmarks report`",
        f"- jobs: {len(finished)} finished, {len(jobs) - len(finished)} unfinished; ran {began} to {ended}",
        f"- commit: {commit_text or 'unknown'}",
        *(f"- machine: {_machine_line(m)}" for m in _unique([s.get("machine", {}) for s in starts])),
        "- device, torch threads per job: "
        + ", ".join(
            f"{d} x {t}" for d, t in _unique([(s.get("device"), s.get("torch_threads")) for s in starts])
        ),
        "- statistics over seeds: each seed's mean return per episode, its success rate etc.; "
        "mean ± sample std; IQM = interquartile mean (mean of the middle 50%, = mean for < 4 seeds) "
        "with a 95% percentile bootstrap interval (2000 resamples of the seeds); episodes numbered from 1",
    ]
    return "\n".join(lines) + "\n\n"


def task_section(task: str, jobs: list[JobRecords]) -> str:
    """Settings line and table of one task."""
    finished = [j for j in jobs if j.finished]
    by_algorithm: dict[str, list[SeedSummary]] = defaultdict(list)
    for j in finished:
        by_algorithm[j.start["algorithm"]].append(summarise_seed(j))
    settings = _unique(
        [
            (
                s["env_id"],
                s["episode_steps"],
                s["action_repeat"],
                s["decisions_per_episode"],
                s["budget_episodes"],
                s["total_timesteps"],
            )
            for s in (j.start for j in jobs if j.start)
        ]
    )
    has_goal = any(e.get("success") is not None for j in jobs for e in j.episodes)
    lines = [f"## {task}", ""]
    for env_id, raw, repeat, decisions, budget, steps in settings:
        lines.append(
            f"`{env_id}`: episodes of {raw} raw steps, action repeat {repeat} ({decisions} decisions); "
            f"budget {budget} full-length episodes = {steps} env steps (decisions) per job"
            + ("; an episode ends early at the goal, leaving room for more episodes." if has_goal else ".")
        )
    seeds = sorted({j.start["seed"] for j in finished})
    lines += ["", f"Seeds: {', '.join(map(str, seeds)) or 'none finished'}.", ""]
    unfinished = [j.describe() for j in jobs if not j.finished]
    if unfinished:
        lines += [f"Unfinished (not counted): {', '.join(unfinished)}.", ""]
    lines.append(markdown_table(table_rows(dict(sorted(by_algorithm.items())))))
    return "\n".join(lines)


def curve(
    jobs: list[JobRecords], key: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Episode numbers where some seed recorded ``key``, the mean env steps at each, and the mean, min and
    max over the seeds that recorded ``key`` in that episode (planner statistics start at episode 2)."""
    by_episode: dict[int, list[tuple[float, float]]] = defaultdict(list)
    for j in jobs:
        for e in j.episodes:
            if key in e:
                by_episode[e["episode"]].append((e["env_steps"], e[key]))
    episodes = np.array(sorted(by_episode), dtype=int)
    steps = np.array([np.mean([x for x, _ in by_episode[i]]) for i in episodes])
    values = [[y for _, y in by_episode[i]] for i in episodes]
    mean = np.array([np.mean(v) for v in values])
    return episodes, steps, mean, np.array([min(v) for v in values]), np.array([max(v) for v in values])


#: Rows of the curves figure: (record key, x axis); a row appears when some job recorded the key.
CURVE_ROWS = (
    ("return", "episode"),
    ("return", "env steps"),
    ("coverage", "episode"),
    ("maze_coverage", "episode"),
    ("plan_amortised_std", "episode"),
    ("plan_kl_init_final", "episode"),
    ("plan_iterations", "episode"),
)

#: Keys plotted on a symmetric log scale: a collapsed plan makes KL(initial || final) span many decades.
LOG_SCALE_KEYS = frozenset({"plan_kl_init_final"})


def plot_curves(by_task: dict[str, list[JobRecords]], path: Path, title: str) -> None:
    """Return per episode and per env step, coverage (state grid, maze) and CHI's planner statistics,
    where recorded: mean over seeds with a min-max band; a dotted line marks a goal change."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recorded = {k for js in by_task.values() for j in js for e in j.episodes for k in e}
    rows = [(k, x) for k, x in CURVE_ROWS if k in recorded]
    fig, axes = plt.subplots(
        len(rows), len(by_task), figsize=(5 * len(by_task), 3.2 * len(rows)), squeeze=False
    )
    for col, (task, jobs) in enumerate(sorted(by_task.items())):
        by_algorithm: dict[str, list[JobRecords]] = defaultdict(list)
        for j in jobs:
            if j.finished:
                by_algorithm[j.start["algorithm"]].append(j)
        changes = {(j.start.get("env_kwargs") or {}).get("goal_change_episode") for j in jobs if j.start}
        for row, (key, x_axis) in enumerate(rows):
            ax, drawn = axes[row][col], False
            for algorithm, algo_jobs in sorted(by_algorithm.items()):
                episodes, steps, mean, low, high = curve(algo_jobs, key)
                if episodes.size == 0:
                    continue
                x = steps if x_axis == "env steps" else episodes
                (line,) = ax.plot(x, mean, marker="o", ms=3, label=f"{algorithm} ({len(algo_jobs)} seeds)")
                ax.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)
                drawn = True
            if not drawn:
                ax.axis("off")
                continue
            for change in changes - {None}:
                if x_axis == "episode":
                    ax.axvline(change + 0.5, color="k", ls=":", lw=1)
            ax.set_title(f"{task}: {key}")
            ax.set_xlabel(x_axis)
            ax.set_ylabel(key)
            if key in LOG_SCALE_KEYS:
                ax.set_yscale("symlog", linthresh=1.0)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.suptitle(f"{title} (mean over seeds, band: min-max)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_claims(results_dir: Path, profile: str) -> tuple[Path, list[Verdict]]:
    """Write ``<results>/claims-<profile>.md`` from every suite's jobs under ``profile``."""
    verdicts = evaluate(store.load_results(results_dir, None, profile)) + ch4_report.verdicts(
        results_dir, profile
    )
    path = Path(results_dir) / f"claims-{profile}.md"
    path.write_text(claims_markdown(profile, verdicts))
    return path, verdicts


def write_report(results_dir: Path, suite: str, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md`` and ``curves.png`` in ``<results>/<suite>/<profile>/``.

    :return: the two paths and the markdown text.
    """
    if suite == "ch4":
        return ch4_report.write_report(results_dir, profile)
    jobs = store.load_results(results_dir, suite, profile)
    by_task: dict[str, list[JobRecords]] = defaultdict(list)
    for j in jobs:
        by_task[j.path.parent.parent.name].append(j)
    out = Path(results_dir) / suite / profile
    text = header(suite, profile, jobs) + "\n".join(task_section(t, by_task[t]) for t in sorted(by_task))
    text += f"\n![learning curves]({CURVES_NAME})\n"
    (out / REPORT_NAME).write_text(text)
    plot_curves(by_task, out / CURVES_NAME, f"suite {suite}, profile {profile}")
    return out / REPORT_NAME, out / CURVES_NAME, text


def available(results_dir: Path) -> list[tuple[str, str]]:
    """(suite, profile) pairs that have at least one job file."""
    pairs = {(p.parents[3].name, p.parents[2].name) for p in Path(results_dir).glob("*/*/*/*/seed*.jsonl")}
    pairs |= {("ch4", p.parent.name) for p in Path(results_dir).glob(f"ch4/*/{ch4_report.RESULTS_NAME}")}
    return sorted(pairs)
