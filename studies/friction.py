"""How many friction refreshes a step needs: the measurement behind ``friction_iterations``.

Usage: ``python studies/friction.py --out out/friction`` (``make contact`` runs it too). For
``friction_iterations`` 0, 1 and 2 it runs three scenes that show what the refresh does and
costs:

* a 0.2 m cube landing at 3.1 m/s with 0.3 m/s sideways (``mu = 0.3``): the friction force in
  the step the contact begins (lagged at the step's start it is zero there);
* the same cube on a 30 degree slope (``mu = 0.4``): the error of its acceleration against
  ``g (sin - mu cos)``;
* the drop of ``demos/scenes/drop.toml`` with ``mu = 0.3``: Newton iterations per step.

It prints the table, writes it as CSV to ``--out`` and replaces the docs page's block between
``<!-- friction:start -->`` and ``<!-- friction:end -->`` (``--no-docs``: leave it).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene, parse_scene, with_changes
from solver.simulation import run

from study_tools import markdown_table, replace_doc_block, write_csv

ROOT = Path(__file__).resolve().parents[1]
THETA = math.radians(30.0)
G = 9.81
BOX = 0.2
MASS = 1000.0 * BOX**3


def cube(**sections: Any) -> Any:
    """A 0.2 m neo-Hookean cube above the ground plane ``z = -0.03`` (P1, h = 1/60 s)."""
    data: dict[str, Any] = {
        "mesh": {"generator": "box", "size": [BOX] * 3, "resolution": 0.05},
        "material": {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
                     "density": 1000.0},
        "time": {"integrator": "implicit-euler", "dt": 1 / 60, "steps": 6},
        "gravity": {"acceleration": [0.0, 0.0, -G]},
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -0.03], "normal": [0.0, 0.0, 1.0],
                      "friction": 0.3}],
        "output": {"xdmf": False},
    }
    data.update(sections)
    return parse_scene(data, ROOT)


def _rows(scene: Any, out: Path) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    rows = run(scene, out, MPI.COMM_WORLD).rows
    return rows, time.perf_counter() - t0


def landing(iterations: int, out: Path) -> dict[str, Any]:
    """The friction force in the landing step, as a fraction of ``mu N``."""
    scene = cube(initial={"velocity": [0.3, 0.0, -3.1]},
                 contact={"friction_iterations": iterations})
    rows, wall = _rows(scene, out / f"landing{iterations}")
    first = next(r for r in rows if r["contact_force_z"] > 1.0)
    friction = abs(first["contact_force_x"]) / (0.3 * first["contact_force_z"])
    return {"landing_step_friction": friction, "landing_s": wall}


def slope(iterations: int, out: Path) -> dict[str, Any]:
    """The relative error of the sliding acceleration on the slope."""
    scene = cube(**{"gravity": {"acceleration": [G * math.sin(THETA), 0.0, -G * math.cos(THETA)]},
                    "time": {"integrator": "implicit-euler", "dt": 1 / 60, "steps": 40},
                    "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -3.2e-4],
                                  "normal": [0.0, 0.0, 1.0], "friction": 0.4}],
                    "contact": {"friction_iterations": iterations}})
    rows, wall = _rows(scene, out / f"slope{iterations}")
    t = np.array([r["t"] for r in rows])
    v = np.array([r["momentum_x"] for r in rows]) / MASS
    a = np.polyfit(t[t >= 0.2], v[t >= 0.2], 1)[0]
    expected = G * (math.sin(THETA) - 0.4 * math.cos(THETA))
    its = [int(r["newton_its"]) for r in rows[1:]]
    return {"slope_a_error": a / expected - 1.0, "slope_newton_total": sum(its),
            "slope_s": wall}


def drop(iterations: int, out: Path) -> dict[str, Any]:
    """Newton iterations of the drop with friction."""
    scene = with_changes(load_scene(ROOT / "demos" / "scenes" / "drop.toml"),
                         {"obstacle[0].friction": 0.3, "output.xdmf": False,
                          "contact.friction_iterations": iterations})
    rows, wall = _rows(scene, out / f"drop{iterations}")
    its = [int(r["newton_its"]) for r in rows[1:]]
    return {"drop_newton_median": float(np.median(its)), "drop_newton_max": max(its),
            "drop_newton_total": sum(its), "drop_s": wall}


COLUMNS = [
    ("friction_iterations", "`friction_iterations`", str),
    ("landing_step_friction", "landing step: friction / (mu N)", lambda v: f"{v:.3f}"),
    ("slope_a_error", "slope: error of a", lambda v: f"{100 * v:+.2f}%"),
    ("slope_newton_total", "slope: Newton its", str),
    ("drop_newton_median", "drop: median its", lambda v: f"{v:.0f}"),
    ("drop_newton_max", "drop: max its", str),
    ("drop_newton_total", "drop: Newton its", str),
    ("drop_s", "drop: wall (s)", lambda v: f"{v:.2f}"),
]


def table(out: Path, counts: tuple[int, ...] = (0, 1, 2)) -> list[dict[str, Any]]:
    """One row per ``friction_iterations``."""
    return [{"friction_iterations": n, **landing(n, out), **slope(n, out), **drop(n, out)}
            for n in counts]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/friction")
    parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
    args = parser.parse_args()
    out = Path(args.out)
    rows = table(out)
    if MPI.COMM_WORLD.rank != 0:
        return
    text = markdown_table(rows, COLUMNS)
    print(text)
    write_csv(rows, out / "friction.csv")
    if not args.no_docs:
        replace_doc_block("friction", text)


if __name__ == "__main__":
    main()
