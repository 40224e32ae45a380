"""Tables of study results: CSV files for tools and Markdown for the README.

Used by the demo studies (``demos/stress_tests.py``, ``demos/mass_spring_vs_fem.py``); rows
are dictionaries with the same keys.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

Column = tuple[str, str, Callable[[Any], str]]
"""``(key, header, format)`` of one table column."""


def _default(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Write ``rows`` (columns: the keys of the first row) to ``path``, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def markdown_table(rows: Sequence[dict[str, Any]],
                   columns: Sequence[Column] | None = None) -> str:
    """Return ``rows`` as a Markdown table (default: every key, floats to 3 digits)."""
    cols = columns or [(k, k, _default) for k in rows[0]]
    lines = ["| " + " | ".join(header for _, header, _ in cols) + " |",
             "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[key]) for key, _, fmt in cols) + " |" for r in rows]
    return "\n".join(lines)
