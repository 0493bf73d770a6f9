"""Markdown tables of the reports."""

from __future__ import annotations


def markdown_table(rows: list[dict[str, str]]) -> str:
    """A GitHub markdown table of rows sharing the same keys."""
    if not rows:
        return "(no finished jobs)\n"
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "|".join("---" for _ in keys) + "|"]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    return "\n".join(lines) + "\n"
