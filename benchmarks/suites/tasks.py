"""Tasks: which environment a job runs and how every agent's copy of it is built (thesis §3.4.7, §6.2.5)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
from stable_baselines3.common.monitor import Monitor

from benchmarks.suites.profiles import TaskSettings


@dataclass(frozen=True)
class TaskSpec:
    """A benchmark task.

    :param name: registry key, also the results folder name.
    :param env_id: gymnasium id (``import sb3_aif`` registers the ``sb3_aif/...`` ids).
    :param description: one line for ``--help``.
    :param max_reward: the task's maximum per-step reward, the mean of FEEF's preference prior (§3.4.5);
        None for dense rewards without a known maximum.
    :param reward_per_raw_step: ``max_reward`` is per raw step and the action repeat sums it (Cup Catch:
        up to ``repeat`` per decision); False where reaching it ends the episode (Mountain Car).
    :param coverage_dims: observation dimensions of the state-coverage grid (thesis Fig. 3.3), or None.
    :param coverage_bins: cells per coverage dimension.
    :param maze_coverage: record the share of the maze's free cells visited (:mod:`benchmarks.suites.maze`).
    :param env_kwargs: further arguments of the env factory.
    """

    name: str
    env_id: str
    description: str
    max_reward: float | None = None
    reward_per_raw_step: bool = False
    coverage_dims: tuple[int, ...] | None = None
    coverage_bins: int = 20
    maze_coverage: bool = False
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)


TASKS: dict[str, TaskSpec] = {
    t.name: t
    for t in (
        TaskSpec(
            "mountain_car",
            "sb3_aif/SparseMountainCar-v0",
            "sparse Mountain Car: reward 1 at the goal, else 0",
            max_reward=1.0,
            coverage_dims=(0, 1),
        ),
        TaskSpec("half_cheetah_run", "sb3_aif/HalfCheetahRun-v0", "Half-Cheetah run (needs mujoco)"),
        TaskSpec("half_cheetah_flip", "sb3_aif/HalfCheetahFlip-v0", "Half-Cheetah flip (needs mujoco)"),
        TaskSpec("point_mass", "sb3_aif/PointMassWall-v0", "2-D point mass through a hole in a wall (CHI)"),
        TaskSpec(
            "point_mass_goal",
            "sb3_aif/PointMassWall-v0",
            "the point mass with the goal's position in the observation (CHI)",
            env_kwargs=dict(observe_goal=True),
        ),
        TaskSpec(
            "cup_catch",
            "benchmarks/CupCatch-v0",
            "dm_control ball_in_cup catch: reward 1 while the ball is in the cup (needs dm-control, shimmy)",
            max_reward=1.0,
            reward_per_raw_step=True,
        ),
        TaskSpec(
            "cheetah_run",
            "benchmarks/DMC-cheetah-run-v0",
            "dm_control cheetah run, state observations (needs dm-control, shimmy)",
        ),
        TaskSpec(
            "walker_walk",
            "benchmarks/DMC-walker-walk-v0",
            "dm_control walker walk, state observations (needs dm-control, shimmy)",
        ),
        TaskSpec(
            "cartpole_sparse",
            "benchmarks/DMC-cartpole-swingup_sparse-v0",
            "dm_control cartpole swingup_sparse: reward 1 while the pole is up and the cart centred",
            max_reward=1.0,
            reward_per_raw_step=True,
        ),
        TaskSpec(
            "reacher_hard",
            "benchmarks/DMC-reacher-hard-v0",
            "dm_control reacher hard: reward 1 while the finger is in the small target",
            max_reward=1.0,
            reward_per_raw_step=True,
        ),
        TaskSpec(
            "half_cheetah",
            "benchmarks/HalfCheetah-v5",
            "gymnasium's HalfCheetah-v5: forward velocity minus control cost (needs mujoco)",
        ),
        TaskSpec(
            "ant_maze",
            "benchmarks/AntMazeUMaze-v0",
            "Ant in gymnasium-robotics' U-maze, no reward; score = maze coverage (needs gymnasium-robotics)",
            maze_coverage=True,
        ),
    )
}


def make_env(task: TaskSpec, settings: TaskSettings) -> gym.Env:
    """The task's env with its time limit and action repeat, inside a ``Monitor`` (episode return/length).

    Every algorithm of a job gets its env from here, so all see the same wrappers.
    """
    import sb3_aif  # noqa: F401  (registers the sb3_aif/... ids)
    from benchmarks.suites.task_envs import register_task_envs

    register_task_envs()
    env = gym.make(
        task.env_id,
        episode_steps=settings.episode_steps,
        action_repeat=settings.action_repeat,
        **{**task.env_kwargs, **settings.env_kwargs},
    )
    return Monitor(env)
