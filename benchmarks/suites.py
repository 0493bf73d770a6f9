"""Suites: named sets of tasks x algorithms x seeds. Later suites (ch3, ch6, throughput) drop in here."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from benchmarks.jobs import Job


@dataclass(frozen=True)
class Suite:
    """A benchmark suite.

    :param name: registry key, also the top results folder.
    :param description: one line for ``--help``.
    :param tasks: task names (keys of :data:`benchmarks.tasks.TASKS`).
    :param algorithms: algorithm names (keys of :data:`benchmarks.algorithms.ALGORITHMS`).
    :param seeds: seeds of every (task, algorithm) pair.
    :param default_profile: profile used when none is given.
    """

    name: str
    description: str
    tasks: tuple[str, ...]
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    default_profile: str = "cpu"

    def jobs(
        self,
        profile: str,
        tasks: Sequence[str] | None = None,
        algorithms: Sequence[str] | None = None,
        seeds: Sequence[int] | None = None,
    ) -> list[Job]:
        """Every job of the suite, optionally restricted to some tasks, algorithms or seeds."""
        return [
            Job(self.name, task, algorithm, seed, profile)
            for task in tasks or self.tasks
            for algorithm in algorithms or self.algorithms
            for seed in (self.seeds if seeds is None else seeds)
        ]


SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            "quick",
            "AIF (FEEF) vs SAC on the sparse Mountain Car, a CPU-sized smoke benchmark (claim 1, SPEC §6)",
            tasks=("mountain_car",),
            algorithms=("aif", "sac"),
            seeds=(0, 1, 2),
        ),
    )
}
