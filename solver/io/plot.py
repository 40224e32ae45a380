"""``python -m solver plot``: the energies and iterations of ``steps.csv`` as a PNG."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from solver.io.output import parse_steps

__all__ = ["plot_steps"]


def plot_steps(steps_csv: str | Path, png: str | Path) -> Path:
    """Plot the energies and the probe displacements of ``steps.csv`` against time to ``png``.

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
    probes = sorted({k[:-3] for k in rows[0] if re.fullmatch(r".+_u[xyz]", k)})
    fig, axes = plt.subplots(1 + bool(probes), 1, figsize=(7, 3.2 * (1 + bool(probes))),
                             sharex=True, squeeze=False)
    ax = axes[0][0]
    for key in ("kinetic", "elastic", "potential", "total_energy"):
        ax.plot(t, [r[key] for r in rows], label=key.replace("_", " "))
    ax.set_ylabel("energy (J)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    if probes:
        ax = axes[1][0]
        for name in probes:
            for comp in "xyz":
                ax.plot(t, [r[f"{name}_u{comp}"] for r in rows], label=f"{name} u_{comp}")
        ax.set_ylabel("displacement (m)")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel("t (s)")
    fig.suptitle(f"{Path(steps_csv).parent.name}: {len(rows) - 1} steps to t = {t[-1]:.4g} s")
    fig.tight_layout()
    png = Path(png)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png
