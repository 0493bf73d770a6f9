"""The standard suite: its tasks, agents and budgets, and its report beside the published anchors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from benchmarks.harness import store
from benchmarks.harness.jobs import Job, run_job
from benchmarks.reports import standard_report
from benchmarks.reports.standard_report import UNIT, load_anchors, steps_to_reach
from benchmarks.suites.profiles import PROFILES, TaskSettings
from benchmarks.suites.registry import SUITES
from benchmarks.suites.tasks import TASKS, make_env

SUITE = SUITES["standard"]


@pytest.mark.parametrize("task", SUITE.tasks)
def test_standard_budget_is_100k_env_steps_after_action_repeat_in_1000_step_episodes(task):
    settings = PROFILES["standard"].settings(task, "standard")
    repeat = 1 if task == "half_cheetah" else 2
    assert (settings.episode_steps, settings.action_repeat, settings.env_steps) == (1000, repeat, 100_000)
    assert settings.total_timesteps == 100_000 // repeat  # decisions
    assert settings.eval_every == settings.checkpoint_every == 10_000 and settings.eval_episodes == 10


@pytest.mark.parametrize("task", SUITE.tasks)
def test_each_task_env_gives_flat_float_states_and_its_episode_length(task):
    settings = PROFILES["test"].settings(task, "standard")
    env = make_env(TASKS[task], settings)
    obs, _ = env.reset(seed=0)
    steps, done = 0, False
    while not done:
        obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps, done = steps + 1, terminated or truncated
    assert obs.ndim == 1 and np.isfinite(obs).all() and steps == settings.decisions
    env.close()


def test_settings_refuse_intervals_that_split_an_episode():
    with pytest.raises(
        ValueError, match="checkpoint_every=1500 must be a positive multiple of episode_steps"
    ):
        TaskSettings(1000, 2, 100, checkpoint_every=1500)


def test_zoo_sac_runs_only_where_the_zoo_tunes_it():
    assert [t for t in SUITE.tasks if "sac-zoo" in SUITE.algorithms_of(t)] == ["half_cheetah"]
    for profile in ("standard", "thesis"):
        assert PROFILES[profile].algorithm_kwargs("sac_zoo", "half_cheetah") == dict(learning_starts=10_000)
    assert PROFILES["cpu"].algorithm_kwargs("sac_zoo", "mountain_car")["use_sde"]  # the zoo's Mountain Car
    assert PROFILES["standard"].algorithm_kwargs("sac", "cheetah_run") == {}  # SB3's defaults


def test_anchors_hold_a_reference_return_at_100k_for_every_task():
    anchors = load_anchors()
    assert {a.unit for a in anchors} == {UNIT}
    dmc = {a.task for a in anchors if a.agent == "TD-MPC2" and a.budget == 100_000}
    assert dmc == {"cheetah_run", "walker_walk", "cup_catch"}
    assert {a.task for a in anchors} == set(SUITE.tasks)


def test_steps_to_reach_is_the_first_evaluation_at_or_above_the_threshold():
    evals = [dict(env_steps_after_repeat=s, mean_return=r) for s, r in ((10, 1.0), (20, 5.0), (30, 4.0))]
    job = store.JobRecords(path=None, start={}, episodes=[], done=None, evals=evals)
    assert [steps_to_reach(job, t) for t in (0.5, 4.0, 5.0, 5.1)] == [10, 20, 20, None]


@pytest.fixture(scope="module")
def cup_catch_results(tmp_path_factory):
    """AIF, CHI and SAC on the test profile's Cup Catch, one seed each."""
    results = tmp_path_factory.mktemp("results")
    for algorithm in SUITE.algorithms_of("cup_catch"):
        assert (
            run_job(Job("standard", "cup_catch", algorithm, 0, "test"), results, threads=1).status
            == "finished"
        )
    return results


def test_report_puts_every_agent_beside_the_anchors_and_outside_their_statistics(cup_catch_results):
    md, png, text = standard_report.write_report(cup_catch_results, "test")
    assert md.exists() and png.stat().st_size > 0
    rows = {line.split(" | ")[0].lstrip("| "): line for line in text.splitlines() if line.startswith("| ")}
    for algorithm in ("aif", "chi", "sac"):
        path = Job("standard", "cup_catch", algorithm, 0, "test").path(cup_catch_results)
        last = [json.loads(line) for line in path.read_text().splitlines()][-2]
        assert last["type"] == "eval"
        # The return at the budget is the last evaluation's mean over its episodes, over our one seed,
        # which has no spread to show.
        assert f"| {np.mean(last['returns']):.1f} (one seed) |" in rows[f"{algorithm} (ours)"]
        assert "±" not in rows[f"{algorithm} (ours)"]
        assert "(n=1)" in rows[f"{algorithm} (ours)"]
    assert "TD-MPC2 (published)" in rows and "| 981 |" in rows["TD-MPC2 (published)"]
    assert UNIT in text
