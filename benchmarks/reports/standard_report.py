"""Report of the ``standard`` suite: returns at the field's budget beside the published anchors.

Per task, from the ``eval`` records (deterministic evaluations on a separate env, the quantity the
anchors report):

- the return at the budget (the last evaluation, at 100k env steps after action repeat): mean ± sample
  std over seeds, IQM with rliable's 95% stratified-bootstrap interval, the seeds;
- the env steps each seed needed to reach 50% and 90% of TD-MPC2's published return at the budget (its
  first evaluation at or above it);
- wall time per job and decisions per second (training only: evaluations excluded), on the machine
  that ran the job;
- beside them the published rows of :data:`ANCHORS_PATH` (agent, budget, mean, seeds, source): in the
  tables and as markers on the curves, never in our statistics.

Curves: evaluation return against env steps (after action repeat), mean over the finished seeds with a
min-max band (the running seeds' while none has finished), and the training episodes' returns (thin)
beside them.
"""

from __future__ import annotations

import csv
from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from benchmarks.harness import store
from benchmarks.harness.machine import describe_commit, describe_machine
from benchmarks.harness.store import JobRecords
from benchmarks.reports.stats import BOOTSTRAP_REPS, interval, mean_std
from benchmarks.reports.tables import markdown_table
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.registry import SUITES
from benchmarks.suites.tasks import TASKS

ANCHORS_PATH = Path(__file__).resolve().parents[1] / "suites" / "anchors.csv"
UNIT = "env steps (after action repeat)"
REPORT_NAME = "report.md"
CURVES_NAME = "curves.png"
#: The anchor whose budget return the thresholds are fractions of.
REFERENCE_AGENT = "TD-MPC2"
THRESHOLDS = (0.5, 0.9)


@dataclass(frozen=True)
class Anchor:
    """A published result: ``mean`` return of ``agent`` on ``task`` after ``budget`` env steps."""

    agent: str
    task: str
    budget: int
    unit: str
    mean: float
    seeds: int | None
    source: str


def load_anchors(path: Path = ANCHORS_PATH) -> list[Anchor]:
    """The published rows (a CSV with the :class:`Anchor` fields as its header)."""
    with open(path, newline="") as f:
        return [
            Anchor(
                r["agent"],
                r["task"],
                int(r["budget"]),
                r["unit"],
                float(r["mean"]),
                int(r["seeds"]) if r["seeds"] else None,
                r["source"],
            )
            for r in csv.DictReader(f)
        ]


def eval_curve(job: JobRecords) -> tuple[np.ndarray, np.ndarray]:
    """Env steps (after action repeat) and mean return of each evaluation of a job."""
    steps = np.array([e["env_steps_after_repeat"] for e in job.evals], dtype=np.int64)
    return steps, np.array([e["mean_return"] for e in job.evals], dtype=np.float64)


def steps_to_reach(job: JobRecords, threshold: float) -> int | None:
    """Env steps of the job's first evaluation whose mean return is at least ``threshold``; None if none."""
    steps, returns = eval_curve(job)
    reached = np.flatnonzero(returns >= threshold)
    return int(steps[reached[0]]) if reached.size else None


def budget_return(job: JobRecords) -> float | None:
    """Mean return of the evaluation at the job's budget, None before it."""
    budget = job.start["budget_env_steps"]
    at_budget = [e["mean_return"] for e in job.evals if e["env_steps_after_repeat"] == budget]
    return at_budget[-1] if at_budget else None


def decisions_per_second(job: JobRecords) -> float:
    """Training decisions per second of a finished job: its steps over its wall time less evaluations."""
    return job.done["env_steps"] / max(job.done["wall_time"] - job.done.get("eval_time", 0.0), 1e-9)


def _steps_text(values: list[int | None]) -> str:
    shown = ", ".join("not reached" if v is None else f"{v / 1000:g}k" for v in values)
    return f"{shown} ({sum(v is not None for v in values)}/{len(values)} seeds)"


def _duration(seconds: float) -> str:
    return f"{seconds / 3600:.2f} h" if seconds >= 3600 else f"{seconds / 60:.1f} min"


def _spread(values: list[float], mean: str, std: str) -> str:
    """``mean ± std`` over several seeds; one seed has no spread to show."""
    return f"{mean} ± {std}" if len(values) > 1 else f"{mean} (one seed)"


