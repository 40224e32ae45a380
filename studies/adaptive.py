r"""Work against precision: fixed steps and steps chosen by a tolerance (``[time] tolerance``).

Run with ``mpirun -n 2 python studies/adaptive.py --out out/adaptive`` (``make adaptive``).
Three scenes of ``demos/scenes``: the cantilever released under gravity (slow bending), the
block dropped on the ground (free flight, an impact, rest) and the two balls colliding (an
elastic impact between bodies). Each is run with implicit Euler and BDF2, at fixed steps
``dt``, ``dt/2``, ``dt/4`` (``dt`` the scene's) and with the tolerances ``--tolerances`` and
``dt`` as the largest step. The error of a run is the largest distance, over the scene's
output times (every ``dt``, which the steps land on whatever they are), of its tracked point
from the reference's, relative to the largest reference displacement: the cantilever's tip,
the block's foot, the balls' centres of mass. The reference is BDF2 at ``dt/32`` (the
collision's: ``dt/128``). The collision also gives the kinetic energy kept through the impact
(final over initial). Prints a table, writes ``adaptive.csv`` and ``adaptive.png``.
"""

import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene, with_changes
from solver.simulation import run

from study_tools import (
    SCENES,
    finish_axes,
    markdown_table,
    publish,
    save_figure,
    subplots,
    write_csv,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/adaptive", help="output folder")
parser.add_argument("--scenes", nargs="+", default=["cantilever", "drop", "collision"])
parser.add_argument("--tolerances", type=float, nargs="+", default=[1e-2, 1e-3, 1e-4, 1e-5])
parser.add_argument("--factors", type=int, nargs="+", default=[1, 2, 4],
                    help="fixed steps: the scene's dt divided by these")
parser.add_argument("--reference-factor", type=int,
                    help="the reference's dt divisor (default: 32, the collision 128)")
parser.add_argument("--end", type=float, help="a shorter final time (s) for every scene")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD

REFERENCE_FACTOR = {"cantilever": 32, "drop": 32, "collision": 128}
"""The reference's ``dt`` divisor: the collision's error control reaches below ``dt/32``."""

TRACKED = {
    "cantilever": ("tip_ux", "tip_uy", "tip_uz"),
    "drop": ("foot_ux", "foot_uy", "foot_uz"),
    "collision": ("left_com_x", "left_com_y", "left_com_z",
                  "right_com_x", "right_com_y", "right_com_z"),
}
"""The ``steps.csv`` columns whose distance to the reference is the error."""


def scene_of(name, integrator, dt_factor=1, tolerance=None):
    """The scene ``name`` with the integrator, ``dt / dt_factor`` and the tolerance."""
    scene = load_scene(SCENES / f"{name}.toml")
    dt, end = scene.time.dt, args.end or scene.time.end
    changes = {"time.integrator": integrator, "time.dt": dt / dt_factor,
               "time.steps": round(end / dt) * dt_factor, "output.xdmf": False,
               "output.every": dt_factor}
    if tolerance is not None:
        changes["time.tolerance"] = tolerance
    return with_changes(scene, changes), dt


def track(name, scene, dt, label):
    """``{k: tracked point at t = k dt}``, the run's summary and its wall time."""
    result = run(scene, OUT / "runs" / name / label, comm)
    if result.status != "ok":
        raise SystemExit(f"{name} {label}: {result.status}")
    points = {}
    for r in result.rows:
        k = round(r["t"] / dt)
        if abs(r["t"] - k * dt) <= 1e-9 * dt:
            points[k] = np.array([r[c] for c in TRACKED[name]])
    first, last = result.rows[0]["kinetic"], result.rows[-1]["kinetic"]
    return points, result.summary, last / first if first > 0 else float("nan")


def error(points, reference):
    """The largest distance at the common output times over the largest reference value."""
    scale = max(np.linalg.norm(p - reference[0]) for p in reference.values())
    return max(np.linalg.norm(points[k] - reference[k]) for k in points) / scale


def study(name):
    """The rows of one scene: every fixed step and tolerance, both integrators."""
    factor = args.reference_factor or REFERENCE_FACTOR.get(name, 32)
    ref_scene, dt = scene_of(name, "bdf2", factor)
    reference, _, _ = track(name, ref_scene, dt, "reference")
    rows = []
    for integrator in ("implicit-euler", "bdf2"):
        runs = [(f"dt/{f}", scene_of(name, integrator, f)[0]) for f in args.factors]
        runs += [(f"tol {tol:g}", scene_of(name, integrator, 1, tol)[0])
                 for tol in args.tolerances]
        for label, scene in runs:
            folder = f"{integrator}-" + label.replace("dt/", "dt-").replace("tol ", "tol-")
            points, summary, kept = track(name, scene, dt, folder)
            rows.append({"scene": name, "reference": f"dt/{factor}",
                         "integrator": integrator, "run": label,
                         "steps": summary["steps"], "rejected": summary["rejected_steps"],
                         "newton": summary["newton_its"]["total"],
                         "error": error(points, reference),
                         "wall_s": summary["wall_s"]["total"], "kinetic_kept": kept})
    return rows


rows = [row for name in args.scenes for row in study(name)]

if comm.rank == 0:
    write_csv(rows, OUT / "adaptive.csv")
    publish("adaptive", [
        f"errors against BDF2 at the reference step; {comm.size} rank(s)", "",
        markdown_table(rows, [
            ("scene", "scene", str), ("reference", "reference", str),
            ("integrator", "integrator", str), ("run", "steps by", str),
            ("steps", "steps", str), ("rejected", "rejected", str),
            ("newton", "Newton its", str), ("error", "error", "{:.2e}".format),
            ("wall_s", "wall (s)", "{:.2f}".format),
            ("kinetic_kept", "kinetic kept", lambda v: "-" if np.isnan(v) else f"{v:.3f}"),
        ])], not args.no_docs)
    impacts = [r for r in rows if r["scene"] == "collision" and r["run"] in ("dt/1", "dt/2")]
    if impacts:
        publish("impact-energy", [markdown_table(impacts, [
            ("integrator", "integrator", str), ("run", "step", str),
            ("kinetic_kept", "kinetic energy kept", "{:.3f}".format),
            ("error", "error of the centres", "{:.2e}".format)])], not args.no_docs)
    fig, axes = subplots(1, len(args.scenes), figsize=(4.2 * len(args.scenes), 4), squeeze=False)
    for ax, name in zip(axes[0], args.scenes, strict=True):
        for k, integrator in enumerate(("implicit-euler", "bdf2")):
            for kind, style in (("dt/", "s--"), ("tol", "o-")):
                pts = [r for r in rows if r["scene"] == name and r["integrator"] == integrator
                       and r["run"].startswith(kind)]
                label = f"{integrator}, {'fixed' if kind == 'dt/' else kind}"
                ax.loglog([r["wall_s"] for r in pts], [r["error"] for r in pts], style,
                          color=f"C{k}", label=label)
        finish_axes(ax, "wall time (s)", "relative error", name)
    save_figure(fig, OUT / "adaptive.png")
    print(f"\nwritten to {OUT / 'adaptive.csv'} and {OUT / 'adaptive.png'}")
