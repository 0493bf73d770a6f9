"""The ``sb3-aif-benchmarks`` console script: ``python -m benchmarks`` from any directory.

It lives in a package of its own, above the harness, so that no adapter imports the harness, and under a
name that nothing else installs.

torchrl's wheel installs a stray top-level ``benchmarks`` namespace package into site-packages. With this
project installed in editable mode (the README's install), that namespace package shadows the
repository's ``benchmarks`` whenever the repository root is not on ``sys.path``, so ``python -m
benchmarks`` works from the root only. This launcher puts the directory that holds it (the repository
root, or site-packages for a regular install, where both ``benchmarks`` packages are merged) first on
``sys.path`` before importing the harness; processes the harness spawns inherit that path.
"""

from __future__ import annotations

import sys
from pathlib import Path


def main() -> int:
    """Run the benchmark harness' command line (``--help`` lists everything)."""
    root = str(Path(__file__).resolve().parents[1])
    if root not in sys.path:
        sys.path.insert(0, root)
    from benchmarks.__main__ import main as benchmarks_main

    return benchmarks_main(prog="sb3-aif-benchmarks")
