r"""Speed against error on the cantilever: which discretisation reaches 1% and 5% cheapest.

Run with ``mpirun -n 2 python studies/speed_vs_error.py --out out/speed``
(``make speed-vs-error``). The scene is the demo cantilever (``demos/scenes/cantilever.toml``:
neo-Hookean, E = 0.5 MPa, nu = 0.35, clamped, falling under gravity for ``--end`` seconds),
run as FEM P1 (consistent mass), FEM P2 and the mass-spring model over the mesh sizes
``--sizes``, the time steps ``--dt`` and the integrators ``--integrators`` (implicit Euler,
BDF2). The reference is FEM P2 on a mesh of size ``--reference-size`` with BDF2 at
``--reference-dt`` (second order in time: its time error is far below the studied ones). The
error of a run is the largest deviation of its tip history ``u_z(t)`` from the reference at
the run's own step times, relative to the largest reference value; the cost is the run's wall
time. A configuration is on the Pareto front when no other is both faster and more accurate.
Prints the table with the cheapest configuration reaching 1% and 5% error, writes
``speed_vs_error.csv`` and plots ``speed_vs_error.png``.
"""

import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import with_changes
from solver.simulation import run

from study_tools import (
    beam,
    finish_axes,
    markdown_table,
    pareto_front,
    publish,
    save_figure,
    subplots,
    write_csv,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/speed", help="output folder")
parser.add_argument("--sizes", type=float, nargs="+", default=[0.1, 0.05], help="mesh sizes")
parser.add_argument("--dt", type=float, nargs="+", default=[1 / 30, 1 / 60, 1 / 120, 1 / 240],
                    help="time steps (s)")
parser.add_argument("--integrators", nargs="+", default=["implicit-euler", "bdf2"],
                    choices=["implicit-euler", "bdf2"])
parser.add_argument("--end", type=float, default=0.5, help="simulated time (s)")
parser.add_argument("--reference-size", type=float, default=0.025)
parser.add_argument("--reference-dt", type=float, default=1 / 480)
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
base = beam()
MODELS = {"FEM P1": ("fem", 1), "FEM P2": ("fem", 2), "mass-spring": ("mass-spring", 1)}


def simulate(model, size, dt, integrator="implicit-euler"):
    method, degree = MODELS[model]
    steps = round(args.end / dt)
    scene = with_changes(base, {
        "mesh.resolution": size, "discretization.method": method,
        "discretization.degree": degree,
        "discretization.mass": "lumped" if method == "mass-spring" else "consistent",
        "time.integrator": integrator, "time.dt": args.end / steps, "time.steps": steps,
        "output.xdmf": False})
    name = f"{model.replace(' ', '-')}-h{size:g}-n{steps}-{integrator}"
    result = run(scene, OUT / "runs" / name, comm)
    assert result.status == "ok", f"{name}: {result.status}"
    t = np.array([r["t"] for r in result.rows])
    return result.summary, t, np.array([r["tip_uz"] for r in result.rows])


_, t_ref, w_ref = simulate("FEM P2", args.reference_size, args.reference_dt, "bdf2")
scale = np.abs(w_ref).max()
rows = []
for model in MODELS:
    for integrator in args.integrators:
        for size in args.sizes:
            for dt in args.dt:
                s, t, w = simulate(model, size, dt, integrator)
                error = np.abs(w - np.interp(t, t_ref, w_ref)).max() / scale
                rows.append({"model": model, "integrator": integrator, "h": size, "dt": dt,
                             "dofs": s["dofs"], "newton_mean": s["newton_its"]["mean"],
                             "error": float(error), "wall_s": s["wall_s"]["total"]})
front = pareto_front(rows, cost="wall_s", error="error")
for i, r in enumerate(rows):
    r["pareto"] = i in front

if comm.rank == 0:
    write_csv(rows, OUT / "speed_vs_error.csv")
    lines = [f"reference: FEM P2, h = {args.reference_size}, BDF2 dt = "
             f"{args.reference_dt:.4g} s, max |tip u_z| = {scale:.5f} m ({comm.size} rank(s))",
             "", markdown_table([r for r in rows if r["pareto"]], [
        ("model", "model", str), ("integrator", "integrator", str),
        ("h", "h (m)", "{:g}".format), ("dt", "dt (s)", "{:.4g}".format),
        ("dofs", "dofs", str), ("newton_mean", "Newton its/step", "{:.1f}".format),
        ("error", "error", lambda e: f"{100 * e:.2f}%"), ("wall_s", "wall (s)", "{:.2f}".format),
    ]), ""]
    for target in (0.01, 0.05):
        ok = [r for r in rows if r["error"] <= target]
        if ok:
            best = min(ok, key=lambda r: r["wall_s"])
            lines.append(f"cheapest below {100 * target:.0f}%: {best['model']}, "
                         f"{best['integrator']}, h = {best['h']:g}, dt = {best['dt']:.4g} s "
                         f"({100 * best['error']:.2f}%, {best['wall_s']:.2f} s)  ")
        else:
            lines.append(f"cheapest below {100 * target:.0f}%: none of the configurations  ")
    publish("speed", lines, not args.no_docs)

    fig, ax = subplots(figsize=(6.5, 4.5))
    for k, model in enumerate(MODELS):
        for integrator, marker in (("implicit-euler", "o"), ("bdf2", "^")):
            pts = [r for r in rows if r["model"] == model and r["integrator"] == integrator]
            if pts:
                ax.loglog([r["wall_s"] for r in pts], [r["error"] for r in pts], marker,
                          color=f"C{k}", label=f"{model}, {integrator}")
    for r in (rows[i] for i in front):
        ax.annotate(f"{r['model']} {r['integrator']} h={r['h']:g} 1/{round(1 / r['dt'])}",
                    (r["wall_s"], r["error"]), fontsize=5)
    pf = sorted((rows[i] for i in front), key=lambda r: r["wall_s"])
    ax.loglog([r["wall_s"] for r in pf], [r["error"] for r in pf], "k--", lw=0.8,
              label="Pareto front")
    for target in (0.01, 0.05):
        ax.axhline(target, color="gray", ls=":", lw=0.8)
    finish_axes(ax, "wall time (s)", f"largest relative tip error over {args.end} s",
                "cantilever: speed against error")
    save_figure(fig, OUT / "speed_vs_error.png")
    print(f"\nwritten to {OUT / 'speed_vs_error.csv'} and {OUT / 'speed_vs_error.png'}")
