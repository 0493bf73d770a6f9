"""The ```python examples of a Markdown file, and how the tests run them: each unmodified, as a script in
a fresh process and an empty directory, with one torch thread (``OMP_NUM_THREADS=1``, so that timings do
not depend on contention). Each example says how long it runs ("Runs in about N s") in the lines after it.

``SB3_AIF_EXAMPLE_SCALE`` (a number in (0, 1], default 1: unmodified) is the one way to shrink them for a
quick local check: it multiplies the step counts of ``.learn(N)`` calls and the collector's
``frames_per_batch``, ``init_random_frames`` and ``total_frames``. CI runs them unmodified.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

SCALE = float(os.environ.get("SB3_AIF_EXAMPLE_SCALE", "1"))
#: The sentence after each example that states its run time, e.g. "Runs in about 20 s".
STATED_TIME = re.compile(r"[Rr]uns in about (\d+) s")


class Example(NamedTuple):
    """One ```python block: the file and line of its fence, its code and the lines after it."""

    path: Path
    line: int
    code: str
    after: str

    @property
    def name(self) -> str:
        return f"{self.path.name}:{self.line}"


def examples(path: Path) -> list[Example]:
    """Every ```python block of the Markdown file, with the four lines after its closing fence."""
    lines = path.read_text().splitlines()
    found, start = [], None
    for number, line in enumerate(lines, 1):
        if line.strip() == "```python":
            start = number
        elif line.strip() == "```" and start is not None:
            after = "\n".join(lines[number : number + 4])
            found.append(Example(path, start, "\n".join(lines[start : number - 1]), after))
            start = None
    return found


def scaled(code: str, scale: float = SCALE) -> str:
    """The example with its step counts multiplied by ``scale`` (unchanged at 1)."""
    if scale == 1:
        return code

    def times(match: re.Match) -> str:
        return f"{match.group(1)}{max(1, int(int(match.group(2).replace('_', '')) * scale))}"

    code = re.sub(r"(\.learn\()([\d_]+)", times, code)
    return re.sub(r"((?:frames_per_batch|init_random_frames|total_frames)=)([\d_]+)", times, code)


def check_example(example: Example, directory: Path) -> None:
    """Fail unless the example states a run time under a minute and runs to completion in ``directory``."""
    assert 0 < SCALE <= 1, "SB3_AIF_EXAMPLE_SCALE must be in (0, 1]"
    stated = STATED_TIME.search(example.after)
    assert stated, f"the example at {example.name} must say how long it runs ('Runs in about N s')"
    assert int(stated.group(1)) < 60, f"{example.name}: examples finish in well under a minute"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "ignore", "MPLBACKEND": "Agg"}
    command = [sys.executable, "-c", scaled(example.code)]
    result = subprocess.run(command, cwd=directory, env=env, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, f"{example.name}:\n{result.stdout[-2000:]}\n{result.stderr[-4000:]}"
