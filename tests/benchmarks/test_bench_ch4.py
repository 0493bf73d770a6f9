"""The ch4 suite end to end on the seconds-long ``test`` profile: run, report, claims 8-13."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch as th

from benchmarks.suites.ch4 import Ch4Config, learning_run, log_preferences, true_model


def test_ch4_suite_runs_and_reports(run_bench: Callable, tmp_path: Path) -> None:
    result = run_bench(
        "run", "--suite", "ch4", "--profile", "test", "--task", "chemotaxis", "--results-dir", tmp_path
    )
    assert result.returncode == 0, result.stderr
    res = json.loads((tmp_path / "ch4" / "test" / "results.json").read_text())
    assert set(res["distance"]["200"]) == {"efe", "instrumental", "epistemic", "random"}
    assert len(res["distance"]["200"]["efe"]) == 8 and res["speed"]["speedup"] > 0
    shares = np.array(res["transitions"]["random"]["share"])
    assert abs(shares.sum() - 100.0) < 1e-9
    report = run_bench("report", "--suite", "ch4", "--results-dir", tmp_path)
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "ch4" / "test" / "report.md").read_text()
    assert "| efe |" in text and (tmp_path / "ch4" / "test" / "figures.png").stat().st_size > 10_000
    claims = (tmp_path / "claims-test.md").read_text()
    for n in range(8, 14):
        assert f"| {n}. Ch. 4" in claims
    bad = run_bench("run", "--suite", "ch4", "--profile", "test", "--task", "nope", "--results-dir", tmp_path)
    assert bad.returncode == 2 and "chemotaxis and toy_text" in bad.stdout


def test_true_model_and_random_agents_match_the_world() -> None:
    # Tumbling draws a fresh orientation (P(pos) = 1/2 from either state); running keeps the gradient.
    cfg = Ch4Config(
        n_agents=50,
        learn_steps=300,
        transitions_steps=300,
        true_model_agents=200,
        strategies=("random",),
        durations=(0,),
    )
    gen = th.Generator().manual_seed(0)
    truth = true_model(cfg, gen)
    assert th.allclose(truth[1], th.full((2, 2), 0.5, dtype=th.float64), atol=0.02)
    assert truth[0, 0, 0] > 0.99 and truth[0, 1, 1] > 0.99
    run = learning_run(cfg, log_preferences(16.0), truth, gen, full=False)
    assert run["counts"].sum() == 50 * 299  # transitions of steps 2..300


def test_toy_text_runs_every_algorithm_at_equal_steps(tmp_path: Path) -> None:
    from benchmarks.suites.toy_text import ALGORITHMS, CHECKPOINTS, load, markdown, run_toy_text, write_report

    records = run_toy_text(tmp_path, (0,), steps=150, tasks=("cliffwalking",), eval_episodes=1)
    assert [r["algorithm"] for r in records] == list(ALGORITHMS) and {r["steps"] for r in records} == {150}
    for r in records:
        assert [s for s, _ in r["curve"]] == [15 * (k + 1) for k in range(CHECKPOINTS)]
        reached = [s for s, v in r["curve"] if v >= r["threshold"]]
        assert r["threshold_step"] == (reached[0] if reached else None)
    assert load(tmp_path) == records
    resumed = run_toy_text(tmp_path, (0,), steps=150, tasks=("cliffwalking",), eval_episodes=1)
    assert resumed == records  # resumed, not rerun
    assert "| cliffwalking | discrete_aif | 150 | 1 |" in markdown(records)
    report = write_report(tmp_path)
    assert report is not None and "| cliffwalking | ppo | 150 | 1 |" in report.read_text()
    assert (tmp_path / "toy_text.png").stat().st_size > 10_000


def test_optimal_expected_return_of_each_task() -> None:
    """Value iteration over the time limit against hand-worked and breadth-first optima."""
    from collections import deque

    import gymnasium as gym

    from benchmarks.suites.toy_text import optimal_return

    assert optimal_return("cliffwalking") == pytest.approx(-13.0)  # 13 moves around the cliff, -1 each
    # Taxi is deterministic: the best return from a start is 20 minus the moves before the final drop-off.
    table = gym.make("Taxi-v4").unwrapped.P
    moves = {}
    for start in range(500):
        seen, queue = {start: 0}, deque([start])
        while queue and start not in moves:
            s = queue.popleft()
            for ((_, s2, _, done),) in table[s].values():
                if done:
                    moves[start] = seen[s]
                    break
                if s2 not in seen:
                    seen[s2] = seen[s] + 1
                    queue.append(s2)
    isd = gym.make("Taxi-v4").unwrapped.initial_state_distrib
    expected = sum(p * (20 - moves[s]) for s, p in enumerate(isd) if p > 0)
    assert optimal_return("taxi") == pytest.approx(expected)
    lake = optimal_return("frozenlake8x8")
    assert 0.5 < lake < 1.0  # slippery: no policy always reaches the goal within 100 steps
