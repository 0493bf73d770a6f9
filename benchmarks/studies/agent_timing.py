"""A benchmark agent's planning policy, built as its jobs build it, and the time of one of its plans; also
the workers that time an agent's plans in a checkout of this project (``python -m
benchmarks.studies.throughput --baseline PATH``), so that a speedup over an earlier commit is measured in
one run, plan by plan, each side in a fresh process of its own (a process that has run other planners, as
the harness has, plans measurably slower than a fresh one), and the first compiled plan of a fresh process
(:func:`first_plan`).

A worker runs this file as a script with its checkout first on the path, so it imports that checkout's
``benchmarks`` and libraries: eager, it needs only their ``ALGORITHMS``, ``PROFILES``, ``TASKS``,
``make_env`` and the policy's ``plan``, which every commit since the cpu profile has; compiled, also
``aif_core.CompiledRollout``.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch as th


def benchmark_agent(algorithm: str, task: str, profile: str, device: str) -> tuple[Any, th.Tensor, Any]:
    """The planning policy of a benchmark agent (untrained, built as its jobs build it), a start observation
    and the env (to close)."""
    # A baseline checkout may predate the harness' subpackages, where these modules sat in ``benchmarks``.
    layout = "benchmarks.suites" if importlib.util.find_spec("benchmarks.suites") else "benchmarks"
    ALGORITHMS = importlib.import_module(f"{layout}.algorithms").ALGORITHMS
    PROFILES = importlib.import_module(f"{layout}.profiles").PROFILES
    tasks = importlib.import_module(f"{layout}.tasks")
    TASKS, make_env = tasks.TASKS, tasks.make_env

    prof, spec, algo = PROFILES[profile], TASKS[task], ALGORITHMS[algorithm]
    env = make_env(spec, prof.settings(task))
    model = algo.build(env, spec, prof.algorithm_kwargs(algo.family, task), 0, device)
    policy = model.policy
    if hasattr(policy, "n_model_fits"):  # CHI plans only after a fit; the cost does not depend on weights
        policy.n_model_fits.fill_(1)
    obs = th.as_tensor(env.reset(seed=0)[0][None], dtype=th.float32, device=model.device)
    return policy, obs, env


def plan_seconds(policy: Any, obs: th.Tensor) -> float:
    """Wall time of one ``policy.plan``."""
    start = time.perf_counter()
    policy.plan(obs)
    return time.perf_counter() - start


#: The worker's answer lines start with this (libraries may print to stdout too).
_ANSWER = "plan-seconds "


class CheckoutPlans:
    """An agent of a checkout in a worker process on one thread: each call times one of its plans there, so
    that the plans of several workers interleave and a drifting load hits them alike.

    :param checkout: the checkout's root (this one, or e.g. ``git worktree add /tmp/base <commit>``).
    :param algorithm: benchmark algorithm name.
    :param task: benchmark task name.
    :param profile: benchmark profile name.
    :param compiled: plan with the compiled rollout (``compile_rollout``); compiled before the first call.
    """

    def __init__(
        self, checkout: Path, algorithm: str, task: str, profile: str, compiled: bool = False
    ) -> None:
        env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
        mode = "compiled" if compiled else "eager"
        self._worker = subprocess.Popen(
            [sys.executable, __file__, algorithm, task, profile, mode],
            cwd=checkout,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )

    def __call__(self) -> float:
        assert self._worker.stdin is not None and self._worker.stdout is not None
        self._worker.stdin.write("plan\n")
        self._worker.stdin.flush()
        for line in self._worker.stdout:
            if line.startswith(_ANSWER):
                return float(line[len(_ANSWER) :])
        raise RuntimeError(f"the planning worker exited with status {self._worker.wait()} before answering")

    def close(self) -> None:
        """End the worker."""
        if self._worker.stdin is not None:
            self._worker.stdin.close()
        self._worker.wait(timeout=60)


def first_plan(
    algorithm: str, task: str, profile: str = "cpu", compiled: bool = True, cache_dir: str | None = None
) -> float:
    """Seconds of the first plan of a benchmark agent in a fresh process of this checkout on one thread;
    compiled, that is tracing, then compiling or loading what inductor's on-disk cache holds for these shapes.

    :param algorithm: the benchmark algorithm's name.
    :param task: the task's name.
    :param profile: the profile's name.
    :param compiled: plan with a ``CompiledRollout`` (else eagerly).
    :param cache_dir: inductor's cache folder for that process (``$TORCHINDUCTOR_CACHE_DIR``); an empty
        folder times a compile as on a fresh machine. None: the one this process would use.
    """
    checkout = Path(__file__).resolve().parents[2]
    env = {**os.environ, "PYTHONPATH": str(checkout), "OMP_NUM_THREADS": "1"}
    if cache_dir is not None:
        env["TORCHINDUCTOR_CACHE_DIR"] = cache_dir
    mode = "first" if compiled else "first-eager"
    done = subprocess.run(
        [sys.executable, __file__, algorithm, task, profile, mode],
        cwd=checkout, env=env, capture_output=True, text=True, check=True, timeout=900,
    )  # fmt: skip
    return float(next(line for line in done.stdout.splitlines() if line.startswith(_ANSWER))[len(_ANSWER) :])


def _worker(algorithm: str, task: str, profile: str, mode: str) -> None:
    th.set_num_threads(1)
    policy, obs, env = benchmark_agent(algorithm, task, profile, "cpu")
    if mode in ("compiled", "first"):
        from aif_core import CompiledRollout

        policy.compiled_rollout = CompiledRollout()
    if mode in ("first", "first-eager"):
        print(f"{_ANSWER}{plan_seconds(policy, obs)!r}", flush=True)
        env.close()
        return
    for _ in range(3):  # warm-up (and compile), as for the harness's in-process variants
        plan_seconds(policy, obs)
    for _ in sys.stdin:
        print(f"{_ANSWER}{plan_seconds(policy, obs)!r}", flush=True)
    env.close()


if __name__ == "__main__":
    # Python put this file's folder first on the path: drop it, so that only the checkout's modules import.
    here = Path(__file__).resolve().parent
    sys.path[:] = [entry for entry in sys.path if Path(entry or ".").resolve() != here]
    _worker(*sys.argv[1:5])
