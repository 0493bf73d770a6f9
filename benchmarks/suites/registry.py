"""Suites: named sets of tasks x algorithms x seeds (thesis §3.4.7, §3.5, §6.2.5)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from benchmarks.harness.jobs import Job


@dataclass(frozen=True)
class Suite:
    """A benchmark suite.

    :param name: registry key, also the top results folder.
    :param description: one line for ``--help``.
    :param tasks: task names (keys of :data:`benchmarks.suites.tasks.TASKS`).
    :param algorithms: algorithm names (keys of :data:`benchmarks.suites.algorithms.ALGORITHMS`): all of the
        suite.
    :param seeds: seeds of every (task, algorithm) pair.
    :param default_profile: profile used when none is given.
    :param task_algorithms: task -> the algorithms that run on it, where not all of ``algorithms`` do.
    :param kind: ``"jobs"`` (one results file per task x algorithm x seed), ``"throughput"`` (the
        measurements of :mod:`benchmarks.studies.throughput_suite`, one results file per profile),
        ``"batched"`` (:mod:`benchmarks.suites.ch4`: all agents as one tensor program, one ``results.json``
        per profile), ``"observers"`` (:mod:`benchmarks.suites.ch5`: the simulated observers, one
        ``seed<k>.json`` per seed) or ``"ch61"`` (:mod:`benchmarks.suites.ch61`: one ``seed<k>.json`` per
        variant and seed).
    """

    name: str
    description: str
    tasks: tuple[str, ...]
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    default_profile: str = "cpu"
    task_algorithms: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    kind: str = "jobs"

    def algorithms_of(self, task: str) -> tuple[str, ...]:
        """The algorithms that run on ``task``."""
        return self.task_algorithms.get(task, self.algorithms)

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
            for algorithm in self.algorithms_of(task)
            if algorithms is None or algorithm in algorithms
            for seed in (self.seeds if seeds is None else seeds)
        ]


_CH3_MODEL_FREE = ("aif", "aif-reward", "aif-variance", "sac")

SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite(
            "quick",
            "AIF (FEEF) vs SAC on the sparse Mountain Car, a CPU-sized smoke benchmark (claim 1, §3.5)",
            tasks=("mountain_car",),
            algorithms=("aif", "sac"),
            seeds=(0, 1, 2, 3, 4),  # 5: a job costs minutes, and 3 seeds give 10 bootstrap resamples
        ),
        Suite(
            "ch3",
            "thesis ch. 3.5: AIF's objectives vs SAC on Mountain Car, Cup Catch, Half-Cheetah, Ant Maze "
            "(claims 1-5, 5 seeds; hyperparameters were chosen on seeds 100 and up)",
            tasks=("mountain_car", "cup_catch", "half_cheetah_run", "half_cheetah_flip", "ant_maze"),
            algorithms=(*_CH3_MODEL_FREE, "sac-zoo", "aif-info", "aif-info-place", "random"),
            seeds=(0, 1, 2, 3, 4),
            task_algorithms={
                "mountain_car": (*_CH3_MODEL_FREE, "sac-zoo"),
                "cup_catch": (*_CH3_MODEL_FREE, "random"),
                "half_cheetah_run": ("aif", "sac"),
                "half_cheetah_flip": ("aif", "sac"),
                "ant_maze": ("aif-info", "aif-info-place", "random"),
            },
        ),
        Suite(
            "validation",
            "exploration on sparse tasks the thesis does not use: AIF (FEEF) and SAC on dm_control's "
            "cartpole swingup_sparse and reacher hard (episodes to the first reward)",
            tasks=("cartpole_sparse", "reacher_hard"),
            algorithms=("aif", "sac"),
            seeds=(0, 1, 2),
        ),
        Suite(
            "ch6",
            "thesis ch. 6.2.5: CHI on the point mass with a goal change; CHI vs SAC, CEM-MPC, AIF on "
            "Half-Cheetah run (claims 6-7, 5 seeds)",
            tasks=("point_mass", "point_mass_goal", "half_cheetah_run"),
            algorithms=("chi", "chi-es", "chi-no-prior", "sac", "cem-mpc", "aif"),
            seeds=(0, 1, 2, 3, 4),
            task_algorithms={
                "point_mass": ("chi", "chi-es"),
                "point_mass_goal": ("chi", "chi-es"),
                "half_cheetah_run": ("chi", "chi-no-prior", "sac", "cem-mpc", "aif"),
            },
        ),
        Suite(
            "standard",
            "the field's budget: DMC cheetah-run, walker-walk, cup-catch (action repeat 2), HalfCheetah-v5 "
            "(repeat 1) at 100k env steps after action repeat, AIF / CHI / SAC beside published anchors",
            tasks=("cheetah_run", "walker_walk", "cup_catch", "half_cheetah"),
            algorithms=("aif", "chi", "sac", "sac-zoo"),
            seeds=(0, 1, 2),
            default_profile="standard",
            # rl-zoo tunes SAC for HalfCheetah only (no DMC entries).
            task_algorithms={
                "cheetah_run": ("aif", "chi", "sac"),
                "walker_walk": ("aif", "chi", "sac"),
                "cup_catch": ("aif", "chi", "sac"),
            },
        ),
        Suite(
            "throughput",
            "planner FLOP/s vs peak, planning share, AIF / CHI / SAC env steps per second, EFEPlanner vs "
            "TorchRL's CEMPlanner (writes results/throughput/<profile>/throughput.{json,md})",
            tasks=("half_cheetah_run",),
            algorithms=("aif", "chi", "sac"),
            seeds=(0,),
            kind="throughput",
        ),
        Suite(
            "ch4",
            "thesis ch. 4: discrete active inference on chemotaxis, 300 agents x 4 strategies as one tensor "
            "program (writes results/ch4/<profile>/results.json; claims 8-13)",
            tasks=(),
            algorithms=("efe", "instrumental", "epistemic", "random"),
            seeds=(0,),
            kind="batched",
        ),
        Suite(
            "ch5",
            "thesis ch. 5: simulated observers sampling by expected information, predictiveness, "
            "uncertainty or at random on the categorisation task (writes results/ch5/<profile>/seed<k>.json; "
            "claims 18-20)",
            tasks=(),
            algorithms=("expected_information", "predictive", "uncertainty", "random"),
            seeds=tuple(range(30)),  # a seed costs seconds; settings were chosen on seeds 100-102
            kind="observers",
        ),
        Suite(
            "ch61",
            "thesis §6.1.4: hybrid vs standard predictive coding on 8x8 digits, fixed and adaptive "
            "iterations, a mid-run shift, small training sets (writes results/ch61/<profile>/<variant>/"
            "seed<k>.json; claims 14-17; --task picks variants)",
            tasks=(),
            algorithms=("hpc", "pc", "hpc-10", "pc-10", "hpc-adaptive", "hpc-n100", "hpc-n500", "hpc-n1000"),
            seeds=(0, 1, 2),
            kind="ch61",
        ),
    )
}