def _our_rows(jobs: list[JobRecords], reference: float | None) -> list[dict[str, str]]:
    by_algorithm: dict[str, list[JobRecords]] = defaultdict(list)
    for job in jobs:
        if job.finished and budget_return(job) is not None:
            by_algorithm[job.start["algorithm"]].append(job)
    rows = []
    for algorithm, finished in sorted(by_algorithm.items()):
        finished.sort(key=lambda j: j.start["seed"])
        returns = [budget_return(j) for j in finished]
        mean, std = mean_std(returns)
        iqm = interval(returns, "iqm")
        walls = [j.done["wall_time"] for j in finished]
        rows.append(
            {
                "agent": f"{algorithm} (ours)",
                f"budget, {UNIT}": f"{finished[0].start['budget_env_steps']:,}",
                "seeds": ",".join(str(j.start["seed"]) for j in finished),
                "return at budget: mean ± std": _spread(returns, f"{mean:.1f}", f"{std:.1f}"),
                "IQM [95% CI]": f"{iqm.estimate:.1f} [{iqm.low:.1f}, {iqm.high:.1f}] (n={iqm.n})",
                **{
                    f"to {t:.0%} of {REFERENCE_AGENT}, {UNIT}": (
                        _steps_text([steps_to_reach(j, t * reference) for j in finished])
                        if reference
                        else "-"
                    )
                    for t in THRESHOLDS
                },
                "wall time per job": _spread(
                    walls, _duration(float(np.mean(walls))), _duration(mean_std(walls)[1])
                ),
                "decisions/s": f"{np.mean([decisions_per_second(j) for j in finished]):.1f}",
                "source": "this report's jobs",
            }
        )
    return rows


def _anchor_rows(anchors: list[Anchor], keys: list[str]) -> list[dict[str, str]]:
    rows = []
    for a in anchors:
        row = dict.fromkeys(keys, "-")
        row.update(
            {
                "agent": f"{a.agent} (published)",
                f"budget, {UNIT}": f"{a.budget:,}",
                "seeds": "?" if a.seeds is None else f"{a.seeds} seeds",
                "return at budget: mean ± std": f"{a.mean:g}",
                "source": a.source,
            }
        )
        rows.append(row)
    return rows


def task_section(task: str, profile: str, jobs: list[JobRecords], anchors: list[Anchor]) -> str:
    """Settings line, results table (ours, then the anchors) and unfinished jobs of one task."""
    settings = PROFILES[profile].settings(task, "standard")
    budget = settings.env_steps
    task_anchors = [a for a in anchors if a.task == task]
    # The thresholds are fractions of the reference's return at our budget; none at another budget.
    reference = next(
        (a.mean for a in task_anchors if a.agent == REFERENCE_AGENT and a.budget == budget), None
    )
    lines = [
        f"## {task}",
        "",
        f"`{TASKS[task].env_id}`: {settings.episode_steps}-step episodes, action repeat "
        f"{settings.action_repeat} ({settings.decisions} decisions per episode), budget "
        f"{budget:,} {UNIT} = {settings.total_timesteps:,} decisions; return = mean over "
        f"{settings.eval_episodes} deterministic evaluation episodes on a separate env at {budget:,} {UNIT}."
        + (f" {REFERENCE_AGENT}'s published return there: {reference:g}." if reference else ""),
        "",
    ]
    ours = _our_rows(jobs, reference)
    if ours:
        lines.append(markdown_table(ours + _anchor_rows(task_anchors, list(ours[0]))))
    else:
        lines.append("No finished job yet.\n")
        if task_anchors:
            keys = ["agent", f"budget, {UNIT}", "seeds", "return at budget: mean ± std", "source"]
            lines.append(markdown_table(_anchor_rows(task_anchors, keys)))
    running = [j for j in jobs if not j.finished]
    for job in sorted(running, key=lambda j: (j.start["algorithm"], j.start["seed"])):
        last = job.evals[-1] if job.evals else None
        progress = (
            f"last evaluation at {last['env_steps_after_repeat']:,} {UNIT}" if last else "no evaluation yet"
        )
        where = f", resumed {len(job.resumes)}x" if job.resumes else ""
        lines.append(
            f"- unfinished: {job.start['algorithm']} seed {job.start['seed']}: {len(job.episodes)} training "
            f"episodes, {progress}{where}"
        )
    return "\n".join(lines) + "\n"


def _header(profile: str, jobs: list[JobRecords]) -> str:
    starts = [j.start for j in jobs]
    finished = [j for j in jobs if j.finished]
    commits: dict[str, int] = defaultdict(int)
    for s in starts:
        commits[describe_commit(s.get("commit"))] += 1
    resumed: dict[str, int] = defaultdict(int)
    for r in (r for j in jobs for r in j.resumes):
        resumed[describe_commit(r.get("commit"))] += 1
    machines = {describe_machine(s.get("machine", {})) for s in starts}
    lines = [
        f"# Standard benchmarks: profile `{profile}`",
        "",
        f"- generated: {store.now()} by `python -m benchmarks report --suite standard --profile {profile}`",
        f"- jobs: {len(finished)} finished, {len(jobs) - len(finished)} unfinished",
        "- commit: " + "; ".join(f"{c} ({n} jobs)" for c, n in sorted(commits.items())),
        *(
            ["- resumed from checkpoints by: " + "; ".join(f"{c} ({n}x)" for c, n in sorted(resumed.items()))]
            if resumed
            else []
        ),  # fmt: skip
        *(f"- machine: {m}" for m in sorted(machines)),
        "- threads per job: " + ", ".join(sorted({str(s.get("torch_threads")) for s in starts})),
        f"- unit: {UNIT}, i.e. simulator steps; decisions = env steps / action repeat",
        f"- statistics over our seeds: mean ± sample std; IQM with rliable's 95% stratified-bootstrap "
        f"interval ({BOOTSTRAP_REPS} resamples; = the mean for < 4 seeds, and 3 seeds have only 10 distinct "
        "resamples); published rows are the papers' means, shown beside ours and never pooled with them",
        "- decisions/s: training decisions over the job's wall time less its evaluations, one job at a time "
        "on a shared machine",
        "",
    ]
    return "\n".join(lines) + "\n"


