"""Reports: markdown tables headed by what ran, and learning-curve PNGs, from the job files.

Per (task, algorithm) every finished seed gives one number per statistic (its mean return per episode,
its success rate, ...); the table shows their mean ± sample std over seeds, and for the return the
interquartile mean and for the success rate the mean, each with rliable's 95% stratified-bootstrap interval
and the number of seeds behind it. Unfinished jobs are listed, not counted.

The curves are drawn against env steps on a grid common to the seeds: a successful agent gets more,
shorter episodes, so averaging by episode number would average a shrinking set of seeds. At each grid
point every seed contributes the value of its last episode finished by then, and points that not every
seed has reached are left out, so each point holds all the seeds its legend counts.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.harness import store
from benchmarks.harness.machine import describe_commit, describe_machine
from benchmarks.harness.store import JobRecords
from benchmarks.reports import ch4_report, ch5_report, ch61_report, standard_report
from benchmarks.reports.claims import Verdict, claims_markdown, evaluate
from benchmarks.reports.stats import BOOTSTRAP_REPS, interval, mean_std
from benchmarks.reports.tables import markdown_table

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
    success_after_first: float | None = None
    compile_seconds: float | None = None


def summarise_seed(job: JobRecords) -> SeedSummary:
    """One job's statistics; episodes are numbered from 1."""
    eps = job.episodes
    returns = [e["return"] for e in eps]
    flags = [e["success"] for e in eps if e.get("success") is not None]
    first = next((e["episode"] for e in eps if e.get("success")), None)
    later = [bool(e["success"]) for e in eps if first is not None and e["episode"] > first]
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
        success_after_first=float(np.mean(later)) if later else None,
        compile_seconds=done.get("compile_seconds"),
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
        success = [s.success_rate for s in seeds if s.success_rate is not None]
        rows.append(
            {
                "algorithm": algorithm,
                "seeds": ", ".join(str(s.seed) for s in seeds),
                "episodes": ", ".join(str(s.episodes) for s in seeds),
                "first success (episode, per seed)": ", ".join(_first_success(s) for s in seeds),
                "return / episode": _pm(returns),
                "return IQM [95% CI] (n seeds)": str(interval(returns)),
                "success rate": _pm(success),
                "success rate [95% CI] (n seeds)": str(interval(success, "mean")) if success else "–",
                "success after the first success": _pm([s.success_after_first for s in seeds]),
                "final coverage": _pm([s.final_coverage for s in seeds]),
                "plan ms / step": _pm([s.plan_time_ms for s in seeds], ".1f"),
                "wall time s": _pm([s.wall_time for s in seeds], ".0f"),
                "of which compiling s": _pm([s.compile_seconds for s in seeds], ".0f"),
                "final maze coverage": _pm([s.final_maze_coverage for s in seeds]),
            }
        )
    # Columns that no row fills: the maze coverage (Ant Maze only), compile times (compiled planners only).
    for column in ("final maze coverage", "of which compiling s"):
        if all(r[column] == "–" for r in rows):
            for r in rows:
                del r[column]
    return rows


def _unique(values: list[Any]) -> list[Any]:
    out: list[Any] = []
    for v in values:
        if v not in out:
            out.append(v)
    return out


def _commit_text(starts: list[dict[str, Any]]) -> str:
    """The commit of every job: one commit for all, or each commit with the task/algorithm seeds it ran
    (a suite's results should come from one clean commit; where they do not, the reader sees which)."""
    groups: dict[str, dict[str, list[int]]] = defaultdict(lambda: defaultdict(list))
    for start in starts:
        groups[describe_commit(start.get("commit"))][f"{start['task']}/{start['algorithm']}"].append(
            start["seed"]
        )
    if len(groups) == 1:
        return f"{next(iter(groups))}, all {len(starts)} jobs"
    return "; ".join(
        f"{name}: "
        + ", ".join(f"{key} seeds {','.join(map(str, sorted(seeds)))}" for key, seeds in sorted(jobs.items()))
        for name, jobs in sorted(groups.items())
    )


