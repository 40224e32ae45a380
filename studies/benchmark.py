r"""Benchmark: where the time of an implicit-Euler step goes, on the demo cantilever.

Run with ``mpirun -n 2 python studies/benchmark.py --resolution 0.025 --out out/bench``
(``make bench``). It runs the demo cantilever's scene (``demos/scenes/cantilever.toml``,
neo-Hookean, dt = 1/60 s) on a mesh of size ``--resolution`` for ``--steps`` steps with the
solver ``--preset`` (default ``auto``: see ``solver.nonlinear.presets.auto_plan``) and prints, and
writes to ``benchmark.json``:

* cells, dofs, ranks, the preset used;
* wall time per phase, the slowest rank's: mesh, compile (forms, mass matrix, solver
  set-up), objective (evaluations of g), residual and Jacobian assembly, linear solve
  (PETSc's ``KSPSolve`` event; preconditioner set-up, e.g. the factorisation, shown apart),
  output, and "other": vector work and Python in and around the SNES;
* Newton iterations per step, linear iterations per Newton iteration, time per step and per
  Newton iteration, the share of the step spent outside PETSc assembly and solves;
* the peak resident memory of every rank;
* how often PETSc ran ``SNESSolve``, ``KSPSolve``, ``PCSetUp`` and the symbolic and numeric LU
  factorisations (what is reused between Newton iterations shows there);
* the floor of a Newton iteration on the same matrix and ranks: one Jacobian and one residual
  assembly plus one preconditioner application (or the Krylov count's matrix-vector
  products), and how many floors a Newton iteration takes.

Extra arguments are PETSc options for the step solver (``-ksp_type cg -pc_type hypre``).
"""

import argparse
import json
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

from solver import fem
from solver.cli import split_petsc_options
from solver.simulation import run

from study_tools import beam, benchmark_record, newton_floor

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/bench", help="output folder")
parser.add_argument("--resolution", type=float, default=0.025, help="mesh size (m)")
parser.add_argument("--steps", type=int, default=10, help="time steps")
parser.add_argument("--degree", type=int, default=1, choices=[1, 2])
parser.add_argument("--preset", default="auto", help="solver preset")
parser.add_argument("--xdmf", action="store_true", help="also write the XDMF time series")
args, extra = parser.parse_known_args()
comm = MPI.COMM_WORLD

scene = beam({"time.steps": args.steps, "solver.preset": args.preset,
              "mesh.resolution": args.resolution, "discretization.degree": args.degree,
              "output.xdmf": args.xdmf})
solver_options, _ = split_petsc_options(extra)
result = run(scene, args.out, comm, petsc_options=solver_options)
record = benchmark_record(result.summary, result.rows, comm)
# how often PETSc did the expensive things (rank 0's counts): what is reused shows here
record["petsc_event_counts"] = {
    name: int(PETSc.Log.Event(name).getPerfInfo()["count"])
    for name in ("SNESSolve", "KSPSolve", "PCSetUp", "MatLUFactorSym", "MatLUFactorNum")}

# the floor: one Jacobian and residual assembly plus one preconditioner application (or the
# Krylov count's matrix-vector products) on the same matrix and ranks
floor_model = fem.build(scene, comm, implicit=True, petsc_options=solver_options)
record["floor_s"] = newton_floor(floor_model, scene.time.dt, record["ksp_per_newton"])
record["newton_over_floor"] = record["time_per_newton_s"] / record["floor_s"]["floor"]

if comm.rank == 0:
    out = Path(args.out) / "benchmark.json"
    out.write_text(json.dumps(record, indent=2) + "\n")
    w = record["wall_s"]
    print(f"cantilever P{record['degree']}: {record['cells']} cells, {record['dofs']} dofs, "
          f"{record['ranks']} rank(s), preset {record['resolved_preset']}, "
          f"{record['steps']} steps, status {record['status']}")
    print(f"newton its/step: median {record['newton_median']:g}, "
          f"max {max(record['newton_per_step'])}; "
          f"linear its per newton it: {record['ksp_per_newton']:.1f}")
    print(f"time per step {record['time_per_step_s']:.4f} s, per newton it "
          f"{record['time_per_newton_s']:.4f} s, outside PETSc assembly and solves "
          f"{100 * record['outside_petsc']:.1f}%")
    print("phase          seconds")
    for key in ("mesh", "compile", "objective", "residual", "jacobian", "linear_solve",
                "pc_setup", "other", "output", "total"):
        note = "  (part of linear_solve)" if key == "pc_setup" else ""
        print(f"  {key:12s} {w[key]:9.4f}{note}")
    f = record["floor_s"]
    print(f"floor of a Newton iteration {f['floor']:.4f} s (Jacobian {f['jacobian']:.4f}, "
          f"residual {f['residual']:.4f}, matvec {f['matvec']:.5f}, pc set-up "
          f"{f['pc_setup']:.4f}, pc apply {f['pc_apply']:.5f}): a Newton iteration takes "
          f"{record['newton_over_floor']:.2f} times the floor")
    print("PETSc event counts: " + ", ".join(
        f"{k} {v}" for k, v in record["petsc_event_counts"].items()))
    print("peak memory per rank (MiB): "
          + ", ".join(f"{m:.0f}" for m in record["peak_memory_mb"]))
    print(f"written to {out}")
