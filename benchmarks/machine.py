"""What ran where: machine description and git commit, recorded in every job's start record."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

import torch as th

_REPO = Path(__file__).resolve().parent.parent


def machine_info() -> dict[str, Any]:
    """Platform, CPU count, Python and torch versions, and the GPU name when CUDA is available."""
    gpu = th.cuda.get_device_name(0) if th.cuda.is_available() else None
    return dict(
        platform=platform.platform(),
        processor=platform.processor() or platform.machine(),
        cpu_count=os.cpu_count(),
        python=platform.python_version(),
        torch=th.__version__,
        gpu=gpu,
    )


def commit_info() -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the checkout, or None without git (tolerated)."""

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=_REPO, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        sha = git("rev-parse", "HEAD")
        dirty = bool(git("status", "--porcelain", "--untracked-files=no"))
    except (OSError, subprocess.SubprocessError):
        return None
    return dict(commit=sha, dirty=dirty)