def header(suite: str, profile: str, jobs: list[JobRecords]) -> str:
    """What ran: profile, machines, dates, commits, devices and threads, job counts."""
    starts = [j.start for j in jobs if j.start]
    finished = [j for j in jobs if j.finished]
    commit_text = _commit_text(starts)
    began = min((s["started_at"] for s in starts), default="?")
    ended = max((j.done["finished_at"] for j in finished), default="?")
    lines = [
        f"# Benchmark report: suite `{suite}`, profile `{profile}`",
        "",
        f"- generated: {store.now()} by `python -m benchmarks report`",
        f"- jobs: {len(finished)} finished, {len(jobs) - len(finished)} unfinished; ran {began} to {ended}",
        f"- commit: {commit_text or 'unknown'}",
        *(f"- machine: {describe_machine(m)}" for m in _unique([s.get("machine", {}) for s in starts])),
        "- device, torch threads per job: "
        + ", ".join(
            f"{d} x {t}" for d, t in _unique([(s.get("device"), s.get("torch_threads")) for s in starts])
        ),
        "- statistics over seeds: each seed's mean return per episode, its success rate etc.; "
        "mean ± sample std; IQM = interquartile mean (mean of the middle 50%, = mean for < 4 seeds); "
        f"95% intervals from rliable's stratified bootstrap over seeds ({BOOTSTRAP_REPS} resamples), "
        "n = the seeds behind each (n seeds have only C(2n-1, n) distinct resamples: 10 for 3, 126 for 5, "
        "so intervals of fewer than 5 seeds say little); episodes numbered from 1",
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
            f"budget {budget} full-length episodes = {steps:,} decisions = {steps * repeat:,} env steps "
            "(after action repeat) per job"
            + ("; an episode ends early at the goal, leaving room for more episodes." if has_goal else ".")
        )
    seeds = sorted({j.start["seed"] for j in finished})
    lines += ["", f"Seeds: {', '.join(map(str, seeds)) or 'none finished'}.", ""]
    unfinished = [j.describe() for j in jobs if not j.finished]
    if unfinished:
        lines += [f"Unfinished (not counted): {', '.join(unfinished)}.", ""]
    lines.append(markdown_table(table_rows(dict(sorted(by_algorithm.items())))))
    return "\n".join(lines)


#: Curve panels: (record key, axis label, the quantity is never negative). ``success`` is the share of
#: successful episodes so far; a panel appears where its values vary.
CURVE_KEYS = (
    ("return", "episode return", False),
    ("success", "success rate (episodes so far)", True),
    ("coverage", "state coverage (share of grid cells visited)", True),
    ("maze_coverage", "maze coverage (share of free cells visited)", True),
    ("plan_amortised_std", "CHI prior: actor's action std", True),
    ("plan_kl_init_final", "KL(initial ‖ final plan) per step", True),
    ("plan_iterations", "planner iterations per step", True),
)

#: Keys plotted on a symmetric log scale: a collapsed plan makes KL(initial || final) span many decades.
LOG_SCALE_KEYS = frozenset({"plan_kl_init_final"})

#: Points of the common env-step grid of a task's curves.
GRID_POINTS = 60


def seed_curve(job: JobRecords, key: str) -> tuple[np.ndarray, np.ndarray]:
    """The env steps at the end of each episode that has ``key``, and its value (for ``"success"``: the
    share of successful episodes up to that one)."""
    if key == "success":
        eps = [e for e in job.episodes if e.get("success") is not None]
        flags = np.array([bool(e["success"]) for e in eps], dtype=np.float64)
        values = np.cumsum(flags) / np.arange(1, flags.size + 1)
    else:
        eps = [e for e in job.episodes if key in e]
        values = np.array([e[key] for e in eps], dtype=np.float64)
    return np.array([e["env_steps"] for e in eps], dtype=np.float64), values


def grid_curve(jobs: list[JobRecords], key: str, grid: np.ndarray) -> tuple[np.ndarray, ...]:
    """Grid points that every seed has reached, and the mean, min and max over the seeds there.

    Each seed's value at a grid point is that of its last episode finished by then (a step function).
    """
    columns = []
    for job in jobs:
        steps, values = seed_curve(job, key)
        index = np.searchsorted(steps, grid, side="right") - 1
        columns.append(np.where(index >= 0, values[np.maximum(index, 0)] if values.size else np.nan, np.nan))
    table = np.array(columns).reshape(len(jobs), grid.size)
    full = ~np.isnan(table).any(axis=0)
    table = table[:, full]
    return grid[full], table.mean(axis=0), table.min(axis=0), table.max(axis=0)


