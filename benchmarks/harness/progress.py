"""Progress bars (tqdm, on stderr) over a run's jobs and a job's episodes; off when stderr is not a
terminal or with ``--quiet``."""

from __future__ import annotations

import sys
from typing import Any


def wanted(quiet: bool) -> bool:
    """Bars are shown unless ``quiet`` or stderr is not a TTY (logs, CI, pipes)."""
    return not quiet and sys.stderr.isatty()


def job_bar(total: int, enabled: bool) -> Any:
    """A bar over the jobs of a run, or None."""
    if not enabled or total == 0:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc="jobs", unit="job", position=0, dynamic_ncols=True)


def episode_bar(key: str, budget_episodes: int) -> Any:
    """A bar over one job's episodes; the total is the budget (episodes that end early can exceed it)."""
    from tqdm import tqdm

    return tqdm(total=budget_episodes, desc=key, unit="ep", position=1, leave=False, dynamic_ncols=True)
