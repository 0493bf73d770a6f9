"""The documentation site builds in strict mode, every Python example on its pages runs and says how long it
takes, and every included result file is shown whole but for its figure lines."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.markdown_examples import check_example, examples

ROOT = Path(__file__).resolve().parents[1]
#: The pages, without the result files that docs/results links in.
DOCS = ROOT / "docs"
PAGES = sorted(p for p in DOCS.rglob("*.md") if "results" not in p.relative_to(DOCS).parts)
#: Examples shown in the README as well run once, in its test.
README_CODE = {e.code for e in examples(ROOT / "README.md")}
EXAMPLES = [e for page in PAGES for e in examples(page) if e.code not in README_CODE]
#: A snippet of lines of a file: ``--8<-- "path:start:end"``.
LINE_SNIPPET = re.compile(r'^--8<-- "([^":]+):(-?\d+):(-?\d+)"$', re.MULTILINE)
IMAGE = re.compile(r"^!\[[^\]]*\]\([^)]+\)$")


def test_docs_build_in_strict_mode(tmp_path):
    """A broken link, a missing API name, a missing snippet or a page left out of the nav fails the build."""
    if importlib.util.find_spec("mkdocs") is None:
        pytest.fail("mkdocs is part of the tests extra (through docs) and must be installed")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1"}
    command = [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")]
    result = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-8000:]
    assert (tmp_path / "site" / "algorithms" / "aif" / "index.html").exists()


def test_every_page_has_its_examples_found():
    assert len(EXAMPLES) >= 5


@pytest.mark.parametrize("example", EXAMPLES, ids=[e.name for e in EXAMPLES])
def test_docs_example_runs_and_states_its_time(example, tmp_path):
    check_example(example, tmp_path)


def included_lines() -> list[tuple[str, str, int, int]]:
    """(page, included file, first line, last line) of every line-range snippet of the pages."""
    found = []
    for page in PAGES:
        found += [(page.name, path, int(a), int(b)) for path, a, b in LINE_SNIPPET.findall(page.read_text())]
    return found


def test_line_snippets_leave_out_only_figures():
    """A report's figure link is relative to the report, so a page includes the report without it and shows
    the figure itself; every other line of the report is on the page, so no number is left behind."""
    snippets = included_lines()
    assert snippets, "the pages include the harness' reports"
    for page, path, first, last in snippets:
        lines = (ROOT / path).read_text().split("\n")  # as pymdownx.snippets reads it
        total = len(lines)
        start = first - 1 if first > 0 else total + first
        end = last if last > 0 else total + 1 + last
        left_out = lines[:start] + lines[end:]
        assert all(not line.strip() or IMAGE.match(line.strip()) for line in left_out), (
            f"{page} leaves out lines of {path} that are not figures: {left_out}"
        )


def test_design_page_names_every_core_module():
    text = (DOCS / "guides" / "design.md").read_text()
    rows = set(re.findall(r"^\| `aif_core/(\w+)\.py` \|", text, re.MULTILINE))
    modules = {p.stem for p in (ROOT / "aif_core").glob("*.py")} - {"__init__"}
    assert modules <= rows, f"modules without a row on the design page: {sorted(modules - rows)}"


def test_tasks_page_names_every_registered_id_and_task():
    from benchmarks.suites.task_envs import ANT_MAZE_ID, CUP_CATCH_ID
    from benchmarks.suites.tasks import TASKS
    from sb3_aif.envs.registration import ENV_ENTRY_POINTS

    text = (DOCS / "guides" / "tasks.md").read_text()
    names = [*ENV_ENTRY_POINTS, CUP_CATCH_ID, ANT_MAZE_ID, *TASKS]
    assert [name for name in names if f"`{name}`" not in text] == []


def test_front_page_links_every_page():
    text = (DOCS / "index.md").read_text()
    pages = [p.relative_to(DOCS).as_posix() for p in PAGES if p.name != "index.md"]
    assert [page for page in pages if f"]({page})" not in text] == []
