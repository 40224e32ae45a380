"""``python -m solver plot``: the energies, probes, forces and gaps of ``steps.csv`` as a PNG."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from solver.io.output import parse_steps, replace_file

__all__ = ["plot_steps"]


def _panels(rows: list[dict[str, float]]) -> list[tuple[str, list[str], bool]]:
    """The panels a run's columns fill: ``(y label, columns, log scale)``."""
    keys = list(rows[0])
    probes = [k for k in keys if re.fullmatch(r".+_u[xyz]", k)]
    forces = [k for k in keys if re.fullmatch(r"(contact_force|reaction_.+|.+_(contact|obstacle)"
                                              r"_force)_[xyz]", k)
              and not k.startswith("reaction_moment_")]
    forces = [k for k in forces if any(r[k] != 0 for r in rows)]
    panels = [("energy (J)", ["kinetic", "elastic", "potential", "total_energy"], False)]
    panels += [("displacement (m)", probes, False)] if probes else []
    panels += [("force (N)", forces, False)] if forces else []
    if "min_distance" in keys and any(0 < r["min_distance"] < float("inf") for r in rows):
        panels.append(("smallest gap (m)", ["min_distance"], True))
    return panels


def plot_steps(steps_csv: str | Path, png: str | Path) -> Path:
    """Plot the columns of ``steps.csv`` against time to ``png``, one panel per kind.

    Energies; the probe displacements; the forces (contact, reactions of the Dirichlet
    groups, each body's) that are not zero throughout; the smallest gap (log scale).

    Raises:
        ValueError: for a file without rows or without the ``t`` column.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = parse_steps(steps_csv)
    if not rows or "t" not in rows[0]:
        raise ValueError(f"{steps_csv}: no steps to plot")
    t = np.array([r["t"] for r in rows])
    panels = _panels(rows)
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 3.2 * len(panels)), sharex=True,
                             squeeze=False)
    for ax, (label, keys, log) in zip(axes[:, 0], panels, strict=True):
        for key in keys:
            values = np.array([r[key] for r in rows], dtype=float)
            ax.plot(t, np.where(np.isfinite(values), values, np.nan), label=key.replace("_", " "))
        ax.set_ylabel(label)
        if log:
            ax.set_yscale("log")
        ax.legend(fontsize=7, ncol=2 if len(keys) > 6 else 1)
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel("t (s)")
    fig.suptitle(f"{Path(steps_csv).parent.name}: {len(rows) - 1} steps to t = {t[-1]:.4g} s")
    fig.tight_layout()
    png = Path(png)  # written whole and renamed into place: a link planted there is replaced
    replace_file(png, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
    return png
