"""The headline table of the README: written from the job files, never by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.__main__ import DEFAULT_RESULTS, README
from benchmarks.reports.headline import BEGIN, END, Headline, headline_markdown, splice

from .test_bench_report import write_synthetic


def test_the_readme_table_is_the_one_the_result_files_give():
    readme = README.read_text()
    block = readme.split(BEGIN, 1)[1].split(END, 1)[0]
    assert block == "\n" + headline_markdown(DEFAULT_RESULTS), "run `python -m benchmarks report`"


def test_headline_rows_hold_the_seeds_mean_and_std(results_dir: Path):
    """aif's success rates are 2/3 and 1/3 (mean 0.5, sample std 0.236), sac's 0 and 0."""
    write_synthetic(results_dir)
    table = headline_markdown(results_dir, (Headline("quick", "test", "mountain_car", "success rate", 1),))
    row = table.splitlines()[2]
    # The budget is 30 decisions at action repeat 3: 90 env steps. No published agent at that budget.
    assert row == (
        "| mountain_car (quick, test) | 90 | 2 | success rate | 1 | 0.50 ± 0.24 | – | – | 0.00 ± 0.00 | – |"
    )
    returns = headline_markdown(results_dir, (Headline("quick", "test", "mountain_car", "return", 1),))
    assert "| 0.5 ± 0.2 | – | – | 0.0 ± 0.0 | – |" in returns
    assert (
        len(headline_markdown(results_dir, (Headline("ch3", "test", "cup_catch", "return", 3),)))
        == len(table.splitlines()[0] + table.splitlines()[1]) + 2
    )  # no jobs: the header alone


def test_splice_replaces_only_the_block():
    page = f"top\n{BEGIN}\nold\n{END}\nbottom\n"
    assert splice(page, "new\n") == f"top\n{BEGIN}\nnew\n{END}\nbottom\n"
    with pytest.raises(ValueError, match="no headline block"):
        splice("no markers", "new\n")


def test_success_after_the_first_and_options_off_by_default_are_named(results_dir: Path):
    # aif seed 0 succeeds in its one episode after its first success; seed 1's first success is its last
    # episode, so it has no such share; sac never succeeds.
    write_synthetic(results_dir)
    row = (Headline("quick", "test", "mountain_car", "success after the first", 1),)
    table = headline_markdown(results_dir, row)
    assert "| success after the first | 1 | 1.00 ± 0.00 (n=1) | – | – | – |" in table
    assert "off by default" not in table
    path = results_dir / "quick" / "test" / "mountain_car" / "aif" / "seed0.jsonl"
    lines = path.read_text().splitlines()
    start = json.loads(lines[0])
    start["hyperparameters"] = dict(terminal_value=True)
    path.write_text("\n".join([json.dumps(start), *lines[1:]]) + "\n")
    noted = headline_markdown(results_dir, row)
    assert "AIF on mountain_car (quick) adds a learned value past the planning horizon" in noted


def test_a_row_at_the_standard_budget_shows_the_evaluation_and_the_published_return(tmp_path: Path):
    """Two seeds of AIF evaluated at 100k env steps (mean returns 300 and 200); a third stopped before it."""
    for seed, final in ((0, 300.0), (1, 200.0), (2, None)):
        fields = dict(suite="standard", task="cheetah_run", algorithm="aif", seed=seed, profile="standard")
        path = tmp_path / "standard" / "standard" / "cheetah_run" / "aif" / f"seed{seed}.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        records = [
            dict(type="start", **fields, budget_env_steps=100_000, total_timesteps=50_000, action_repeat=2)
        ]
        records += [dict(type="eval", **fields, env_steps_after_repeat=50_000, mean_return=100.0)]
        if final is not None:
            records += [dict(type="eval", **fields, env_steps_after_repeat=100_000, mean_return=final)]
            records += [dict(type="done", **fields)]
        path.write_text("".join(json.dumps(r) + "\n" for r in records))
    row = Headline("standard", "standard", "cheetah_run", "return at budget", None)
    line = headline_markdown(tmp_path, (row,)).splitlines()[2]
    assert line == (
        "| cheetah_run (standard, standard) | 100,000 | 2 | return at budget | – "
        "| 250.0 ± 70.7 | – | – | – | 519 |"
    )
