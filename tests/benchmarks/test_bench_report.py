"""Reports on a synthetic result set, and the statistics against hand-computed values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks.__main__ import main
from benchmarks.harness import store
from benchmarks.harness.store import JobRecords
from benchmarks.reports.report import _panels, grid_curve, summarise_seed
from benchmarks.reports.stats import interval, mean_std

# (algorithm, seed) -> per-episode (return, success); 1-based episodes.
SYNTHETIC = {
    ("aif", 0): [(0.0, False), (1.0, True), (1.0, True)],
    ("aif", 1): [(0.0, False), (0.0, False), (1.0, True)],
    ("sac", 0): [(0.0, False), (0.0, False), (0.0, False)],
    ("sac", 1): [(0.0, False), (0.0, False), (0.0, False)],
}


def write_synthetic(
    results_dir: Path, finished: bool = True, goal: bool = True, compile_seconds: float | None = None
) -> None:
    """The SYNTHETIC jobs; ``goal=False`` records ``success=None``, as tasks without a goal do; AIF's done
    records carry ``compile_seconds``."""
    for (algorithm, seed), episodes in SYNTHETIC.items():
        fields = dict(suite="quick", task="mountain_car", algorithm=algorithm, seed=seed, profile="test")
        path = results_dir / "quick" / "test" / "mountain_car" / algorithm / f"seed{seed}.jsonl"
        with store.RecordWriter(path) as w:
            w.write(
                dict(type="start", **fields, env_id="sb3_aif/SparseMountainCar-v0", episode_steps=30,
                     action_repeat=3, decisions_per_episode=10, budget_episodes=3, total_timesteps=30,
                     machine=dict(platform="test", cpu_count=2, python="3", torch="2", gpu=None),
                     commit=None, device="cpu", torch_threads=1, started_at="2026-01-01T00:00:00+00:00")
            )  # fmt: skip
            for i, (ret, success) in enumerate(episodes, start=1):
                record = dict(
                    type="episode",
                    **fields,
                    episode=i,
                    env_steps=10 * i,
                    success=success if goal else None,
                    length=10,
                )
                record.update({"return": ret, "wall_time": float(i), "coverage": 0.1 * i})
                if algorithm == "aif" and i > 1:
                    record["plan_time_ms"] = 5.0
                w.write(record)
            if finished or algorithm == "aif":
                compiled = compile_seconds if algorithm == "aif" else None
                w.write(dict(type="done", **fields, episodes=3, env_steps=30, wall_time=3.0,
                             compile_seconds=compiled, finished_at="2026-01-01T00:01:00+00:00"))  # fmt: skip


def test_report_tables_and_png(results_dir: Path) -> None:
    write_synthetic(results_dir, finished=False)
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    out = results_dir / "quick" / "test"
    text = (out / "report.md").read_text()
    assert "suite `quick`, profile `test`" in text and "episodes of 30 raw steps, action repeat 3" in text
    assert "2 finished, 2 unfinished" in text and "commit: unknown (no git)" in text
    row = next(line for line in text.splitlines() if line.startswith("| aif"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # seeds | episodes | first success | return/episode | IQM [CI] (n) | success | success [CI] (n) |
    # success after the first | coverage | plan | wall
    assert cells[1:4] == ["0, 1", "3, 3", "2, 3"]
    per_seed = [2 / 3, 1 / 3]
    assert cells[4] == f"{np.mean(per_seed):.2f} ± {np.std(per_seed, ddof=1):.2f}"
    assert cells[5] == "0.50 [0.33, 0.67] (n=2)"  # two seeds: the bootstrap spans their values
    assert cells[7] == "0.50 [0.33, 0.67] (n=2)"  # success rates 2/3 and 1/3
    assert cells[8] == "1.00 ± 0.00"  # seed 0 succeeded in the one episode after its first; seed 1 had none
    assert cells[9] == "0.30 ± 0.00" and cells[10] == "5.0 ± 0.0"
    assert "compiling" not in text  # no job compiled
    assert "intervals of fewer than 5 seeds say little" in text
    assert not any(line.startswith("| sac") for line in text.splitlines())  # unfinished: not counted
    assert (out / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("goal", [True, False])
def test_report_first_success_only_for_tasks_with_a_goal(results_dir: Path, goal: bool) -> None:
    write_synthetic(results_dir, goal=goal)
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    text = (results_dir / "quick" / "test" / "report.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| sac"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[3] == ("never, never" if goal else "–, –")
    assert cells[6] == ("0.00 ± 0.00" if goal else "–")
    assert ("an episode ends early at the goal" in text) is goal


def test_report_shows_compile_times_where_a_job_compiled(results_dir: Path) -> None:
    write_synthetic(results_dir, compile_seconds=12.0)
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    lines = (results_dir / "quick" / "test" / "report.md").read_text().splitlines()
    header = next(line for line in lines if line.startswith("| algorithm"))
    assert header.rstrip(" |").endswith("of which compiling s")
    assert next(line for line in lines if line.startswith("| aif")).endswith("| 12 ± 0 |")
    assert next(line for line in lines if line.startswith("| sac")).endswith("| – |")


def test_summarise_seed_first_success_and_plan_time(results_dir: Path) -> None:
    write_synthetic(results_dir)
    job = next(
        j for j in store.load_results(results_dir) if j.start["algorithm"] == "aif" and j.start["seed"] == 1
    )
    s = summarise_seed(job)
    assert (s.first_success, s.episodes, s.success_rate) == (3, 3, pytest.approx(1 / 3))
    assert s.success_after_first is None  # its first success was its last episode
    assert s.plan_time_ms == 5.0 and s.final_coverage == pytest.approx(0.3)


def test_rliable_intervals_hand_computed() -> None:
    # 8 values: rliable's IQM drops the 2 lowest and 2 highest and means the middle four.
    assert interval([10, 1, 7, 3, 100, 5, -50, 4]).estimate == pytest.approx((3 + 4 + 5 + 7) / 4)
    assert interval([1.0, 2.0, 6.0]).estimate == pytest.approx(3.0)  # fewer than 4: the mean
    # Resamples of two seeds {a, b} have means a, (a+b)/2, b: the 95% interval is [a, b].
    two = interval([1.0, 3.0], "mean")
    assert (two.estimate, two.low, two.high, two.n) == (2.0, 1.0, 3.0, 2)
    assert str(interval([2.0, 2.0, 2.0])) == "2.00 [2.00, 2.00] (n=3)"
    wide = interval([0.0, 1.0, 2.0, 3.0, 4.0], "mean")
    # Normal approximation of the mean's bootstrap: sd = population std / sqrt(n) = sqrt(2 / 5).
    assert wide.low == pytest.approx(2.0 - 1.96 * np.sqrt(0.4), abs=0.15)
    assert wide.high == pytest.approx(2.0 + 1.96 * np.sqrt(0.4), abs=0.15)
    assert mean_std([1.0, 3.0]) == (2.0, pytest.approx(np.sqrt(2.0)))


def test_rliable_intervals_do_not_depend_on_numpys_global_generator() -> None:
    # rliable resamples with np.random, ignoring its random_state: the interval must not follow the state
    # others left in it, and the caller's state must be as it was.
    values = [0.2, 0.0, 0.6, 0.5, 0.0]
    found = set()
    for seed in range(6):
        np.random.seed(seed)
        found.add(str(interval(values)))
        assert np.random.rand() == np.random.RandomState(seed).rand()  # the caller's stream, untouched
    assert len(found) == 1


def _job(seed: int, episodes: list[dict]) -> JobRecords:
    start = dict(seed=seed, algorithm="aif", total_timesteps=100, decisions_per_episode=20)
    return JobRecords(path=Path(f"seed{seed}.jsonl"), start=start, episodes=episodes, done={"env_steps": 100})


def test_curves_on_a_common_step_grid_keep_every_seed() -> None:
    # Seed 0 succeeds: 10 short episodes; seed 1 runs 5 full ones. By episode number, episodes 6-10 would
    # hold seed 0 alone and the coverage mean would fall from 0.75 to 0.5 (never falling within a seed).
    fast = _job(0, [dict(episode=i, env_steps=10 * i, coverage=0.5) for i in range(1, 11)])
    slow = _job(1, [dict(episode=i, env_steps=20 * i, coverage=0.2 * i) for i in range(1, 6)])
    grid = np.linspace(0, 100, 11)[1:]
    x, mean, low, high = grid_curve([fast, slow], "coverage", grid)
    np.testing.assert_allclose(x, grid[1:])  # step 10: seed 1 has no finished episode yet, left out
    np.testing.assert_allclose(mean, [0.35, 0.35, 0.45, 0.45, 0.55, 0.55, 0.65, 0.65, 0.75])
    assert np.all(np.diff(mean) >= 0)
    np.testing.assert_allclose(low, [0.2, 0.2, 0.4, 0.4, 0.5, 0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(high, [0.5, 0.5, 0.5, 0.5, 0.6, 0.6, 0.8, 0.8, 1.0])


def test_success_curve_is_the_share_of_episodes_so_far() -> None:
    job = _job(0, [dict(episode=i, env_steps=25 * i, success=s, **{"return": float(s)})
                   for i, s in enumerate([False, True, True, False], 1)])  # fmt: skip
    x, mean, _, _ = grid_curve([job], "success", np.array([25.0, 50.0, 75.0, 100.0]))
    np.testing.assert_allclose(mean, [0.0, 0.5, 2 / 3, 0.5])
    # A 0/1 return is the success indicator: the success-rate panel alone shows it.
    assert [key for key, _, _ in _panels([job])] == ["success"]


def test_constant_and_reward_free_panels_are_left_out() -> None:
    episodes = [dict(episode=i, env_steps=20 * i, maze_coverage=0.1 * i, plan_iterations=4.0,
                     **{"return": 0.0}) for i in range(1, 6)]  # fmt: skip
    assert [key for key, _, _ in _panels([_job(0, episodes)])] == ["maze_coverage"]


def test_report_of_a_task_without_finished_jobs(results_dir: Path) -> None:
    write_synthetic(results_dir, finished=False)
    for aif in (results_dir / "quick" / "test" / "mountain_car" / "aif").iterdir():
        aif.unlink()  # only the unfinished SAC jobs remain
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    text = (results_dir / "quick" / "test" / "report.md").read_text()
    assert "0 finished, 2 unfinished" in text and "(no finished jobs)" in text
    assert (results_dir / "quick" / "test" / "curves.png").read_bytes()[:4] == b"\x89PNG"


def test_the_header_names_the_commit_of_every_job() -> None:
    from benchmarks.reports.report import _commit_text

    def start(task, algorithm, seed, sha, dirty=False):
        return dict(task=task, algorithm=algorithm, seed=seed, commit=dict(commit=sha, dirty=dirty))

    clean = "a" * 40
    one = [start("mountain_car", "aif", s, clean) for s in range(3)]
    assert _commit_text(one) == "`aaaaaaaaaaaa` (clean), all 3 jobs"
    mixed = [*one, start("mountain_car", "sac", 1, "b" * 40, dirty=True), start("cup_catch", "sac", 0, clean)]
    assert _commit_text(mixed) == (
        "`aaaaaaaaaaaa` (clean): cup_catch/sac seeds 0, mountain_car/aif seeds 0,1,2; "
        "`bbbbbbbbbbbb` (uncommitted changes): mountain_car/sac seeds 1"
    )
