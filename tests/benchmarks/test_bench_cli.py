"""The command line: help lists the registries; unknown names fail with a message and exit status 2."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from benchmarks.__main__ import main
from benchmarks.algorithms import ALGORITHMS
from benchmarks.profiles import PROFILES
from benchmarks.suites import SUITES
from benchmarks.tasks import TASKS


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
