"""Reports on a synthetic result set, and the statistics against hand-computed values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks import store
from benchmarks.__main__ import main
from benchmarks.report import summarise_seed
from benchmarks.stats import bootstrap_ci, iqm, mean_std

# (algorithm, seed) -> per-episode (return, success); 1-based episodes.
SYNTHETIC = {
    ("aif", 0): [(0.0, False), (1.0, True), (1.0, True)],
    ("aif", 1): [(0.0, False), (0.0, False), (1.0, True)],
    ("sac", 0): [(0.0, False), (0.0, False), (0.0, False)],
    ("sac", 1): [(0.0, False), (0.0, False), (0.0, False)],
}


def write_synthetic(results_dir: Path, finished: bool = True, goal: bool = True) -> None:
    """The SYNTHETIC jobs; ``goal=False`` records ``success=None``, as tasks without a goal do."""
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
                w.write(dict(type="done", **fields, episodes=3, env_steps=30, wall_time=3.0,
                             finished_at="2026-01-01T00:01:00+00:00"))  # fmt: skip


def test_report_tables_and_png(results_dir: Path) -> None:
    write_synthetic(results_dir, finished=False)
    assert main(["report", "--results-dir", str(results_dir)]) == 0
    out = results_dir / "quick" / "test"
    text = (out / "report.md").read_text()
    assert "suite `quick`, profile `test`" in text and "episodes of 30 raw steps, action repeat 3" in text
    assert "2 finished, 2 unfinished" in text and "commit: unknown (no git)" in text
    row = next(line for line in text.splitlines() if line.startswith("| aif"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    # seeds | episodes | first success | return/episode | IQM [CI] | success | coverage | plan | wall
    assert cells[1:4] == ["0, 1", "3, 3", "2, 3"]
    per_seed = [2 / 3, 1 / 3]
    assert cells[4] == f"{np.mean(per_seed):.2f} ± {np.std(per_seed, ddof=1):.2f}"
    assert cells[5] == "0.50 [0.33, 0.67]"  # two seeds: the bootstrap spans their values
    assert cells[7] == "0.30 ± 0.00" and cells[8] == "5.0 ± 0.0"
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


def test_summarise_seed_first_success_and_plan_time(results_dir: Path) -> None:
    write_synthetic(results_dir)
    job = next(
        j for j in store.load_results(results_dir) if j.start["algorithm"] == "aif" and j.start["seed"] == 1
    )
    s = summarise_seed(job)
    assert (s.first_success, s.episodes, s.success_rate) == (3, 3, pytest.approx(1 / 3))
    assert s.plan_time_ms == 5.0 and s.final_coverage == pytest.approx(0.3)


def test_iqm_hand_computed() -> None:
    # 8 values: drop the 2 lowest and 2 highest, mean of the middle four.
    assert iqm([10, 1, 7, 3, 100, 5, -50, 4]) == pytest.approx((3 + 4 + 5 + 7) / 4)
    assert iqm([1.0, 2.0, 6.0]) == pytest.approx(3.0)  # fewer than 4: the mean
    assert np.allclose(iqm(np.array([[0, 1, 2, 9], [4, 4, 4, 4]]), axis=-1), [1.5, 4.0])


def test_bootstrap_hand_computed() -> None:
    # Resamples of two seeds {a, b} have means a, (a+b)/2, b with probability 1/4, 1/2, 1/4: the 2.5% and
    # 97.5% quantiles are a and b. A constant sample has a zero-width interval.
    assert bootstrap_ci([1.0, 3.0]) == (1.0, 3.0)
    assert bootstrap_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)
    low, high = bootstrap_ci([0.0, 1.0, 2.0, 3.0, 4.0], statistic=np.mean, n_resamples=20000)
    # Normal approximation of the mean's bootstrap: sd = population std / sqrt(n) = sqrt(2 / 5).
    assert low == pytest.approx(2.0 - 1.96 * np.sqrt(0.4), abs=0.1)
    assert high == pytest.approx(2.0 + 1.96 * np.sqrt(0.4), abs=0.1)
    assert mean_std([1.0, 3.0]) == (2.0, pytest.approx(np.sqrt(2.0)))