def plot_curves(
    by_task: dict[str, list[JobRecords]], anchors: list[Anchor], profile: str, path: Path
) -> None:
    """One panel per task: evaluation return (mean over seeds, min-max band) and training episodes' return
    (thin) against env steps after action repeat; published returns as markers at their budget."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = list(by_task)
    n_cols = min(len(tasks), 2)
    n_rows = -(-len(tasks) // n_cols)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(6.4 * n_cols, 5.6 * n_rows), squeeze=False)
    for ax in axes.flat[len(tasks) :]:
        ax.axis("off")
    agents = list(dict.fromkeys(a.agent for a in anchors))
    marker = {agent: "os^Dv<>ph"[k % 9] for k, agent in enumerate(agents)}  # one marker per agent
    # One colour per agent, on every panel and in every report: the suite's order, then any other agent.
    ran = sorted({j.start["algorithm"] for task_jobs in by_task.values() for j in task_jobs})
    ours = list(dict.fromkeys([*SUITES["standard"].algorithms, *ran]))
    color = {algorithm: f"C{k % 10}" for k, algorithm in enumerate(ours)}
    for ax, task in zip(axes.flat, tasks):
        jobs = [j for j in by_task[task] if j.evals]
        budget = PROFILES[profile].settings(task, "standard").env_steps
        by_algorithm: dict[str, list[JobRecords]] = defaultdict(list)
        for j in jobs:
            by_algorithm[j.start["algorithm"]].append(j)
        for algorithm, algo_jobs in sorted(by_algorithm.items()):
            # The finished seeds (as the table); a running job's curve only while none has finished.
            finished = [j for j in algo_jobs if j.finished]
            state = "" if finished else ", running"
            algo_jobs = finished or algo_jobs
            n = min(len(j.evals) for j in algo_jobs)  # points every seed has reached
            x = eval_curve(algo_jobs[0])[0][:n]
            y = np.stack([eval_curve(j)[1][:n] for j in algo_jobs])
            seeds = f"{len(algo_jobs)} seed{'s' if len(algo_jobs) > 1 else ''}{state}"
            (line,) = ax.plot(
                x, y.mean(0), "-o", ms=3, lw=1.5, color=color[algorithm], label=f"{algorithm} eval ({seeds})"
            )
            ax.fill_between(x, y.min(0), y.max(0), color=line.get_color(), alpha=0.2, lw=0)
            for j in algo_jobs:
                repeat = j.start["action_repeat"]
                steps = [e["env_steps"] * repeat for e in j.episodes]
                ax.plot(steps, [e["return"] for e in j.episodes], color=line.get_color(), lw=0.5, alpha=0.4)
            ax.plot([], [], color=line.get_color(), lw=0.5, alpha=0.6, label=f"{algorithm} training episodes")
        for a in (a for a in anchors if a.task == task):
            ax.plot([a.budget], [a.mean], marker[a.agent], color="k", mfc="none", ms=7,
                    label=f"{a.agent} (published, {a.budget // 1000}k)")  # fmt: skip
        ax.set_title(task.replace("_", " "))
        ax.set_xlabel(UNIT)
        ax.set_ylabel("episode return")
        ax.set_xlim(0, budget * 1.04)
        low, high = ax.get_ylim()
        ax.set_ylim(min(low, 0.0), high + 0.04 * (high - min(low, 0.0)))  # from 0, markers unclipped
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.suptitle(
        f"suite standard, profile {profile}: deterministic evaluation, mean over seeds (band: min-max); "
        "markers: published"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def write_report(results_dir: Path, profile: str) -> tuple[Path, Path, str]:
    """Write ``report.md`` and ``curves.png`` in ``<results>/standard/<profile>/``.

    :return: the two paths and the markdown text.
    """
    jobs = [j for j in store.load_results(results_dir, "standard", profile) if j.start is not None]
    by_task: dict[str, list[JobRecords]] = {task: [] for task in SUITES["standard"].tasks}
    for j in jobs:
        by_task[j.start["task"]].append(j)
    anchors = load_anchors()
    out = Path(results_dir) / "standard" / profile
    text = _header(profile, jobs) + "\n".join(task_section(t, profile, by_task[t], anchors) for t in by_task)
    text += f"\n![evaluation returns against {UNIT}]({CURVES_NAME})\n"
    out.mkdir(parents=True, exist_ok=True)
    (out / REPORT_NAME).write_text(text)
    plot_curves(by_task, anchors, profile, out / CURVES_NAME)
    return out / REPORT_NAME, out / CURVES_NAME, text
