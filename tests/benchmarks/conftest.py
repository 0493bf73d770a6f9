"""Shared fixtures of the harness' tests: tiny jobs under the ``test`` profile (seconds each)."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

# torchrl's wheel ships a top-level ``benchmarks`` package: pyproject's pytest ``pythonpath`` puts the
# repository first, and the CLI is run from the repository root, as ``python -m`` needs.
REPO = Path(__file__).resolve().parents[2]


def _command(*args: str, results_dir: Path | None = None) -> list[str]:
    command = [sys.executable, "-m", "benchmarks", *args]
    return command if results_dir is None else [*command, "--results-dir", str(results_dir)]


@pytest.fixture
def bench_command() -> Callable[..., list[str]]:
    """``bench_command(*args, results_dir=None)``: the command line of ``python -m benchmarks``."""
    return _command


@pytest.fixture
def run_bench() -> Callable[..., subprocess.CompletedProcess]:
    """``run_bench(*args, results_dir=None)``: run the CLI in a subprocess from the repository root."""

    def run(*args: str, results_dir: Path | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run(
            _command(*args, results_dir=results_dir),
            cwd=REPO,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    return run


@pytest.fixture
def repo() -> Path:
    return REPO


@pytest.fixture
def results_dir(tmp_path: Path) -> Path:
    return tmp_path / "results"
