"""Command line: ``python -m benchmarks {run,report,quick}``; ``--help`` lists suites, algorithms, tasks
and profiles."""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from benchmarks.harness import progress, store
from benchmarks.harness.jobs import Job
from benchmarks.harness.machine import device_problem
from benchmarks.harness.runners import make_runner
from benchmarks.reports.headline import write_headline
from benchmarks.reports.report import available, write_claims, write_report
from benchmarks.suites.algorithms import ALGORITHMS
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.registry import SUITES
from benchmarks.suites.tasks import TASKS

DEFAULT_RESULTS = Path(__file__).resolve().parent / "results"
#: The front page whose headline table ``report`` rewrites (only for the committed results tree).
README = Path(__file__).resolve().parents[1] / "README.md"


def catalogue() -> str:
    """The registries, for the help text."""
    lines = ["suites:"]
    for s in SUITES.values():
        lines.append(
            f"  {s.name:<18} {s.description}\n{'':21}tasks {', '.join(s.tasks)}; algorithms "
            f"{', '.join(s.algorithms)}; seeds {', '.join(map(str, s.seeds))}; profile {s.default_profile}"
        )
        lines += [f"{'':21}{t}: {', '.join(a)}" for t, a in s.task_algorithms.items()]
    lines.append("algorithms:")
    lines += [f"  {a.name:<18} {a.description}" for a in ALGORITHMS.values()]
    lines.append("tasks:")
    lines += [f"  {t.name:<18} {t.description} ({t.env_id})" for t in TASKS.values()]
    lines.append("profiles:")
    lines += [f"  {p.name:<18} {p.description} (device {p.device})" for p in PROFILES.values()]
    return "\n".join(lines)


#: Parallel jobs of ``run`` and ``quick`` alike: one per core, each with cores // jobs torch threads (one),
#: the fastest way through a suite of small-network jobs (and how the committed results ran).
DEFAULT_JOBS = os.cpu_count() or 1


