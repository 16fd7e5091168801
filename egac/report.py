"""Writing results: a Markdown section replaced between its markers, tables, JSON.

Benchmark scripts write their numbers into ``benchmarks/RESULTS.md`` (each into its own
section between ``<!-- name:begin -->`` and ``<!-- name:end -->``, so reruns replace only
what they made) and into JSON beside it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """A Markdown table's lines (``|`` in cells escaped)."""

    def esc(s: str) -> str:
        return str(s).replace("|", "\\|")

    lines = ["| " + " | ".join(map(esc, header)) + " |",
             "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
    return lines


def write_section(path: Path, section: str, begin: str, end_marker: str) -> None:
    """Replace the section of ``path`` between ``begin`` and ``end_marker`` (append it when
    absent; create the file)."""
    text = path.read_text() if path.exists() else "# Benchmark results\n"
    start, end = text.find(begin), text.find(end_marker)
    if start >= 0 and end > start:
        new = text[:start] + section.rstrip("\n") + text[end + len(end_marker):]
    else:
        new = text.rstrip("\n") + "\n\n" + section
    path.parent.mkdir(parents=True, exist_ok=True)
    # Written beside and renamed: a reader never sees half a file.
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(new if new.endswith("\n") else new + "\n")
    tmp.replace(path)


def json_safe(x: Any) -> Any:
    """JSON-safe: NaN/inf -> null, numpy scalars -> Python, tuples -> lists."""
    if isinstance(x, Mapping):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
