"""The ch3, ch6 and throughput suites: listed in --help, per-task algorithms, unknown names still fail."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from benchmarks.__main__ import main
from benchmarks.suites.profiles import PROFILES
from benchmarks.suites.registry import SUITES


def test_help_lists_the_new_suites(run_bench: Callable) -> None:
    result = run_bench("--help")
    assert result.returncode == 0, result.stderr
    for name in ("ch3", "ch6", "throughput", "cup_catch", "ant_maze", "cem-mpc", "sac-zoo", "aif-info"):
        assert name in result.stdout
    run_help = run_bench("run", "--help")
    assert "--ray" in run_help.stdout and "--quiet" in run_help.stdout


def test_suite_jobs_follow_the_task_algorithms() -> None:
    jobs = SUITES["ch3"].jobs("cpu")
    pairs = {(j.task, j.algorithm) for j in jobs}
    assert ("ant_maze", "aif-info") in pairs and ("ant_maze", "sac") not in pairs
    assert ("mountain_car", "sac-zoo") in pairs and ("cup_catch", "sac-zoo") not in pairs
    assert {(j.task, j.algorithm) for j in SUITES["ch6"].jobs("cpu")} >= {("point_mass", "chi")}
    # Every job of every suite has settings under its own profile and thesis.
    for suite in SUITES.values():
        for profile in {suite.default_profile, "thesis"}:
            for job in suite.jobs(profile):
                PROFILES[profile].settings(job.task, job.suite)
    assert PROFILES["cpu"].settings("mountain_car", "ch3").n_episodes == 20
    assert PROFILES["cpu"].settings("point_mass", "ch6").env_kwargs["goal_change_episode"] == 50


def test_every_algorithm_a_task_runs_can_be_selected_by_name() -> None:
    # `--algorithm` is checked against `Suite.algorithms`: an algorithm of one task only (chi-es, the ch6
    # point mass) must be in it, or `--algorithm chi-es` is refused although the suite runs it.
    for suite in SUITES.values():
        for task in suite.tasks:
            assert set(suite.algorithms_of(task)) <= set(suite.algorithms), (suite.name, task)
    jobs = {(j.task, j.algorithm) for j in SUITES["ch6"].jobs("cpu", algorithms=["chi-es"])}
    assert jobs == {("point_mass", "chi-es"), ("point_mass_goal", "chi-es")}
    assert {j.algorithm for j in SUITES["ch6"].jobs("cpu", tasks=["half_cheetah_run"])} == {
        "chi",
        "chi-no-prior",
        "sac",
        "cem-mpc",
        "aif",
    }


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "--suite", "ch99"], "unknown suite 'ch99'"),
        (["run", "--suite", "ch3", "--task", "nope"], "unknown task 'nope'"),
        (["run", "--suite", "ch6", "--task", "cup_catch"], "not in suite 'ch6'"),
        (["run", "--suite", "ch3", "--algorithm", "nope"], "unknown algorithm 'nope'"),
        (["run", "--suite", "ch3", "--task", "ant_maze", "--algorithm", "sac"], "no jobs"),
    ],
)
def test_bad_names_exit_2(
    args: list[str], message: str, capsys: pytest.CaptureFixture, tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main([*args, "--results-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_progress_bars_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    import sys

    from benchmarks.harness import progress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert progress.wanted(quiet=False) and not progress.wanted(quiet=True)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    assert not progress.wanted(quiet=False) and progress.job_bar(3, enabled=False) is None


@pytest.mark.parametrize("profile", ["cpu", "standard", "thesis"])
def test_every_agent_of_every_suite_builds(profile: str) -> None:
    from benchmarks.suites.algorithms import ALGORITHMS
    from benchmarks.suites.tasks import TASKS, make_env

    prof = PROFILES[profile]
    for suite in SUITES.values():
        if suite.kind != "jobs" or profile not in (suite.default_profile, "thesis"):
            continue
        for job in suite.jobs(profile, seeds=[0]):
            task, algorithm = TASKS[job.task], ALGORITHMS[job.algorithm]
            env = make_env(task, prof.settings(job.task, job.suite))
            algorithm.build(env, task, prof.algorithm_kwargs(algorithm.family, job.task), 0, "cpu")
            env.close()
