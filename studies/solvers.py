r"""The solver families on the same time steps: which preset for which scene.

Run with ``mpirun -n 2 python studies/solvers.py --out out/solvers`` (``make solvers``).
Every preset of ``[solver] preset`` (see ``solver.nonlinear.presets.PRESETS``) solves the same
implicit-Euler minimisation ``g(u) = 1/(2h^2) ||u - y||_M^2 + Pi(u)`` on the same steps:

* ``cantilever``: the demo beam (1 x 0.1 x 0.1 m, neo-Hookean, E = 0.5 MPa, nu = 0.35,
  rho = 1000, clamped, falling under gravity), mesh size ``--resolution``;
* ``near-incompressible``: the same with nu = 0.49 (the stress suite's hard case);
* ``stiff``: the same with E = 50 MPa (100 times stiffer);
* ``fine mesh``: the cantilever on a mesh of half the size (about 6 times the dofs);

each at a small step (1/60 s) and a large one (0.2 s), with no cutbacks (``max_cutbacks = 0``),
so that a preset either solves every step or fails with its SNES reason. For each run the table
gives the nonlinear iterations per step, the linear iterations per nonlinear iteration, the
Hessian (Jacobian) assemblies, objective and gradient evaluations, the wall time per step
(in the step solves, a failed attempt counted as a step),
and the largest nodal difference of the final displacement from ``newton-lu``'s, relative to
its largest value. The script prints a Markdown table, writes ``solvers.csv`` and plots the
wall time per step to ``solvers.png``.
"""

import argparse
import math
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.nonlinear.presets import PRESETS
from solver.simulation import run

from study_tools import (
    beam,
    markdown_table,
    nodal_values,
    replace_doc_block,
    save_figure,
    subplots,
    write_csv,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/solvers", help="output folder")
parser.add_argument("--resolution", type=float, default=0.05, help="mesh size (m)")
parser.add_argument("--dt", type=float, nargs=2, default=[1 / 60, 0.2],
                    metavar=("SMALL", "LARGE"), help="the two time steps (s)")
parser.add_argument("--steps", type=int, nargs=2, default=[10, 5], metavar=("SMALL", "LARGE"),
                    help="steps at each time step")
parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
parser.add_argument("--cases", nargs="+", default=None,
                    help="a subset of: cantilever, near-incompressible, stiff, fine-mesh")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
H = args.resolution

CASES = {
    "cantilever": {},
    "near-incompressible": {"poisson_ratio": 0.49},
    "stiff": {"youngs_modulus": 5e7},
    "fine-mesh": {"resolution": H / 2},
}
cases = args.cases or list(CASES)
unknown = set(cases) - set(CASES)
if unknown:
    parser.error(f"unknown case(s) {sorted(unknown)}; choose from {list(CASES)}")


def scene(case, dt, steps, preset):
    change = CASES[case]
    material = {"model": "neo-hookean", "youngs_modulus": 5e5, "poisson_ratio": 0.35,
                "density": 1000.0}
    material.update({k: v for k, v in change.items() if k != "resolution"})
    return beam({"mesh.resolution": change.get("resolution", H)}, material=material,
                time={"integrator": "implicit-euler", "dt": dt, "steps": steps,
                      "max_cutbacks": 0},
                solver={"preset": preset}, output={"xdmf": False})


def failure(summary):
    bad = [name for name in summary["solver"]["reasons"] if name.startswith("DIVERGED")]
    return "ok" if not bad else ", ".join(bad)


rows = []
for case in cases:
    for dt, steps in zip(args.dt, args.steps, strict=True):
        reference = None
        for preset in ["newton-lu", *[p for p in args.presets if p != "newton-lu"]]:
            name = f"{case}-dt{dt:.4g}-{preset}"
            result = run(scene(case, dt, steps, preset), OUT / "runs" / name, comm)
            s = result.summary
            u = nodal_values(result.displacement)
            if preset == "newton-lu":
                reference = u if result.status == "ok" else None
            done = s["steps"]
            nonlinear = s["newton_its"]["total"]
            ev = s["solver"]["evaluations"]
            diff = (float(np.abs(u - reference).max() / np.abs(reference).max())
                    if result.status == "ok" and reference is not None else math.nan)
            if preset not in args.presets:
                continue
            rows.append({
                "case": case, "dofs": s["dofs"], "dt": dt, "preset": preset,
                "result": failure(s), "steps": f"{done}/{steps}",
                "nonlinear_per_step": nonlinear / max(done, 1),
                "linear_per_nonlinear": s["ksp_its"]["total"] / max(nonlinear, 1),
                "hessians": ev["hessian"], "objectives": ev["objective"],
                "gradients": ev["gradient"],
                # time in the step solves, the failed attempt included
                "wall_per_step_s": (s["wall_s"]["assemble"] + s["wall_s"]["solve"])
                / (done + (result.status != "ok")),
                "diff_vs_lu": diff,
            })
            if comm.rank == 0:
                r = rows[-1]
                print(f"{case:20s} dt={dt:<7.4g} {preset:17s} {r['result']:24s} "
                      f"{r['wall_per_step_s']:.3f} s/step", flush=True)

if comm.rank == 0:
    write_csv(rows, OUT / "solvers.csv")
    table = markdown_table(rows, [
        ("case", "case", str), ("dofs", "dofs", str), ("dt", "dt (s)", "{:.3g}".format),
        ("preset", "preset", str), ("result", "result", str), ("steps", "steps", str),
        ("nonlinear_per_step", "nonlinear its/step", "{:.1f}".format),
        ("linear_per_nonlinear", "linear its/nonlinear it", "{:.1f}".format),
        ("hessians", "Hessians", str), ("objectives", "g evals", str),
        ("gradients", "F evals", str),
        ("wall_per_step_s", "wall/step (s)", "{:.3f}".format),
        ("diff_vs_lu", "diff vs newton-lu", lambda d: "-" if math.isnan(d) else f"{d:.1e}"),
    ])
    text = (f"{comm.size} rank(s), P1, mesh size {H} m (fine mesh {H / 2} m), "
            f"`make solvers`:\n\n{table}\n")
    print("\n" + text)
    if not args.no_docs:
        replace_doc_block("solvers", text)

    fig, axes = subplots(1, len(cases), figsize=(3.2 * len(cases), 3.6), sharey=True,
                             squeeze=False)
    width = 0.8 / len(args.dt)
    for ax, case in zip(axes[0], cases, strict=True):
        for k, dt in enumerate(args.dt):
            pts = [r for r in rows if r["case"] == case and r["dt"] == dt]
            x = np.arange(len(pts)) + (k - (len(args.dt) - 1) / 2) * width
            bars = ax.bar(x, [r["wall_per_step_s"] for r in pts], width,
                          label=f"dt = {dt:.3g} s", color=f"C{k}")
            for bar, r in zip(bars, pts, strict=True):
                if r["result"] != "ok":
                    bar.set_hatch("//")
                    bar.set_alpha(0.45)
        ax.set_xticks(np.arange(len(args.presets)), args.presets, rotation=60, ha="right",
                      fontsize=8)
        ax.set_yscale("log")
        ax.set_ylim(bottom=0.5 * min(r["wall_per_step_s"] for r in rows))
        ax.set_title(case, fontsize=9)
        ax.grid(True, axis="y", which="both", alpha=0.3)
    axes[0][0].set_ylabel("wall time per step (s); hatched: failed")
    axes[0][0].legend(fontsize=8)
    save_figure(fig, OUT / "solvers.png")
    print(f"\nwritten to {OUT / 'solvers.csv'} and {OUT / 'solvers.png'}")
