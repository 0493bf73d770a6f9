"""Repository-level promises: lint clean, the core free of frameworks, CI running the README's command."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_is_clean():
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.fail("ruff is part of the tests extra and must be installed")
    result = subprocess.run([ruff, "check", str(ROOT)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("aif_core", ("stable_baselines3", "torchrl", "tensordict", "sb3_aif", "torchrl_aif")),
        ("sb3_aif", ("torchrl", "tensordict", "torchrl_aif")),
        ("torchrl_aif", ("stable_baselines3", "sb3_aif")),
    ],
)
def test_packages_import_only_their_own_framework(package, forbidden):
    code = f"import sys, {package}; print(sorted(m for m in {forbidden!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", f"{package} imported {out.strip()}"


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text().splitlines()
    commands = [line.strip() for line in readme[:12] if line.strip().startswith("python3 -m venv")]
    assert len(commands) == 2, "the README must open with the main-job and the test command"
    ci = (ROOT / ".ci" / "run").read_text()
    assert commands[1] in ci
    assert re.search(r"python -m benchmarks quick", commands[0])
