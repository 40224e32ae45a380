r"""Time convergence: observed orders of implicit Euler, BDF2 and explicit Euler in dt.

Run with ``mpirun -n 2 python studies/time_convergence.py --out out/time``
(``make time-convergence``). The scene is smooth in time: a free beam (1 x 0.1 x 0.1 m, St.
Venant-Kirchhoff, E = 0.1 MPa, nu = 0.3, rho = 1000, lumped mass so that the explicit
integrator solves the same semi-discrete problem) set spinning at 2 rad/s about its centre; it
stretches under the centrifugal load (nonlinear, large rotation). A clamped beam suddenly
loaded by gravity is not a good test: the load excites the mesh's stiff modes, which the
implicit schemes damp at every studied step, and the error then does not show the order.
The error of a run with step ``dt`` is the distance of the corner ``(1, 0.1, 0.1)``
displacement at ``t = --end`` from the reference: BDF2 with a step ``--reference-factor`` times
smaller than the smallest one studied. The observed order between successive steps should be
1 (implicit and explicit Euler) and 2 (BDF2). Explicit Euler is only run at steps below its
stability limit (``--explicit-dt``).
Prints a table, writes ``time_convergence.csv`` and ``time_convergence.png``.
"""

import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.simulation import run

from study_tools import (
    beam,
    finish_axes,
    markdown_table,
    observed_orders,
    publish,
    save_figure,
    subplots,
    write_csv,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/time", help="output folder")
parser.add_argument("--resolution", type=float, default=0.1, help="mesh size (m)")
parser.add_argument("--end", type=float, default=0.5, help="final time (s)")
parser.add_argument("--dt", type=float, nargs="+", default=[1 / 32, 1 / 64, 1 / 128, 1 / 256],
                    help="implicit steps (s)")
parser.add_argument("--explicit-dt", type=float, nargs="+",
                    default=[1e-4, 5e-5, 2.5e-5], help="explicit-Euler steps (s)")
parser.add_argument("--reference-factor", type=int, default=16)
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD


def tip(integrator, dt):
    steps = round(args.end / dt)
    scene = beam(
        {"mesh.resolution": args.resolution},
        material={"model": "stvk", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
                  "density": 1000.0},
        discretization={"degree": 1, "mass": "lumped"},
        time={"integrator": integrator, "dt": args.end / steps, "steps": steps,
              "max_cutbacks": 0},
        gravity=None, dirichlet=None,
        initial={"angular_velocity": [0.0, 0.0, 2.0], "center": [0.5, 0.05, 0.05]},
        output={"xdmf": False, "probes": {"corner": [1.0, 0.1, 0.1]}})
    result = run(scene, OUT / "runs" / f"{integrator}-{steps}", comm)
    if result.status != "ok":
        raise SystemExit(f"{integrator} dt = {dt}: {result.status}")
    return np.array(result.summary["probes"]["corner"]), result.summary["wall_s"]["total"]


dt_ref = min(args.dt) / args.reference_factor
reference, _ = tip("bdf2", dt_ref)
rows = []
for integrator, steps in (("implicit-euler", args.dt), ("bdf2", args.dt),
                          ("explicit-euler", args.explicit_dt)):
    errors, walls = [], []
    for dt in steps:
        u, wall = tip(integrator, dt)
        errors.append(float(np.linalg.norm(u - reference)))
        walls.append(wall)
    orders = observed_orders(steps, errors)
    for i, dt in enumerate(steps):
        rows.append({"integrator": integrator, "dt": dt, "steps": round(args.end / dt),
                     "error": errors[i], "relative_error": errors[i] / np.linalg.norm(reference),
                     "order": orders[i - 1] if i else float("nan"), "wall_s": walls[i]})

if comm.rank == 0:
    write_csv(rows, OUT / "time_convergence.csv")
    publish("time", [
        f"reference: BDF2, dt = {dt_ref:.4g} s; corner displacement at t = {args.end} s: "
        f"{np.array2string(reference, precision=6)} m ({comm.size} rank(s))", "",
        markdown_table(rows, [
        ("integrator", "integrator", str), ("dt", "dt (s)", "{:.4g}".format),
        ("steps", "steps", str), ("error", "corner error (m)", "{:.3e}".format),
        ("relative_error", "relative", "{:.2e}".format),
        ("order", "order", lambda v: "-" if np.isnan(v) else f"{v:.2f}"),
        ("wall_s", "wall (s)", "{:.2f}".format),
    ])], not args.no_docs)

    fig, ax = subplots(figsize=(6, 4.2))
    for k, name in enumerate(("implicit-euler", "bdf2", "explicit-euler")):
        pts = [r for r in rows if r["integrator"] == name]
        dts, errs = np.array([r["dt"] for r in pts]), np.array([r["error"] for r in pts])
        ax.loglog(dts, errs, "o-", color=f"C{k}", label=name)
        rate = 2 if name == "bdf2" else 1
        ax.loglog(dts, errs[-1] * (dts / dts[-1]) ** rate, ":", color="gray", lw=0.8)
    finish_axes(ax, "dt (s)", f"corner error at t = {args.end} s (m)",
                "time convergence (dotted: slopes 1 and 2)")
    save_figure(fig, OUT / "time_convergence.png")
    print(f"\nwritten to {OUT / 'time_convergence.csv'} and {OUT / 'time_convergence.png'}")
