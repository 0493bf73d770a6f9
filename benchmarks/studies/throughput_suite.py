"""The ``throughput`` suite: :mod:`benchmarks.studies.throughput`'s measurements, plus environment steps per
second of AIF, CHI and SAC as the benchmark jobs build them, and TorchRL's planners when ``torchrl_aif``
offers ``benchmarking.time_planners``.

Steps per second count every agent step after the first (random) episode and the wall time from there,
model fits and gradient steps included: what a benchmark job of that profile actually achieves. Written to
``<results>/throughput/<profile>/steps.{json,md}``; the planner measurements (profiles other than ``test``)
to ``throughput.{json,md}`` beside them.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from benchmarks.harness.machine import commit_info, machine_info
from benchmarks.harness.store import now, write_report
from benchmarks.suites.algorithms import ALGORITHMS
from benchmarks.suites.profiles import PROFILES, TaskSettings
from benchmarks.suites.tasks import TASKS, make_env

TASK = "half_cheetah_run"


class _Clock(BaseCallback):
    """Steps and seconds after the first episode."""

    def __init__(self) -> None:
        super().__init__()
        self.start: float | None = None
        self.start_steps = 0

    def _on_step(self) -> bool:
        if self.start is None and self.locals["dones"].any():
            self.start, self.start_steps = time.perf_counter(), self.num_timesteps
        return True


def steps_per_second(algorithm: str, profile: str, episodes: int = 3) -> dict[str, Any]:
    """Agent steps / s of ``algorithm`` on Half-Cheetah run under ``profile`` over ``episodes`` episodes
    after a first one (random for the model-based agents, SAC's ``learning_starts`` within it)."""
    prof, task, algo = PROFILES[profile], TASKS[TASK], ALGORITHMS[algorithm]
    base = prof.settings(TASK)
    settings = TaskSettings(base.episode_steps, base.action_repeat, episodes + 1)
    env = make_env(task, settings)
    model = algo.build(env, task, prof.algorithm_kwargs(algo.family, TASK), 0, "cpu")
    clock = _Clock()
    model.learn(settings.total_timesteps, callback=clock)
    seconds = time.perf_counter() - (clock.start or time.perf_counter())
    steps = model.num_timesteps - clock.start_steps
    env.close()
    return dict(
        algorithm=algorithm, steps=steps, seconds=seconds, steps_per_s=steps / seconds if seconds else 0.0
    )


def torchrl_planners(profile: str) -> dict[str, Any]:
    """EFEPlanner vs CEMPlanner from ``torchrl_aif.benchmarking.time_planners``, or why not available."""
    try:
        from torchrl_aif.benchmarking import time_planners
    except Exception as exc:  # being written elsewhere: absent or broken means "not available"
        return dict(available=False, reason=f"{type(exc).__name__}: {exc}")
    small = profile == "test"
    sizes = dict(horizon=3, n_candidates=20, top_k=4, n_iterations=2, repeats=1) if small else {}
    try:
        return dict(available=True, **time_planners(**sizes))
    except Exception as exc:
        return dict(available=False, reason=f"time_planners failed: {type(exc).__name__}: {exc}")


def markdown(result: dict[str, Any]) -> str:
    lines = [
        f"# Throughput suite, profile `{result['profile']}`",
        "",
        f"- date: {result['date']}; torch threads {result['threads']}; load average before: "
        f"{result['load_average']}",
        "- Half-Cheetah run under the profile's sizes; steps after the first episode, fits included",
        "",
        "| algorithm | agent steps | seconds | steps / s |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['algorithm']} | {r['steps']} | {r['seconds']:.1f} | {r['steps_per_s']:.2f} |"
        for r in result["steps"]
    ]
    tp = result["torchrl_planners"]
    lines += ["", "TorchRL planners (median s per call): "]
    if tp["available"]:
        lines[-1] += (
            f"EFEPlanner {tp['efe_planner_s']:.4f}, CEMPlanner {tp['cem_planner_s']:.4f}, "
            f"CEM / EFE {tp['speedup']:.2f}"
        )
    else:
        lines[-1] += f"not available ({tp['reason']})"
    return "\n".join(lines) + "\n"


def run_throughput(profile: str, results_dir: Path, threads: int | None = None) -> int:
    """All the suite's measurements under ``profile``; returns the exit status."""
    th.set_num_threads(threads or os.cpu_count() or 1)
    out = Path(results_dir) / "throughput" / profile
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = dict(
        profile=profile,
        date=now(),
        commit=commit_info(),
        machine=machine_info(),
        threads=th.get_num_threads(),
        load_average=[round(x, 2) for x in os.getloadavg()],
    )
    episodes = 1 if profile == "test" else 3
    result["steps"] = []
    for algorithm in ("aif", "chi", "sac"):
        result["steps"].append(steps_per_second(algorithm, profile, episodes))
        print(f"{algorithm}: {result['steps'][-1]['steps_per_s']:.2f} steps/s", flush=True)
    result["torchrl_planners"] = torchrl_planners(profile)
    write_report(out, "steps", result, markdown(result))
    if profile != "test":
        from benchmarks.studies import throughput

        device = "cuda" if PROFILES[profile].device != "cpu" and th.cuda.is_available() else "cpu"
        return throughput.main(["--results-dir", str(out), "--device", device])
    return 0
