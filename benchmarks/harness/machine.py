"""What ran where: machine description and git commit, recorded in every job's start record, and whether a
requested device exists here."""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any

import torch as th

_REPO = Path(__file__).resolve().parents[2]


def machine_info() -> dict[str, Any]:
    """Platform, CPU model and count, Python and torch versions, and the GPU name when CUDA is available."""
    gpu = th.cuda.get_device_name(0) if th.cuda.is_available() else None
    return dict(
        platform=platform.platform(),
        processor=cpu_model(),
        cpu_count=os.cpu_count(),
        python=platform.python_version(),
        torch=th.__version__,
        gpu=gpu,
    )


def cpu_model(cpuinfo: str = "/proc/cpuinfo") -> str:
    """The CPU's model name as Linux lists it in ``cpuinfo`` (two machines with the same kernel and core
    count may differ in it, and in their speed), else ``platform.processor()`` or the architecture."""
    try:
        with open(cpuinfo) as file:
            for line in file:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def commit_info(repo: Path | None = None) -> dict[str, Any] | None:
    """``{"commit": sha, "dirty": bool}`` of the checkout at ``repo`` (None: this one), or None without git
    (tolerated).

    ``dirty`` looks at tracked files outside ``benchmarks/results``: a rerun moves the committed job files
    aside (and writes new ones) while it runs, which says nothing about the code that produced them.
    """

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=repo or _REPO, capture_output=True, text=True, timeout=10, check=True
        ).stdout.strip()

    try:
        sha = git("rev-parse", "HEAD")
        dirty = bool(
            git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)benchmarks/results")
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return dict(commit=sha, dirty=dirty)


def describe_machine(machine: dict[str, Any]) -> str:
    """One line for a report from a :func:`machine_info` record (older records may lack ``processor``)."""
    processor = f"{machine['processor']}, " if machine.get("processor") else ""
    return (
        f"{machine.get('platform')}, {processor}{machine.get('cpu_count')} CPUs, "
        f"Python {machine.get('python')}, torch {machine.get('torch')}, GPU: {machine.get('gpu') or 'none'}"
    )


def describe_commit(commit: dict[str, Any] | None) -> str:
    """One line for a report from a :func:`commit_info` record."""
    if commit is None:
        return "unknown (no git)"
    return f"`{commit['commit'][:12]}`" + (" (uncommitted changes)" if commit["dirty"] else " (clean)")


def device_problem(device: str) -> str | None:
    """Why ``--device`` cannot be used on this machine, or None: an unknown name, or CUDA where there is
    none (SB3 would silently fall back to the CPU and the results would be recorded as a CUDA run's)."""
    if device == "auto":
        return None
    try:
        parsed = th.device(device)
    except RuntimeError:
        return f"--device {device!r} is not a torch device; use cpu, cuda, cuda:<index> or auto"
    if parsed.type == "cuda" and parsed.index is not None and parsed.index >= th.cuda.device_count():
        return f"--device {device!r}: torch sees {th.cuda.device_count()} CUDA device(s) on this machine"
    if parsed.type == "cuda" and not th.cuda.is_available():
        return f"--device {device!r}: CUDA is not available to torch {th.__version__} here; use --device cpu"
    if parsed.type not in ("cpu", "cuda"):
        return f"--device {device!r}: the agents run on cpu or cuda only"
    return None