def _panels(jobs: list[JobRecords]) -> list[tuple[str, str, bool]]:
    """The curve panels of a task: keys recorded with more than one value. A return that is the 0/1
    success indicator is left to the success-rate panel."""
    panels = []
    for key, label, non_negative in CURVE_KEYS:
        values = {v for j in jobs for v in seed_curve(j, key)[1].tolist()}
        if len(values) < 2:
            continue  # not recorded, or constant (a reward-free task's return)
        if key == "return" and values <= {0.0, 1.0} and any(seed_curve(j, "success")[0].size for j in jobs):
            continue
        panels.append((key, label, non_negative))
    return panels


def plot_curves(by_task: dict[str, list[JobRecords]], path: Path, title: str) -> None:
    """One column per task, one panel per quantity that varies: the mean over seeds against env steps on
    a common grid, a min-max band, the seed count in the legend; a dotted line marks a goal change."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    finished = {task: [j for j in jobs if j.finished] for task, jobs in sorted(by_task.items())}
    finished = {task: jobs for task, jobs in finished.items() if jobs}  # a task without one: no column
    panels = {task: _panels(jobs) for task, jobs in finished.items()}
    n_rows = max((len(p) for p in panels.values()), default=0) or 1
    fig, axes = plt.subplots(
        n_rows, len(finished) or 1, figsize=(5.2 * max(len(finished), 1), 3.9 * n_rows), squeeze=False
    )
    for col, (task, jobs) in enumerate(finished.items()):
        by_algorithm: dict[str, list[JobRecords]] = defaultdict(list)
        for j in jobs:
            by_algorithm[j.start["algorithm"]].append(j)
        budget = max(j.start["total_timesteps"] for j in jobs)
        grid = np.linspace(0, budget, GRID_POINTS + 1)[1:]
        # The curves run over decisions; the axis counts env steps after action repeat, the field's unit.
        repeat = max(j.start["action_repeat"] for j in jobs)
        changes = {
            (j.start.get("env_kwargs") or {}).get("goal_change_episode", 0) * j.start["decisions_per_episode"]
            for j in jobs
        } - {0}
        for row in range(n_rows):
            ax = axes[row][col]
            if row >= len(panels[task]):
                ax.axis("off")
                continue
            key, label, non_negative = panels[task][row]
            for algorithm, algo_jobs in sorted(by_algorithm.items()):
                x, mean, low, high = grid_curve(algo_jobs, key, grid)
                if x.size == 0:
                    continue
                (line,) = ax.plot(repeat * x, mean, lw=1.5, label=f"{algorithm} ({len(algo_jobs)} seeds)")
                ax.fill_between(repeat * x, low, high, color=line.get_color(), alpha=0.2, lw=0)
            for change in changes:
                ax.axvline(repeat * change, color="k", ls=":", lw=1, label="goal moves")
            ax.set_title(task.replace("_", " "))
            ax.set_xlabel("env steps (after action repeat)")
            ax.set_ylabel(label)
            if key in LOG_SCALE_KEYS:
                ax.set_yscale("symlog", linthresh=1.0)
            if non_negative:
                ax.set_ylim(bottom=0.0)
            if key == "success":
                ax.set_ylim(top=1.02)
            ax.set_xlim(0, repeat * budget)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    fig.suptitle(f"{title}: mean over seeds (every point holds all of them), band: min-max over seeds")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.45 / fig.get_figheight()))  # room for the title
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_claims(results_dir: Path, profile: str) -> tuple[Path, list[Verdict]]:
    """Write ``<results>/claims-<profile>.md`` from every suite's jobs under ``profile``."""
    verdicts = (
        evaluate(store.load_results(results_dir, None, profile))
        + ch4_report.verdicts(results_dir, profile)
        + ch61_report.verdicts(results_dir, profile)
    )
    verdicts += ch5_report.verdicts(results_dir, profile)
    path = Path(results_dir) / f"claims-{profile}.md"
    path.write_text(claims_markdown(profile, verdicts))
    return path, verdicts


def write_report(results_dir: Path, suite: str, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md`` and ``curves.png`` in ``<results>/<suite>/<profile>/``.

    :return: the two paths and the markdown text.
    """
    if suite == "ch4":
        return ch4_report.write_report(results_dir, profile)
    if suite == "ch5":
        return ch5_report.write_report(results_dir, profile)
    if suite == "ch61":
        return ch61_report.write_report(results_dir, profile)
    if suite == "standard":
        return standard_report.write_report(results_dir, profile)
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
    pairs |= {("ch5", p.parent.name) for p in Path(results_dir).glob("ch5/*/seed*.json")}
    pairs |= {("ch61", p.parents[1].name) for p in Path(results_dir).glob("ch61/*/*/seed*.json")}
    return sorted(pairs)
