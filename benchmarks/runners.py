"""Where jobs run: in this process, or in a local process pool. The seam for other backends.

A runner takes jobs and yields a :class:`benchmarks.jobs.JobOutcome` per job as each ends. Jobs are plain
dataclasses and :func:`benchmarks.jobs.run_job` is a top-level function, so a Ray backend
(``ray.remote(run_job)`` on a cluster sharing the results directory) is another subclass with the same
``run``; it is not implemented yet.
"""

from __future__ import annotations

import multiprocessing
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from benchmarks.jobs import Job, JobOutcome, run_job


class Runner(ABC):
    """Runs jobs and yields their outcomes in completion order."""

    @abstractmethod
    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        """Run ``jobs``, writing under ``results_dir``; ``device`` overrides the profiles' device."""


class SerialRunner(Runner):
    """One job after another in this process, with all cores for torch."""

    def __init__(self, threads: int | None = None) -> None:
        self.threads = threads or os.cpu_count() or 1

    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        for job in jobs:
            yield run_job(job, results_dir, self.threads, device)


class ProcessPoolRunner(Runner):
    """``n_workers`` spawned processes (fork is unsafe with torch threads), each with cores // n threads."""

    def __init__(self, n_workers: int, threads: int | None = None) -> None:
        self.n_workers = n_workers
        self.threads = threads or max(1, (os.cpu_count() or 1) // n_workers)

    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(self.n_workers, mp_context=context) as pool:
            futures = {pool.submit(run_job, job, results_dir, self.threads, device): job for job in jobs}
            for future in as_completed(futures):
                try:
                    yield future.result()
                except Exception as exc:  # a dead worker fails its job, not the run
                    yield JobOutcome(futures[future], "failed", error=repr(exc))


def make_runner(n_jobs: int, threads: int | None = None) -> Runner:
    """A serial runner for one job at a time, else a process pool of ``n_jobs`` workers.

    :param n_jobs: jobs at a time.
    :param threads: torch threads per job; None: the machine's cores // ``n_jobs``.
    """
    if n_jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {n_jobs}")
    return SerialRunner(threads) if n_jobs == 1 else ProcessPoolRunner(n_jobs, threads)
