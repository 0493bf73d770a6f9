"""The first CPU plan keeps freed memory for reuse (:mod:`aif_core.memory`): a freed 64 MiB tensor's pages
are reused by the next one instead of being mapped and page-faulted in anew; ``AIF_KEEP_FREED_MEMORY=0``
leaves glibc's behaviour as it was. Each case runs in a fresh process: the setting is process-wide."""

from __future__ import annotations

import os
import platform
import subprocess
import sys

import pytest

SCRIPT = """
import resource
import torch as th
from aif_core import GaussianEnsemble, Objective, RewardModel, score_sequences
from aif_core.memory import keep_freed_memory

def faults():
    start = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        th.ones(2**24)  # 64 MiB written and freed: above glibc's largest adaptive mmap threshold (32 MiB)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start

before = faults()
ensemble, reward = GaussianEnsemble(3, 2, ensemble_size=2, hidden_sizes=(8,)), RewardModel(3, 2, (8,))
states, actions = th.zeros(1, 3), th.zeros(1, 4, 2, 2)
score_sequences(ensemble, reward, Objective("feef"), states, actions, 2, propagation="ts")
print(before, faults(), keep_freed_memory())
"""


def _faults(env: dict[str, str]) -> tuple[int, int, str]:
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env={**os.environ, **env}, capture_output=True, text=True, check=True
    ).stdout.split()
    return int(out[0]), int(out[1]), out[2]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the thresholds are glibc's")
def test_the_first_cpu_plan_keeps_freed_memory_for_reuse() -> None:
    before, after, kept = _faults({})
    assert kept == "True"
    assert before > 10 * 2**24 * 4 // 4096 // 2  # at least half the pages faulted in at every allocation
    assert after < before / 3  # the first allocation's pages, then reused


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="the thresholds are glibc's")
def test_the_environment_turns_it_off() -> None:
    before, after, kept = _faults({"AIF_KEEP_FREED_MEMORY": "0"})
    assert kept == "False"
    assert after > before / 2
