"""The headline results table of the README and the docs' front page, written from the job files.

``python -m benchmarks report`` writes it to ``results/headline.md`` and between the README's
:data:`BEGIN` and :data:`END` markers, so that the front page never holds a number by hand; a test checks
that the README's copy equals what the files give.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from pathlib import Path

from benchmarks.harness import store
from benchmarks.reports.report import summarise_seed
from benchmarks.reports.standard_report import budget_return, load_anchors
from benchmarks.reports.stats import mean_std

NAME = "headline.md"
BEGIN, END = "<!-- headline results: written by `python -m benchmarks report` -->", "<!-- end headline -->"
#: The agents' columns, in order, and their names on the page.
COLUMNS = {"aif": "AIF", "chi": "CHI", "cem-mpc": "CEM-MPC", "sac": "SAC"}
#: The published agent of the last column, read from the standard suite's anchors (never pooled with ours).
REFERENCE = "TD-MPC2"


@dataclass(frozen=True)
class Headline:
    """One row: a task of a suite and the statistic that sums it up.

    :param suite: suite name.
    :param profile: profile name.
    :param task: task name.
    :param metric: ``"success rate"`` (share of successful episodes), ``"success after the first"`` (the
        share of the episodes after the first successful one that succeed), ``"return"`` (mean return
        over all of a job's episodes) or ``"return at budget"`` (the mean return of the deterministic
        evaluation at the job's budget, the published results' quantity); per seed, then mean ± std over
        the seeds.
    :param claim: the thesis claim the row bears on, for the page, or None.
    """

    suite: str
    profile: str
    task: str
    metric: str
    claim: int | None


HEADLINES = (
    Headline("quick", "cpu", "mountain_car", "success rate", 1),
    Headline("quick", "cpu", "mountain_car", "success after the first", 1),
    Headline("ch3", "cpu", "cup_catch", "return", 3),
    Headline("ch3", "cpu", "half_cheetah_run", "return", 4),
    Headline("ch3", "cpu", "half_cheetah_flip", "return", 4),
    Headline("ch6", "cpu", "half_cheetah_run", "return", 7),
    *(
        Headline("standard", "standard", task, "return at budget", None)
        for task in ("cheetah_run", "walker_walk", "cup_catch", "half_cheetah")
    ),
)


#: AIF options that are off by default, named under the table where a row's AIF jobs used them.
NOTED_OPTIONS = {"terminal_value": "a learned value past the planning horizon (`terminal_value=True`)"}


def _statistic(job: store.JobRecords, metric: str) -> float | None:
    if metric == "return at budget":
        return budget_return(job)
    seed = summarise_seed(job)
    if metric == "success rate":
        return seed.success_rate
    return seed.success_after_first if metric == "success after the first" else seed.mean_return


def headline_markdown(results_dir: Path, headlines: tuple[Headline, ...] = HEADLINES) -> str:
    """The table: one row per entry of ``headlines`` that has finished jobs, mean ± std over seeds.

    :param results_dir: root of the results tree.
    :param headlines: the rows (default :data:`HEADLINES`).
    """
    lines = [
        "| task (suite, profile) | env steps per job (after action repeat) | seeds | statistic | claim | "
        + " | ".join(COLUMNS.values())
        + f" | {REFERENCE} (published) |",
        "|" + "---|" * (6 + len(COLUMNS)),
    ]
    anchors = {(a.task, a.budget): a.mean for a in load_anchors() if a.agent == REFERENCE}
    notes: dict[str, list[str]] = defaultdict(list)  # option -> the rows whose AIF jobs used it
    for h in headlines:
        jobs = [j for j in store.load_results(results_dir, h.suite, h.profile) if j.finished]
        by_algorithm: dict[str, list[float]] = defaultdict(list)
        seeds, budgets = set(), set()
        for job in jobs:
            if job.path.parent.parent.name != h.task or job.start["algorithm"] not in COLUMNS:
                continue
            for option in NOTED_OPTIONS:
                row = f"{h.task} ({h.suite})"
                used = job.start["algorithm"] == "aif" and job.start.get("hyperparameters", {}).get(option)
                if used and row not in notes[option]:
                    notes[option].append(row)
            seeds.add(job.start["seed"])
            # Older job files name the budget in decisions only.
            start = job.start
            budgets.add(start.get("budget_env_steps", start["total_timesteps"] * start["action_repeat"]))
            value = _statistic(job, h.metric)
            if value is not None:
                by_algorithm[job.start["algorithm"]].append(value)
        if not by_algorithm:
            continue
        fmt = ".1f" if h.metric.startswith("return") else ".2f"
        cells = []
        for algorithm in COLUMNS:
            values = by_algorithm.get(algorithm)
            mean, std = mean_std(values) if values else (None, None)
            cell = "–" if not values else f"{mean:{fmt}} ± {std:{fmt}}"
            if values and len(values) < len(seeds):  # e.g. success after the first, of the seeds with one
                cell += f" (n={len(values)})"
            cells.append(cell)
        budget = ", ".join(f"{b:,}" for b in sorted(budgets))
        published = (
            anchors.get((h.task, *budgets)) if h.metric == "return at budget" and len(budgets) == 1 else None
        )
        claim = "–" if h.claim is None else h.claim
        lines.append(
            f"| {h.task} ({h.suite}, {h.profile}) | {budget} | {len(seeds)} | {h.metric} | {claim} | "
            + " | ".join(cells)
            + f" | {'–' if published is None else f'{published:g}'} |"
        )
    for option, rows in notes.items():
        if rows:
            lines.append(f"\nAIF on {', '.join(rows)} adds {NOTED_OPTIONS[option]}, which is off by default.")
    return "\n".join(lines) + "\n"


def splice(page: str, table: str) -> str:
    """``page`` with the text between :data:`BEGIN` and :data:`END` replaced by ``table``.

    :param page: the page's text.
    :param table: the new block.
    """
    if BEGIN not in page or END not in page:
        raise ValueError(f"the page has no headline block ({BEGIN!r} ... {END!r})")
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table}{END}{tail}"


def write_headline(results_dir: Path, readme: Path | None) -> Path:
    """Write ``results_dir/headline.md`` and, where ``readme`` is given, the README's headline block.

    :param results_dir: root of the results tree.
    :param readme: the README to update, or None.
    :return: the path of ``headline.md``.
    """
    table = headline_markdown(results_dir)
    path = Path(results_dir) / NAME
    path.write_text(table)
    if readme is not None:
        readme.write_text(splice(readme.read_text(), table))
    return path
