"""Every Python example of the README runs, unmodified, and says how long it takes.

Each ```python block runs as a script in a fresh process and an empty directory, with one torch thread
(``OMP_NUM_THREADS=1``, so that timings do not depend on contention). ``SB3_AIF_README_SCALE`` (a number
in (0, 1], default 1: unmodified) is the one way to shrink them for a quick local check: it multiplies the
step counts of ``.learn(N)`` calls and the collector's ``frames_per_batch``, ``init_random_frames`` and
``total_frames``. CI runs them unmodified.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
SCALE = float(os.environ.get("SB3_AIF_README_SCALE", "1"))
#: The sentence after each example that states its run time, e.g. "Runs in about 20 s".
STATED_TIME = re.compile(r"[Rr]uns in about (\d+) s")


def examples() -> list[tuple[int, str, str]]:
    """(line number, code, the paragraph after it) of every ```python block."""
    lines = README.read_text().splitlines()
    found, start = [], None
    for number, line in enumerate(lines, 1):
        if line.strip() == "```python":
            start = number
        elif line.strip() == "```" and start is not None:
            after = "\n".join(lines[number : number + 4])
            found.append((start, "\n".join(lines[start : number - 1]), after))
            start = None
    return found


def scaled(code: str) -> str:
    """The example with its step counts multiplied by SCALE (unchanged at 1)."""
    if SCALE == 1:
        return code

    def times(match: re.Match) -> str:
        return f"{match.group(1)}{max(1, int(int(match.group(2).replace('_', '')) * SCALE))}"

    code = re.sub(r"(\.learn\()([\d_]+)", times, code)
    return re.sub(r"((?:frames_per_batch|init_random_frames|total_frames)=)([\d_]+)", times, code)


def test_readme_has_examples():
    assert len(EXAMPLES) >= 4


EXAMPLES = examples()


@pytest.mark.parametrize(("line", "code", "after"), EXAMPLES, ids=[f"line{e[0]}" for e in EXAMPLES])
def test_example_runs_and_states_its_time(line, code, after, tmp_path):
    assert 0 < SCALE <= 1, "SB3_AIF_README_SCALE must be in (0, 1]"
    stated = STATED_TIME.search(after)
    assert stated, f"the example at README line {line} must say how long it runs ('Runs in about N s')"
    assert int(stated.group(1)) < 60, "examples finish in well under a minute"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}
    command = [sys.executable, "-c", scaled(code)]
    result = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"README line {line}:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