def build_parser(prog: str = "python -m benchmarks") -> argparse.ArgumentParser:
    """The command line; ``prog`` names it in the help (the console script is ``sb3-aif-benchmarks``)."""
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog=prog,
        description="Benchmarks of the active-inference agents against SAC (resumable, one file per job).",
        epilog=catalogue(),
        formatter_class=formatter,
    )
    sub = parser.add_subparsers(dest="command", required=True)

    def common(p: argparse.ArgumentParser) -> None:
        p.add_argument("--results-dir", type=Path, default=DEFAULT_RESULTS, help="root of the results tree")

    def running(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--jobs",
            type=int,
            default=DEFAULT_JOBS,
            help=f"parallel worker processes (default: one per core, {DEFAULT_JOBS} here)",
        )
        p.add_argument(
            "--threads", type=int, default=None, help="torch threads per job (default cores // jobs)"
        )
        p.add_argument("--device", default=None, help="torch device overriding the profile's")
        p.add_argument(
            "--ray",
            default=None,
            metavar="ADDRESS",
            help="run the jobs on a Ray cluster: 'auto' (the one `ray start` made), 'local' (a new "
            "instance on this machine) or an address; workers must share this checkout and --results-dir",
        )
        p.add_argument("--quiet", action="store_true", help="no progress bars (off anyway without a TTY)")
        p.add_argument(
            "--rerun",
            action="store_true",
            help="run finished jobs again; their files are kept as seed<k>.jsonl.previous-<n>",
        )

    run = sub.add_parser(
        "run", help="run (or resume) a suite's jobs", epilog=catalogue(), formatter_class=formatter
    )
    run.add_argument("--suite", required=True, help="suite name")
    run.add_argument("--profile", default=None, help="profile name (default: the suite's)")
    run.add_argument("--task", nargs="+", default=None, help="only these tasks of the suite")
    run.add_argument("--algorithm", nargs="+", default=None, help="only these algorithms of the suite")
    run.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds (default: the suite's)")
    running(run)
    common(run)

    report = sub.add_parser("report", help="write markdown tables and learning curves of finished jobs")
    report.add_argument("--suite", default=None, help="only this suite")
    report.add_argument("--profile", default=None, help="only this profile")
    common(report)

    quick = sub.add_parser("quick", help="run the quick suite (profile cpu), then print and write its report")
    quick.add_argument("--profile", default="cpu", help="profile name (default cpu)")
    running(quick)
    common(quick)
    return parser


def select_jobs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> list[Job]:
    """The jobs the arguments name; ``parser.error`` (exit status 2) for anything unknown."""

    def check(kind: str, names: Sequence[str] | None, known: dict, in_suite: Sequence[str]) -> None:
        for name in names or ():
            if name not in known:
                parser.error(f"unknown {kind} {name!r}; known {kind}s: {', '.join(known)}")
            if name not in in_suite:
                parser.error(
                    f"{kind} {name!r} is not in suite {args.suite!r} (its {kind}s: {', '.join(in_suite)})"
                )

    if args.suite not in SUITES:
        parser.error(f"unknown suite {args.suite!r}; known suites: {', '.join(SUITES)}")
    suite = SUITES[args.suite]
    profile = args.profile or suite.default_profile
    if profile not in PROFILES:
        parser.error(f"unknown profile {profile!r}; known profiles: {', '.join(PROFILES)}")
    if args.seeds is not None and any(seed < 0 for seed in args.seeds):
        parser.error(f"--seeds must be integers >= 0, got {' '.join(map(str, args.seeds))}")
    check("task", args.task, TASKS, suite.tasks)
    check("algorithm", args.algorithm, ALGORITHMS, suite.algorithms)
    jobs = suite.jobs(profile, args.task, args.algorithm, args.seeds)
    if not jobs:
        parser.error(f"no jobs: suite {args.suite!r} runs none of those algorithms on those tasks")
    known = set(PROFILES[profile].tasks)
    missing = sorted({j.task for j in jobs if j.task not in known and f"{args.suite}@{j.task}" not in known})
    if missing:
        parser.error(f"profile {profile!r} has no settings for task(s) {', '.join(missing)}")
    return jobs


def run_jobs(
    jobs: list[Job],
    results_dir: Path,
    n_workers: int,
    threads: int | None,
    device: str | None,
    ray_address: str | None = None,
    quiet: bool = False,
) -> int:
    """Run the unfinished jobs; print one line per job; return the number that failed."""
    todo = [j for j in jobs if store.job_status(j.path(results_dir)) != "done"]
    where = f"on Ray ({ray_address})" if ray_address else f"with {n_workers} worker(s)"
    print(f"{len(jobs)} jobs, {len(jobs) - len(todo)} already done, running {len(todo)} {where}")
    show = progress.wanted(quiet)
    bar = progress.job_bar(len(todo), show)
    start, failed = time.perf_counter(), 0
    runner = make_runner(n_workers, threads, ray_address, progress=show)
    for outcome in runner.run(todo, results_dir, device):
        line = f"[{time.perf_counter() - start:7.1f}s] {outcome.status:8} {outcome.job.key}"
        if outcome.status == "finished":
            line += f": {outcome.episodes} episodes in {outcome.wall_time:.1f}s"
        (bar.write if bar is not None else print)(line)
        sys.stdout.flush()
        if bar is not None:
            bar.update(1)
        if outcome.status == "failed":
            failed += 1
            print(outcome.error, file=sys.stderr)
    if bar is not None:
        bar.close()
    print(f"total wall time {time.perf_counter() - start:.1f}s; {failed} failed", flush=True)
    return failed


def report(results_dir: Path, suite: str | None, profile: str | None, echo: bool = False) -> int:
    """Write the reports of every (suite, profile) with results; return 1 if there were none."""
    pairs = [(s, p) for s, p in available(results_dir) if suite in (None, s) and profile in (None, p)]
    if not pairs:
        print(
            f"no results under {results_dir} for suite {suite or 'any'}, profile {profile or 'any'}",
            file=sys.stderr,
        )
        return 1
    for s, p in pairs:
        md, png, text = write_report(results_dir, s, p)
        if echo:
            print(text)
        print(f"wrote {md} and {png}")
    # The thesis' claims read the thesis' suites; the standard suite has its own report and no claims.
    for p in sorted({p for s, p in pairs if s != "standard"}):
        path, verdicts = write_claims(results_dir, p)
        print(f"wrote {path}: " + ", ".join(f"claim {v.claim} {v.verdict}" for v in verdicts))
    committed = Path(results_dir).resolve() == DEFAULT_RESULTS
    path = write_headline(results_dir, README if committed else None)
    print(f"wrote {path}" + (f" and the headline table of {README}" if committed else ""))
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "python -m benchmarks") -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``) and run the command; return the exit status."""
    parser = build_parser(prog)
    args = parser.parse_args(argv)
    if args.command == "report":
        return report(args.results_dir, args.suite, args.profile)
    if args.command == "quick":
        args.suite, args.task, args.algorithm, args.seeds = "quick", None, None, None
    if SUITES.get(args.suite) is not None and SUITES[args.suite].kind == "batched":
        from benchmarks.suites.ch4 import run_suite

        profile = args.profile or SUITES[args.suite].default_profile
        return run_suite(profile, args.results_dir, args.seeds, args.task)
    if SUITES.get(args.suite) is not None and SUITES[args.suite].kind == "observers":
        from benchmarks.suites.ch5 import run_suite as run_ch5

        return run_ch5(args.profile or SUITES[args.suite].default_profile, args.results_dir, args.seeds)
    if SUITES.get(args.suite) is not None and SUITES[args.suite].kind == "ch61":
        from benchmarks.suites.ch61 import run_suite as run_ch61

        return run_ch61(
            args.profile or SUITES[args.suite].default_profile, args.results_dir, args.seeds, args.task
        )
    jobs = select_jobs(parser, args)
    problem = device_problem(args.device) if args.device is not None else None
    if problem is not None:
        parser.error(problem)
    if SUITES[args.suite].kind == "throughput":
        from benchmarks.studies.throughput_suite import run_throughput

        return run_throughput(jobs[0].profile, args.results_dir, args.threads)
    if args.jobs < 1 or (args.threads is not None and args.threads < 1):
        parser.error(f"--jobs and --threads must be >= 1, got {args.jobs} and {args.threads}")
    if args.rerun:
        for job in jobs:
            if store.job_status(job.path(args.results_dir)) == "done":
                store.set_aside(job.path(args.results_dir), "previous")
    failed = run_jobs(jobs, args.results_dir, args.jobs, args.threads, args.device, args.ray, args.quiet)
    if args.command == "quick":
        report(args.results_dir, "quick", jobs[0].profile, echo=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
