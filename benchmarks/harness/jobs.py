"""One job = one (suite, task, algorithm, seed) under a profile: build the env and agent, learn, record.

Resuming: a job whose file ends with a ``done`` record is skipped. A job without one was killed or failed;
SB3 cannot resume an agent mid-episode exactly (optimiser, replay buffer, RNG and env state), so such a job
is restarted from scratch after its partial file is moved aside (``seed0.jsonl.partial-1``, ...): a
finished result is never duplicated or overwritten, and a killed run loses the job's progress but no
record already written. A job runs under a lock (:func:`benchmarks.harness.store.job_lock`): a second ``run``
over the same results tree reports it as failed (busy) instead of restarting it under the first one's feet.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import torch as th

from benchmarks.harness import store
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.progress import episode_bar
from benchmarks.harness.recording import CoverageGrid, EpisodeRecorder, RecorderCallback, jsonable
from benchmarks.suites.algorithms import ALGORITHMS
from benchmarks.suites.maze import MazeCoverage
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.tasks import TASKS, make_env


@dataclass(frozen=True)
class Job:
    """A unit of work; plain fields only, so it pickles to any worker process (or, later, a Ray task)."""

    suite: str
    task: str
    algorithm: str
    seed: int
    profile: str

    @property
    def key(self) -> str:
        return f"{self.suite}/{self.profile}/{self.task}/{self.algorithm}/seed{self.seed}"

    def fields(self) -> dict[str, str | int]:
        """The identifying fields every record of the job carries."""
        return dict(
            suite=self.suite, task=self.task, algorithm=self.algorithm, seed=self.seed, profile=self.profile
        )

    def path(self, results_dir: Path) -> Path:
        """``<results>/<suite>/<profile>/<task>/<algorithm>/seed<k>.jsonl``."""
        return (
            Path(results_dir)
            / self.suite
            / self.profile
            / self.task
            / self.algorithm
            / f"seed{self.seed}.jsonl"
        )


@dataclass(frozen=True)
class JobOutcome:
    """What became of a job: ``finished``, ``skipped`` (already done) or ``failed`` (with the traceback)."""

    job: Job
    status: str
    wall_time: float = 0.0
    episodes: int = 0
    error: str | None = None


def run_job(
    job: Job,
    results_dir: Path,
    threads: int | None = None,
    device: str | None = None,
    progress: bool = False,
) -> JobOutcome:
    """Run ``job`` to completion unless it is already done; exceptions become a ``failed`` outcome.

    :param job: the job.
    :param results_dir: root of the results tree.
    :param threads: torch intra-op threads of this process (None: leave torch's setting).
    :param device: torch device overriding the profile's.
    :param progress: show a progress bar over the job's episodes (on stderr).
    """
    try:
        with store.job_lock(job.path(results_dir)):
            return _run_job(job, Path(results_dir), threads, device, progress)
    except store.JobBusyError as exc:
        return JobOutcome(job, "failed", error=f"{job.key}: {exc}")
    except Exception:  # one failing job must not take the others down
        return JobOutcome(job, "failed", error=traceback.format_exc())


def _run_job(
    job: Job, results_dir: Path, threads: int | None, device: str | None, progress: bool
) -> JobOutcome:
    path = job.path(results_dir)
    status = store.job_status(path)
    if status == "done":
        return JobOutcome(job, "skipped")
    if status == "partial":
        store.set_aside(path)
    if threads is not None:
        th.set_num_threads(threads)
    profile, task, algo = PROFILES[job.profile], TASKS[job.task], ALGORITHMS[job.algorithm]
    settings = profile.settings(task.name, job.suite)
    kwargs = profile.algorithm_kwargs(algo.family, task.name)
    device = device or profile.device
    start = time.perf_counter()
    env = make_env(task, settings)
    model = algo.build(env, task, kwargs, job.seed, device)
    coverage = None
    if task.coverage_dims is not None:
        coverage = CoverageGrid(env.observation_space, task.coverage_dims, task.coverage_bins)
    maze = MazeCoverage.from_env(env) if task.maze_coverage else None
    bar = episode_bar(job.key, settings.n_episodes) if progress else None
    with store.RecordWriter(path) as writer:
        writer.write(
            dict(
                type="start",
                **job.fields(),
                env_id=task.env_id,
                episode_steps=settings.episode_steps,
                action_repeat=settings.action_repeat,
                decisions_per_episode=settings.decisions,
                budget_episodes=settings.n_episodes,
                total_timesteps=settings.total_timesteps,
                env_kwargs=jsonable({**task.env_kwargs, **settings.env_kwargs}),
                hyperparameters=jsonable(kwargs),
                device=str(model.device),
                torch_threads=th.get_num_threads(),
                machine=machine_info(),
                commit=commit_info(),
                started_at=store.now(),
            )
        )
        recorder = EpisodeRecorder(writer, job.fields(), coverage, start, maze, bar)
        model.learn(settings.total_timesteps, callback=RecorderCallback(recorder), log_interval=1)
        wall = time.perf_counter() - start
        writer.write(
            dict(
                type="done",
                **job.fields(),
                episodes=recorder.episodes,
                env_steps=int(model.num_timesteps),
                wall_time=wall,
                finished_at=store.now(),
            )
        )
    env.close()
    if bar is not None:
        bar.close()
    return JobOutcome(job, "finished", wall, recorder.episodes)
