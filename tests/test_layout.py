"""The repository's layout: imports point down the layers with no circles, and no history in code or docs.

Layers, top to bottom: the console-script launcher ``sb3_aif_benchmarks``, the harness ``benchmarks``, the
adapters ``sb3_aif`` and ``torchrl_aif`` (beside each other, neither importing the other), the core
``aif_core``. Inside a package a module never imports its own package's ``__init__`` (which sits above it),
other than to name a submodule (``from pkg import submodule``).
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("aif_core", "sb3_aif", "torchrl_aif", "benchmarks", "sb3_aif_benchmarks")
LAYER = {"aif_core": 0, "sb3_aif": 1, "torchrl_aif": 1, "benchmarks": 2, "sb3_aif_benchmarks": 3}


def module_files(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the project's packages under ``root``."""
    modules = {}
    for package in PACKAGES:
        for path in (root / package).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return modules


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the project's modules it imports anywhere in its body (deferred imports included).

    ``from pkg import name`` is an edge to ``pkg.name`` where that is a module, else to ``pkg``; every name
    resolves to the longest dotted prefix that is a module of the project.
    """

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        edges: set[str] = set()
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*parent, *([base] if base else [])])
                targets = [
                    f"{base}.{a.name}" if f"{base}.{a.name}" in modules else resolve(base) for a in node.names
                ]
            else:
                continue
            edges.update(t for t in targets if t is not None and t != module)
        graph[module] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def upward_imports(graph: dict[str, set[str]], modules: dict[str, Path]) -> list[str]:
    """Imports that run up: into a higher layer, across the adapters, or into the importer's own package
    ``__init__`` (or an enclosing one)."""
    found = []
    for module, targets in graph.items():
        top = module.split(".")[0]
        for target in targets:
            other = target.split(".")[0]
            if other != top and (LAYER[other] >= LAYER[top]):
                found.append(f"{module} -> {target}")
            elif other == top and modules[target].name == "__init__.py" and module.startswith(target + "."):
                found.append(f"{module} -> {target} (its own package)")
    return sorted(found)


def test_the_import_graph_has_no_circles_and_points_down():
    modules = module_files()
    graph = import_graph(modules)
    assert cycles(graph) == []
    assert upward_imports(graph, modules) == []


def test_the_checks_see_a_circle_and_an_upward_import(tmp_path):
    """The graph checks find what they look for, on a small tree of the same layout."""
    for package, files in {
        "aif_core": {"__init__.py": "", "a.py": "from aif_core import b\n", "b.py": "import aif_core.a\n"},
        "sb3_aif": {"__init__.py": "X = 1\n", "algo.py": "def f():\n    from sb3_aif import X\n"},
        "torchrl_aif": {"__init__.py": "", "m.py": "from sb3_aif.algo import f\n"},
        "benchmarks": {"__init__.py": ""},
        "sb3_aif_benchmarks": {"__init__.py": ""},
    }.items():
        (tmp_path / package).mkdir()
        for name, text in files.items():
            (tmp_path / package / name).write_text(text)
    modules = module_files(tmp_path)
    graph = import_graph(modules)
    assert cycles(graph) == [["aif_core.a", "aif_core.b"]]
    assert upward_imports(graph, modules) == [
        "sb3_aif.algo -> sb3_aif (its own package)",
        "torchrl_aif.m -> sb3_aif.algo",
    ]


def _tracked(*patterns: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", *patterns], cwd=ROOT, capture_output=True, text=True, check=True)
    return [ROOT / p for p in out.stdout.split()]


def _commits_named(paths: list[Path]) -> list[str]:
    """``path: token`` for every hex token of 7-40 characters in the files that names a commit here."""
    candidates: dict[str, list[str]] = {}
    for path in paths:
        for token in set(re.findall(r"\b[0-9a-f]{7,40}\b", path.read_text())):
            if re.search(r"[a-f]", token) and re.search(r"[0-9]", token):
                candidates.setdefault(token, []).append(str(path.relative_to(ROOT)))
    named = []
    for token, files in sorted(candidates.items()):
        check = ["git", "rev-parse", "--verify", "--quiet", f"{token}^{{commit}}"]
        if subprocess.run(check, cwd=ROOT, capture_output=True).returncode == 0:
            named += [f"{f}: {token}" for f in files]
    return named


@pytest.mark.skipif(not (ROOT / ".git").exists(), reason="needs the git history to tell hashes from hex")
def test_no_commit_hash_in_code_readme_or_docs():
    """Measurement history belongs in commit messages; result files (which record their commit) excepted."""
    paths = _tracked("*.py", "README.md", "docs/*.md", "docs/**/*.md", "mkdocs.yml", "pyproject.toml")
    assert _commits_named(paths) == []


def test_no_citation_of_a_document_outside_the_repository():
    """Code and docs cite the thesis' sections and equations, never the project's private notes."""
    paths = _tracked("*.py", "*.md", "*.yml", "*.toml")
    offenders = [str(p.relative_to(ROOT)) for p in paths if re.search(r"\bSPEC\b", p.read_text())]
    assert offenders == []
