"""Tables of study results: CSV files for tools and Markdown for the README.

Used by the demo studies (``demos/stress_tests.py``, ``demos/mass_spring_vs_fem.py``,
``demos/study_solvers.py``); rows are dictionaries with the same keys.
"""

from __future__ import annotations

import csv
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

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


def nodal_values(u: Any) -> np.ndarray:
    """Return the values of the vector function ``u`` at its dof nodes, on every rank.

    The rows are ordered by the node coordinates (lexicographically), not by the dof
    numbering, so that two runs of the same mesh compare row by row even when their
    partitions differ: ``nodal_values(u1) - nodal_values(u2)``.
    """
    V = u.function_space
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = imap.size_local
    coords = V.tabulate_dof_coordinates()[:n]
    values = u.x.array[: n * bs].reshape(n, bs)
    comm = V.mesh.comm
    coords = np.concatenate(comm.allgather(coords))
    values = np.concatenate(comm.allgather(values))
    order = np.lexsort(np.round(coords, 10).T[::-1])
    return np.asarray(values[order])
