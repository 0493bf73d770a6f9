"""Faults of the harness: bad CLI values, a killed parent's workers, a corrupt job file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import torch as th

from benchmarks.__main__ import main
from benchmarks.harness import store

RUN = ["run", "--suite", "quick", "--profile", "test", "--algorithm", "sac"]
NO_CUDA = "cuda" if not th.cuda.is_available() else f"cuda:{th.cuda.device_count()}"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--device", "bogus"], "--device 'bogus' is not a torch device"),
        (["--device", NO_CUDA], f"--device '{NO_CUDA}': "),
        (["--seeds", "-1"], "--seeds must be integers >= 0, got -1"),
        (["--seeds", "0", "-2"], "--seeds must be integers >= 0, got 0 -2"),
    ],
)
def test_bad_cli_values_exit_2_with_one_line(
    args: list[str], message: str, capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*RUN, *args, "--results-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "error:" in line]
    assert len(errors) == 1 and message in errors[0]
    assert not any(tmp_path.iterdir())  # nothing ran


def test_throughput_cli_checks_its_device_too(capsys: pytest.CaptureFixture, tmp_path: Path) -> None:
    from benchmarks.studies.throughput import main as throughput_main

    with pytest.raises(SystemExit) as exit_info:
        throughput_main(["--device", "bogus", "--results-dir", str(tmp_path)])
    assert exit_info.value.code == 2 and "--device 'bogus' is not a torch device" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_missing_cuda_is_refused_from_the_command_line_without_a_traceback(
    run_bench: Callable, tmp_path: Path
) -> None:
    result = run_bench(*RUN, "--device", NO_CUDA, results_dir=tmp_path)
    assert result.returncode == 2 and "Traceback" not in result.stderr
    assert "CUDA" in result.stderr.splitlines()[-1]


PARENT = """
import sys, time
from benchmarks.harness.runners import worker_pool
pool = worker_pool(2)
futures = [pool.submit(time.sleep, 300) for _ in range(2)]
print("submitted", flush=True)
time.sleep(300)
"""


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie no one reaps has exited)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _workers(parent: int) -> list[int]:
    """The parent's spawned pool workers (not multiprocessing's resource tracker)."""
    children = []
    for task in Path(f"/proc/{parent}/task").iterdir():
        children += [int(p) for p in (task / "children").read_text().split()]
    return [p for p in children if b"resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes()]


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="reads the process tree from Linux's /proc")
def test_pool_workers_exit_when_their_parent_is_killed(repo: Path) -> None:
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT], cwd=repo, stdout=subprocess.PIPE, text=True, env={**os.environ}
    )
    try:
        assert parent.stdout.readline().strip() == "submitted"
        deadline = time.monotonic() + 60
        while len(workers := _workers(parent.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)
        assert len(workers) == 2 and all(map(_alive, workers))
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    deadline = time.monotonic() + 30
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    still = [p for p in workers if _alive(p)]
    for pid in still:  # do not leave them behind if the check fails
        os.kill(pid, signal.SIGKILL)
    assert not still, "workers outlived their killed parent"


def _write_job(results_dir: Path, algorithm: str, finished: bool) -> Path:
    """A one-episode job file of the quick suite's mountain_car task; unfinished: no episode, no done."""
    fields = dict(suite="quick", task="mountain_car", algorithm=algorithm, seed=0, profile="test")
    path = results_dir / "quick" / "test" / "mountain_car" / algorithm / "seed0.jsonl"
    with store.RecordWriter(path) as w:
        w.write(
            dict(type="start", **fields, env_id="sb3_aif/SparseMountainCar-v0", episode_steps=30,
                 action_repeat=3, decisions_per_episode=10, budget_episodes=1, total_timesteps=10,
                 machine=dict(platform="test", cpu_count=2, python="3", torch="2", gpu=None),
                 commit=None, device="cpu", torch_threads=1, started_at="2026-01-01T00:00:00+00:00")
        )  # fmt: skip
        if finished:
            episode = dict(episode=1, env_steps=10, success=False, length=10, wall_time=1.0, coverage=0.1)
            w.write(dict(type="episode", **fields, **episode, **{"return": 0.0}))
            w.write(dict(type="done", **fields, episodes=1, env_steps=10, wall_time=1.0, finished_at="x"))
    return path


def test_a_corrupt_line_is_reported_with_the_job_and_the_line(results_dir: Path) -> None:
    _write_job(results_dir, "sac", finished=True)
    path = _write_job(results_dir, "aif", finished=False)
    with open(path, "a") as f:
        f.write('{"type": "episode", "epis\n{"type": "done"}\n')
    records, line = store.scan_records(path)
    assert [r["type"] for r in records] == ["start"] and line == 2
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    text = (results_dir / "quick" / "test" / "report.md").read_text()
    assert "Unfinished (not counted): quick/test/mountain_car/aif/seed0.jsonl (line 2 is corrupt)." in text
    # A line cut short by a kill (the last one) is not corruption.
    with open(path, "w") as f:
        f.write('{"type": "start"}\n{"type": "epi')
    assert store.scan_records(path) == ([{"type": "start"}], None)
    assert store.load_job(path).describe() == "quick/test/mountain_car/aif/seed0.jsonl"


def test_throughput_cli_refuses_a_baseline_that_is_not_a_checkout(
    capsys: pytest.CaptureFixture, tmp_path: Path
):
    from benchmarks.studies.throughput import main as throughput_main

    with pytest.raises(SystemExit) as exit_info:
        throughput_main(["--baseline", str(tmp_path), "--results-dir", str(tmp_path)])
    assert exit_info.value.code == 2 and "is not a checkout of this project" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())
