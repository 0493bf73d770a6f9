"""Resuming: a killed job restarts from scratch with its partial file set aside; finished jobs are skipped."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from benchmarks.__main__ import main
from benchmarks.harness import store
from benchmarks.harness.jobs import Job, run_job

ARGS = (
    "run",
    "--suite",
    "quick",
    "--profile",
    "test",
    "--algorithm",
    "aif",
    "--seeds",
    "0",
    "--threads",
    "1",
)


def wait_for_episode(path: Path, process: subprocess.Popen, timeout: float = 60.0) -> None:
    """Poll until the job file holds an episode record."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert process.poll() is None, "the job ended before it could be killed"
        if path.exists() and any(r["type"] == "episode" for r in store.read_records(path)):
            return
        time.sleep(0.01)
    raise AssertionError("no episode record appeared")


def test_kill_then_rerun_completes_without_duplicates(
    results_dir: Path, repo: Path, bench_command: Callable, run_bench: Callable
) -> None:
    path = results_dir / "quick" / "test" / "mountain_car" / "aif" / "seed0.jsonl"
    process = subprocess.Popen(
        bench_command(*ARGS, results_dir=results_dir),
        cwd=repo,
        env={**os.environ},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        wait_for_episode(path, process)
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait()
    killed = store.read_records(path)
    assert killed[-1]["type"] != "done"

    result = run_bench(*ARGS, results_dir=results_dir)
    assert result.returncode == 0, result.stderr
    # The partial file is kept aside, byte for byte, and the job ran again from scratch.
    aside = path.with_name("seed0.jsonl.partial-1")
    assert [json.loads(line) for line in aside.read_text().splitlines()[: len(killed)]] == killed
    records = store.read_records(path)
    assert [r["type"] for r in records].count("start") == 1 and records[-1]["type"] == "done"
    episodes = [r["episode"] for r in records if r["type"] == "episode"]
    assert episodes == list(range(1, len(episodes) + 1)) and records[-1]["episodes"] == len(episodes)

    # A third run skips the finished job and the report ignores the set-aside file.
    again = run_bench(*ARGS, results_dir=results_dir)
    assert again.returncode == 0 and "1 already done, running 0" in again.stdout
    assert [j.path for j in store.load_results(results_dir)] == [path]


def test_process_pool_runs_jobs(results_dir: Path) -> None:
    args = ["run", "--suite", "quick", "--profile", "test", "--algorithm", "sac", "--seeds", "0", "1"]
    assert main([*args, "--jobs", "2", "--results-dir", str(results_dir)]) == 0
    jobs = store.load_results(results_dir)
    assert len(jobs) == 2 and all(j.finished for j in jobs)
    assert {j.start["torch_threads"] for j in jobs} == {max(1, (os.cpu_count() or 1) // 2)}


def test_rerun_keeps_the_previous_result(results_dir: Path) -> None:
    args = ["run", "--suite", "quick", "--profile", "test", "--algorithm", "sac", "--seeds", "0"]
    args += ["--threads", "1", "--results-dir", str(results_dir)]
    assert main(args) == 0
    path = store.load_results(results_dir)[0].path
    first = path.read_bytes()
    assert main([*args, "--rerun"]) == 0
    assert path.with_name("seed0.jsonl.previous-1").read_bytes() == first
    assert store.job_status(path) == "done" and [j.path for j in store.load_results(results_dir)] == [path]


def test_a_job_another_process_runs_is_reported_busy_not_restarted(results_dir: Path) -> None:
    job = Job("quick", "mountain_car", "sac", 0, "test")
    path = job.path(results_dir)
    with store.job_lock(path):  # stands in for a second `run` that is running this job now
        outcome = run_job(job, results_dir, threads=1)
        assert outcome.status == "failed" and "another process is running this job" in outcome.error
        assert not path.exists() and not list(path.parent.glob("*.partial-*"))
    assert run_job(job, results_dir, threads=1).status == "finished"  # the lock is gone with its holder
    assert store.job_status(path) == "done" and [j.path for j in store.load_results(results_dir)] == [path]
