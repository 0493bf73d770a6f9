"""Where jobs run: in this process, in a local process pool, or on a Ray cluster.

A runner takes jobs and yields a :class:`benchmarks.harness.jobs.JobOutcome` per job as each ends. Jobs are
plain dataclasses and :func:`benchmarks.harness.jobs.run_job` is a top-level function, so
:class:`RayRunner` runs ``ray.remote(run_job)``; its workers must see the same checkout and results
directory at the same paths (one machine, or a shared file system).
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from benchmarks.harness.jobs import Job, JobOutcome, run_job

REPO = Path(__file__).resolve().parents[2]


class Runner(ABC):
    """Runs jobs and yields their outcomes in completion order."""

    @abstractmethod
    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        """Run ``jobs``, writing under ``results_dir``; ``device`` overrides the profiles' device."""


class SerialRunner(Runner):
    """One job after another in this process, with all cores for torch."""

    def __init__(self, threads: int | None = None, progress: bool = False) -> None:
        self.threads = threads or os.cpu_count() or 1
        self.progress = progress

    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        for job in jobs:
            yield run_job(job, results_dir, self.threads, device, self.progress)


def exit_with_parent(parent_pid: int, poll_s: float = 0.5) -> None:
    """Worker initializer: end this process (status 1) within ``poll_s`` of its parent's death.

    A parent killed with SIGKILL cannot shut its pool down; its workers would finish their job, then block
    forever on the pipe to it, each holding its memory. A daemon thread checks the parent's pid instead of a
    Linux-only parent-death signal, so this works wherever ``os.getppid`` does.
    """

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(poll_s)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def worker_pool(n_workers: int) -> ProcessPoolExecutor:
    """``n_workers`` spawned processes (fork is unsafe with torch threads) that exit when this one dies."""
    context = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(
        n_workers, mp_context=context, initializer=exit_with_parent, initargs=(os.getpid(),)
    )


class ProcessPoolRunner(Runner):
    """``n_workers`` spawned processes (:func:`worker_pool`), each with cores // n threads."""

    def __init__(self, n_workers: int, threads: int | None = None) -> None:
        self.n_workers = n_workers
        self.threads = threads or max(1, (os.cpu_count() or 1) // n_workers)

    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        with worker_pool(self.n_workers) as pool:
            futures = {pool.submit(run_job, job, results_dir, self.threads, device): job for job in jobs}
            for future in as_completed(futures):
                try:
                    yield future.result()
                except Exception as exc:  # a dead worker fails its job, not the run
                    yield JobOutcome(futures[future], "failed", error=repr(exc))


class RayRunner(Runner):
    """Each job a Ray task of ``cpus_per_job`` CPUs with ``threads`` torch threads, on the cluster at
    ``address`` (``"auto"``: the running cluster that ``ray start`` made on this machine, ``"local"``: a
    new single-machine instance). When Ray is already initialised in this process (a test's local
    instance) it is used as it is and left running.

    :param address: ``ray.init`` address.
    :param threads: torch threads per job (default 1: one CPU per job).
    :param cpus_per_job: Ray CPUs reserved per job (default: ``threads``).
    """

    def __init__(
        self, address: str = "auto", threads: int | None = None, cpus_per_job: int | None = None
    ) -> None:
        self.address = address
        self.threads = threads or 1
        self.cpus_per_job = cpus_per_job or self.threads

    def run(self, jobs: Sequence[Job], results_dir: Path, device: str | None = None) -> Iterator[JobOutcome]:
        import ray

        owned = not ray.is_initialized()
        if owned:
            # "local" always starts a new instance (no dashboard); others connect to a running cluster.
            extra = dict(include_dashboard=False) if self.address == "local" else {}
            ray.init(address=self.address, log_to_driver=False, **extra)
        try:
            # The workers import ``benchmarks`` from this checkout, ahead of torchrl's stray package.
            env = {"env_vars": {"PYTHONPATH": str(REPO)}}
            remote = ray.remote(num_cpus=self.cpus_per_job, runtime_env=env)(run_job)
            pending = {
                remote.remote(job, str(Path(results_dir).resolve()), self.threads, device): job
                for job in jobs
            }
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                job = pending.pop(done[0])
                try:
                    yield ray.get(done[0])
                except Exception as exc:  # a lost worker or node fails its job, not the run
                    yield JobOutcome(job, "failed", error=repr(exc))
        finally:
            if owned:
                ray.shutdown()


def make_runner(
    n_jobs: int, threads: int | None = None, ray_address: str | None = None, progress: bool = False
) -> Runner:
    """A Ray runner when ``ray_address`` is given, a serial runner for one job at a time, else a process
    pool of ``n_jobs`` workers.

    :param n_jobs: jobs at a time (local runners).
    :param threads: torch threads per job; None: the machine's cores // ``n_jobs`` (Ray: 1).
    :param ray_address: ``"auto"``, ``"local"`` or a cluster address.
    :param progress: episode progress bars (serial runner only: parallel bars would interleave).
    """
    if n_jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {n_jobs}")
    if ray_address is not None:
        return RayRunner(ray_address, threads)
    return SerialRunner(threads, progress) if n_jobs == 1 else ProcessPoolRunner(n_jobs, threads)
