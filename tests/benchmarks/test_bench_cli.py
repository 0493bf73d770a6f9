"""The command line: help lists the registries; unknown names fail with a message and exit status 2."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from benchmarks.__main__ import build_parser, main
from benchmarks.harness import store
from benchmarks.suites.algorithms import ALGORITHMS
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.registry import SUITES
from benchmarks.suites.tasks import TASKS

REPO = Path(__file__).resolve().parents[2]


def test_module_help_lists_registries(run_bench: Callable) -> None:
    result = run_bench("--help")
    assert result.returncode == 0, result.stderr
    for name in [*SUITES, *ALGORITHMS, *TASKS, *PROFILES, "run", "report", "quick"]:
        assert name in result.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--suite", "nope"], "unknown suite 'nope'"),
        (["run", "--suite", "quick", "--task", "nope"], "unknown task 'nope'"),
        (["run", "--suite", "quick", "--task", "half_cheetah_run"], "not in suite 'quick'"),
        (["run", "--suite", "quick", "--algorithm", "nope"], "unknown algorithm 'nope'"),
        (["run", "--suite", "quick", "--profile", "nope"], "unknown profile 'nope'"),
        (["run", "--suite", "quick", "--jobs", "0"], "--jobs and --threads must be >= 1"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_bad_names_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--results-dir", str(tmp_path)] if args[0] == "run" else args)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing ran


def test_report_without_results_fails(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["report", "--results-dir", str(tmp_path)]) == 1
    assert "no results" in capsys.readouterr().err


def _console_script() -> str:
    """The installed ``sb3-aif-benchmarks`` beside this interpreter (the README's install puts it there)."""
    script = Path(sys.executable).with_name("sb3-aif-benchmarks")
    assert script.exists(), "pip install -e . installs the sb3-aif-benchmarks console script"
    return str(script)


def test_console_script_runs_from_any_directory(tmp_path: Path) -> None:
    # Outside the repository root, torchrl's stray top-level `benchmarks` namespace package is on the path;
    # the console script must run this harness (two spawned workers included) all the same.
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {**os.environ, "PYTHONWARNINGS": "ignore"}
    help_ = subprocess.run([_console_script(), "--help"], cwd=cwd, env=env, capture_output=True, text=True)
    assert help_.returncode == 0, help_.stderr
    assert help_.stdout.startswith("usage: sb3-aif-benchmarks") and "quick" in help_.stdout
    results = tmp_path / "results"
    args = ["run", "--suite", "quick", "--profile", "test", "--algorithm", "sac", "--seeds", "0", "1"]
    run = subprocess.run(
        [_console_script(), *args, "--jobs", "2", "--quiet", "--results-dir", str(results)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    for seed in (0, 1):
        path = results / "quick" / "test" / "mountain_car" / "sac" / f"seed{seed}.jsonl"
        assert store.job_status(path) == "done"


def test_python_m_benchmarks_from_the_root() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "benchmarks", "--help"], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: python -m benchmarks")


def test_run_and_quick_default_to_the_same_jobs() -> None:
    parser = build_parser()
    quick = parser.parse_args(["quick"])
    run = parser.parse_args(["run", "--suite", "quick"])
    assert quick.jobs == run.jobs == (os.cpu_count() or 1)
