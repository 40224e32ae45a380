r"""Mass-spring against FEM on the cantilever: tip error against wall time.

Run with ``mpirun -n 2 python studies/mass_spring_vs_fem.py --out out/compare``
(``make compare``). The scene is the demo cantilever (``demos/scenes/cantilever.toml``: neo-Hookean,
E = 0.5 MPa, nu = 0.35, clamped, falling under gravity, 30 implicit-Euler steps of 1/60 s),
run as

* mass-spring (Van Gelder springs on the mesh edges, lumped P1 masses),
* FEM P1 with the lumped mass (the same masses), and FEM P2 (consistent mass),

at several mesh sizes. The error is the largest deviation of the tip history ``u_z(t)`` from
FEM P2 on a mesh twice as fine as the finest, relative to its largest value; the cost is the
wall time per simulated second. The script prints a Markdown
table, writes ``compare.csv`` and plots error against time to ``mass_spring_vs_fem.png``.
"""

import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import with_changes
from solver.simulation import run

from study_tools import beam, finish_axes, markdown_table, publish, save_figure, subplots, write_csv

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/compare", help="output folder")
parser.add_argument("--sizes", type=float, nargs="+", default=[0.1, 0.05],
                    help="mesh sizes (m)")
parser.add_argument("--reference-size", type=float, default=None,
                    help="mesh size of the P2 reference (default: the smallest size / 2)")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
base = beam()


def variant(method, degree, mass, size):
    return with_changes(base, {"discretization.method": method, "discretization.degree": degree,
                               "discretization.mass": mass, "mesh.resolution": size,
                               "output.xdmf": False})


def tip(scene, name):
    result = run(scene, OUT / "runs" / name, comm)
    assert result.status == "ok", f"{name}: {result.status}"
    return result.summary, np.array([r["tip_uz"] for r in result.rows])


reference_size = args.reference_size or min(args.sizes) / 2
reference, ref_history = tip(variant("fem", 2, "consistent", reference_size), "reference")
ref_tip = reference["probes"]["tip"][2]
rows = []
for size in args.sizes:
    for label, method, degree, mass in (("mass-spring", "mass-spring", 1, "lumped"),
                                        ("FEM P1 lumped", "fem", 1, "lumped"),
                                        ("FEM P2", "fem", 2, "consistent")):
        s, history = tip(variant(method, degree, mass, size), f"{method}-p{degree}-{size}")
        rows.append({
            "model": label, "h": size, "dofs": s["dofs"], "tip_uz": s["probes"]["tip"][2],
            "rel_error": float(np.abs(history - ref_history).max() / np.abs(ref_history).max()),
            "wall_s": s["wall_s"]["total"], "wall_per_sim_s": s["wall_s"]["total"] / s["t"],
        })

if comm.rank == 0:
    write_csv(rows, OUT / "compare.csv")
    publish("compare", [
        f"reference: FEM P2, h = {reference_size}, {reference['dofs']} dofs, "
        f"tip u_z(0.5 s) = {ref_tip:.6f} m ({comm.size} rank(s))", "", markdown_table(rows, [
        ("model", "model", str), ("h", "h (m)", "{:g}".format), ("dofs", "dofs", str),
        ("tip_uz", "tip u_z (m)", "{:.5f}".format),
        ("rel_error", "error", lambda e: f"{100 * e:.2f}%"),
        ("wall_s", "wall (s)", "{:.2f}".format),
        ("wall_per_sim_s", "wall per simulated s", "{:.2f}".format),
    ])], not args.no_docs)

    fig, ax = subplots(figsize=(6, 4))
    for label in dict.fromkeys(r["model"] for r in rows):
        pts = [r for r in rows if r["model"] == label]
        ax.loglog([r["wall_per_sim_s"] for r in pts], [r["rel_error"] for r in pts], "o-",
                  label=label)
        for r in pts:
            ax.annotate(f"h={r['h']:g}", (r["wall_per_sim_s"], r["rel_error"]), fontsize=7)
    finish_axes(ax, "wall time per simulated second (s)", "largest relative tip error over 0.5 s",
                "cantilever: mass-spring vs FEM")
    save_figure(fig, OUT / "mass_spring_vs_fem.png")
    print(f"\nwritten to {OUT / 'compare.csv'} and {OUT / 'mass_spring_vs_fem.png'}")
