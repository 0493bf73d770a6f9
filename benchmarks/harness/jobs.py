"""One job = one (suite, task, algorithm, seed) under a profile: build the env and agent, learn, record.

Resuming: a job whose file ends with a ``done`` record is skipped. A job without one was killed or failed.
Where the task's settings give ``checkpoint_every``, the job learns in ``learn`` calls that end at every
checkpoint and evaluation (both at episode ends), checkpoints after each
(:mod:`benchmarks.harness.checkpoints`), and a killed job continues from its last checkpoint: its file is
cut back to the checkpoint's place, so every episode is in it once. Otherwise (or with no checkpoint
yet) the job is restarted from scratch after its partial file is moved aside (``seed0.jsonl.partial-1``,
...): a finished result is never duplicated or overwritten, and a killed run loses the job's progress but
no record already written. A job runs under a lock (:func:`benchmarks.harness.store.job_lock`): a second
``run`` over the same results tree reports it as failed (busy) instead of restarting it under the first
one's feet.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm

from benchmarks.harness import checkpoints, store
from benchmarks.harness.evaluation import evaluate, make_eval_env
from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.progress import episode_bar
from benchmarks.harness.recording import CoverageGrid, EpisodeRecorder, RecorderCallback, jsonable
from benchmarks.suites.algorithms import ALGORITHMS
from benchmarks.suites.maze import MazeCoverage
from benchmarks.suites.profiles import PROFILES, TaskSettings
from benchmarks.suites.tasks import TASKS, TaskSpec, make_env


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
    checkpoint = checkpoints.checkpoint_path(path)
    resume = status == "partial" and checkpoint.exists()
    if status == "partial" and not resume:
        store.set_aside(path)
    if not resume:
        checkpoint.unlink(missing_ok=True)  # a checkpoint without its job file belongs to no run
    if threads is not None:
        th.set_num_threads(threads)
    profile, task, algo = PROFILES[job.profile], TASKS[job.task], ALGORITHMS[job.algorithm]
    settings = profile.settings(task.name, job.suite)
    kwargs = profile.algorithm_kwargs(algo.family, task.name)
    device = device or profile.device
    start = time.perf_counter()
    env = make_env(task, settings)
    if settings.checkpoint_every is not None or settings.eval_every is not None:
        env = checkpoints.ResetSnapshot(env)
    coverage = None
    if task.coverage_dims is not None:
        coverage = CoverageGrid(env.observation_space, task.coverage_dims, task.coverage_bins)
    maze = MazeCoverage.from_env(env) if task.maze_coverage else None
    bar = episode_bar(job.key, settings.n_episodes) if progress else None
    if resume:
        model, place, exact = checkpoints.load(checkpoint, env, device)
        writer = store.RecordWriter(path, resume_at=place["log_offset"])
        coverage, maze = place["coverage"], place["maze"]
        start -= place["wall_time"]
    else:
        model = algo.build(env, task, kwargs, job.seed, device)
        writer = store.RecordWriter(path)
        writer.write(_start_record(job, task, settings, kwargs, model))
    with writer:
        recorder = EpisodeRecorder(writer, job.fields(), coverage, start, maze, bar)
        if resume:
            recorder.episodes = place["episodes"]
            writer.write(
                dict(
                    type="resume",
                    **job.fields(),
                    decisions=int(model.num_timesteps),
                    episodes=recorder.episodes,
                    exact=exact,
                    commit=commit_info(),
                    machine=machine_info(),
                    resumed_at=store.now(),
                )
            )
            if bar is not None:
                bar.update(recorder.episodes)
        if settings.checkpoint_every is None and settings.eval_every is None:
            model.learn(settings.total_timesteps, callback=RecorderCallback(recorder), log_interval=1)
            eval_time = 0.0
        else:
            eval_time = _learn_in_chunks(
                job, task, settings, model, env, recorder, checkpoint, place if resume else {}
            )
        wall = time.perf_counter() - start
        writer.write(
            dict(
                type="done",
                **job.fields(),
                episodes=recorder.episodes,
                env_steps=int(model.num_timesteps),
                wall_time=wall,
                eval_time=eval_time,
                compile_seconds=_compile_seconds(model),
                finished_at=store.now(),
            )
        )
    checkpoint.unlink(missing_ok=True)
    env.close()
    if bar is not None:
        bar.close()
    return JobOutcome(job, "finished", wall, recorder.episodes)


def _compile_seconds(model: BaseAlgorithm) -> float | None:
    """Seconds this process spent compiling the agent's planner (``compile_rollout``), None where it plans
    eagerly or does not plan."""
    rollout = getattr(model.policy, "compiled_rollout", None)
    return None if rollout is None else rollout.compile_seconds


def _start_record(
    job: Job, task: TaskSpec, settings: TaskSettings, kwargs: dict[str, Any], model: BaseAlgorithm
) -> dict[str, Any]:
    return dict(
        type="start",
        **job.fields(),
        env_id=task.env_id,
        episode_steps=settings.episode_steps,
        action_repeat=settings.action_repeat,
        decisions_per_episode=settings.decisions,
        budget_episodes=settings.n_episodes,
        total_timesteps=settings.total_timesteps,
        budget_env_steps=settings.env_steps,
        eval_every=settings.eval_every,
        eval_episodes=settings.eval_episodes if settings.eval_every is not None else None,
        checkpoint_every=settings.checkpoint_every,
        env_kwargs=jsonable({**task.env_kwargs, **settings.env_kwargs}),
        hyperparameters=jsonable(kwargs),
        device=str(model.device),
        torch_threads=th.get_num_threads(),
        machine=machine_info(),
        commit=commit_info(),
        started_at=store.now(),
    )


def _learn_in_chunks(
    job: Job,
    task: TaskSpec,
    settings: TaskSettings,
    model: BaseAlgorithm,
    env: checkpoints.ResetSnapshot,
    recorder: EpisodeRecorder,
    checkpoint: Path,
    place: dict[str, Any],
) -> float:
    """Learn up to the budget in ``learn`` calls that end at every evaluation and checkpoint; the
    evaluations' total wall time."""
    total = settings.total_timesteps
    every = [settings.to_decisions(n) for n in (settings.eval_every, settings.checkpoint_every) if n]
    eval_every = settings.to_decisions(settings.eval_every) if settings.eval_every else None
    save_every = settings.to_decisions(settings.checkpoint_every) if settings.checkpoint_every else None
    eval_env = make_eval_env(task, settings) if eval_every else None
    eval_time, n_evals = place.get("eval_time", 0.0), place.get("evals", 0)
    while model.num_timesteps < total:
        done = int(model.num_timesteps)
        target = min([total, *((done // n + 1) * n for n in every)])
        model.learn(
            target - done, callback=RecorderCallback(recorder), log_interval=1, reset_num_timesteps=done == 0
        )
        if model.num_timesteps != target:
            raise RuntimeError(
                f"{job.key}: learn({target - done}) stopped at step {model.num_timesteps}, not {target}: "
                "the agent's train_freq must divide the evaluation and checkpoint intervals"
            )
        if eval_every and (target % eval_every == 0 or target == total):
            n_evals += 1
            result = evaluate(model, eval_env, settings, job.seed, n_evals)
            eval_time += result["eval_time"]
            recorder.writer.write(dict(type="eval", **job.fields(), **result, wall_time=recorder.elapsed()))
        if save_every and target % save_every == 0 and target < total:
            state = dict(
                log_offset=recorder.writer.offset,
                episodes=recorder.episodes,
                wall_time=recorder.elapsed(),
                eval_time=eval_time,
                evals=n_evals,
                coverage=recorder.coverage,
                maze=recorder.maze,
            )
            checkpoints.save(checkpoint, model, env, state)
    if eval_env is not None:
        eval_env.close()
    return eval_time
