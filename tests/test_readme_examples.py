"""Every Python example of the README runs, unmodified, and says how long it takes."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.markdown_examples import check_example, examples

README = Path(__file__).resolve().parents[1] / "README.md"
EXAMPLES = examples(README)


def test_readme_has_examples():
    assert len(EXAMPLES) >= 4


@pytest.mark.parametrize("example", EXAMPLES, ids=[f"line{e.line}" for e in EXAMPLES])
def test_example_runs_and_states_its_time(example, tmp_path):
    check_example(example, tmp_path)
