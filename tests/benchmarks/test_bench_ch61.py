"""The ch61 suite on the seconds-long ``test`` profile: run, resume, report and claims 14-17."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch as th

from benchmarks.__main__ import main
from benchmarks.suites.ch61 import digits, turn


def test_ch61_suite_runs_resumes_and_reports(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["run", "--suite", "ch61", "--profile", "test", "--task", "hpc", "hpc-adaptive", "--seeds", "0"]
    args += ["--results-dir", str(tmp_path)]
    assert main(args) == 0
    run = json.loads((tmp_path / "ch61" / "test" / "hpc-adaptive" / "seed0.json").read_text())
    assert len(run["iterations"]) == 2 * run["config"]["batches"] and run["config"]["threshold"] == 0.005
    assert [e["batch"] for e in run["evals"]] == list(range(0, 41, 10))
    capsys.readouterr()
    assert main(args) == 0 and capsys.readouterr().out.count("done already") == 2
    assert main(["report", "--suite", "ch61", "--results-dir", str(tmp_path)]) == 0
    text = (tmp_path / "ch61" / "test" / "report.md").read_text()
    assert "| hpc-adaptive | 100 | 0.005 |" in text
    assert (tmp_path / "ch61" / "test" / "figures.png").stat().st_size > 10_000
    claims = (tmp_path / "claims-test.md").read_text()
    assert "| 14. §6.1" in claims and "no finished runs of pc" in claims and "| 15. §6.1" in claims
    capsys.readouterr()
    assert main(["run", "--suite", "ch61", "--profile", "test", "--task", "nope"]) == 2
    assert "variants" in capsys.readouterr().out


def test_digits_split_and_turn() -> None:
    x_train, y_train, x_test, y_test = digits()
    assert x_train.shape == (1300, 64) and x_test.shape == (497, 64)
    assert float(x_train.min()) >= 0.0 and float(x_train.max()) <= 1.0
    assert len(set(y_test.tolist())) == 10
    image = th.arange(64.0).reshape(1, 64)
    turned = turn(image).reshape(8, 8)
    assert turned[0, 0] == image.reshape(8, 8)[0, 7]  # a quarter turn anticlockwise
    assert th.equal(turn(turn(turn(turn(image)))), image)
