"""The ch5 suite end to end on the seconds-long ``test`` profile (run, resume, report, claims 18-20), and
its statistics on hand-made results."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from benchmarks.reports.ch5_report import agreement_change, omission_share, trials_to_criterion, verdicts
from benchmarks.reports.claims import NOT_RUN
from benchmarks.suites.ch5 import STRATEGIES, Ch5Config, run_observer


def test_ch5_suite_runs_resumes_and_reports(run_bench: Callable, tmp_path: Path) -> None:
    result = run_bench("run", "--suite", "ch5", "--profile", "test", "--results-dir", tmp_path)
    assert result.returncode == 0, result.stderr
    folder = tmp_path / "ch5" / "test"
    res = json.loads((folder / "seed0.json").read_text())
    assert set(res["strategies"]) == set(STRATEGIES) and len(res["strategies"]["random"]["correct"]) == 18
    again = run_bench("run", "--suite", "ch5", "--profile", "test", "--results-dir", tmp_path)
    assert again.returncode == 0 and again.stdout.count("skipped") == 3
    report = run_bench("report", "--suite", "ch5", "--results-dir", tmp_path)
    assert report.returncode == 0, report.stderr
    text = (folder / "report.md").read_text()
    assert "| exp. info |" in text and "not available" in text
    assert (folder / "figures.png").stat().st_size > 10_000
    claims = (tmp_path / "claims-test.md").read_text()
    for n in (18, 19, 20):
        assert f"| {n}. Ch. 5" in claims
    assert "**not run**" not in claims.split("| 18.")[1]  # three seeds give verdicts


def test_observers_play_the_same_stimuli_and_record_each_fixation() -> None:
    cfg = Ch5Config(blocks=2, trials_per_block=4)
    runs = {s: run_observer(s, 7, cfg) for s in ("random", "uncertainty")}
    for out in runs.values():
        assert all(len(set(locs)) == 3 for locs in out["locations"])  # three distinct reveals
        assert all(len(a) == 3 and all(0 <= x <= 1 for x in a) for a in out["agreement"])
    # On the first trial the learner knows nothing: every location ties, P(same choice) = 1/6, 1/5, 1/4.
    assert runs["random"]["agreement"][0] == [1 / 6, 1 / 5, 1 / 4]


def _result(correct: list[float], omission: list[list[float]], agreement: list[list[float]]) -> dict:
    per = dict(correct=correct, omission=omission, agreement=agreement)
    return dict(config=dict(blocks=4, trials_per_block=2), strategies={s: per for s in STRATEGIES})


def test_statistics_on_a_hand_made_result(tmp_path: Path) -> None:
    res = _result(
        correct=[0, 0, 1, 0, 1, 1, 1, 1],
        omission=[[0.8, 0.2, 0.5]] * 4 + [[0.8, 0.8, 0.2]] * 4,
        agreement=[[1.0, 1.0, 1.0]] * 6 + [[0.0, 0.0, 0.0]] * 2,
    )
    assert trials_to_criterion(res, "random") == 6  # block 3 is the first with accuracy >= 0.7
    assert omission_share(res, "random", 0.8) == 0.5
    early, late = agreement_change(res)
    assert early == 1.0 and late == 0.75  # blocks 1-3 vs the last five (here all four)
    never = _result([0] * 8, [[0.2, 0.5, 0.8]] * 8, [[1, 1, 1]] * 8)
    assert trials_to_criterion(never, "random") == 10  # one block past the experiment
    assert [v.verdict for v in verdicts(tmp_path, "cpu")] == [NOT_RUN] * 3
