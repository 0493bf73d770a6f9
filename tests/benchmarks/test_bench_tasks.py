"""Tiny test-profile jobs of the ch3 / ch6 tasks: Cup Catch, Ant Maze's maze coverage, CHI's statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from benchmarks.harness import store
from benchmarks.harness.jobs import Job, run_job


def run(results_dir: Path, suite: str, task: str, algorithm: str) -> tuple[dict, list[dict]]:
    job = Job(suite, task, algorithm, 0, "test")
    outcome = run_job(job, results_dir, threads=1)
    assert outcome.status == "finished", outcome.error
    records = store.read_records(job.path(results_dir))
    return records[0], [r for r in records if r["type"] == "episode"]


def test_ant_maze_records_maze_coverage(results_dir: Path) -> None:
    start, episodes = run(results_dir, "ch3", "ant_maze", "random")
    assert start["env_id"] == "benchmarks/AntMazeUMaze-v0" and len(episodes) == 3
    coverage = [e["maze_coverage"] for e in episodes]
    assert coverage == sorted(coverage) and 1 / 7 <= coverage[0] <= coverage[-1] <= 1.0
    assert all(e["return"] == 0.0 and e["success"] is None for e in episodes)


def test_cup_catch_episodes(results_dir: Path) -> None:
    _, episodes = run(results_dir, "ch3", "cup_catch", "aif-reward")
    assert len(episodes) == 3 and all(e["length"] == 10 and isinstance(e["success"], bool) for e in episodes)


def test_chi_point_mass_statistics(results_dir: Path) -> None:
    start, episodes = run(results_dir, "ch6", "point_mass", "chi")
    assert start["env_kwargs"] == {"goal_change_episode": 2}
    planned = [e for e in episodes if "plan_amortised_std" in e]
    assert planned and all({"plan_kl_init_final", "plan_iterations"} <= set(e) for e in planned)


def test_ant_maze_observes_torso_position_first() -> None:
    """29 values as in the thesis: the torso (x, y) that the coverage counts, then the ant's own 27."""
    import gymnasium as gym

    from benchmarks.suites.task_envs import ANT_MAZE_ID, register_task_envs

    register_task_envs()
    env = gym.make(ANT_MAZE_ID, episode_steps=8, action_repeat=4)
    obs, info = env.reset(seed=0)
    assert env.observation_space.shape == (29,) and obs.shape == (29,) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:2], info["torso_xy"], rtol=1e-6)
    for _ in range(2):
        obs, reward, _, _, info = env.step(env.action_space.sample())
        np.testing.assert_allclose(obs[:2], info["torso_xy"], rtol=1e-6)
        assert reward == 0.0 and env.observation_space.contains(obs)
    env.close()
