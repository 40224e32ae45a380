"""Command line: ``python -m solver run SCENE.toml --out DIR [--steps N] [PETSc options...]``.

Runs the same under ``mpirun -n K``. Bad input gives exit code 2 and one line
``error: <message>`` printed by rank 0 (every rank reaches the same decision, so none hangs);
a run whose step solve fails gives exit code 1 after writing its outputs.

PETSc options after the known arguments are passed through: options starting with
``snes_``, ``ksp_``, ``pc_``, ``mat_``, ``mg_`` or the prefix ``elasto_`` go to the step solver
(with its prefix), any other (``-log_view``, ...) to PETSc's global options database.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mpi4py import MPI
from petsc4py import PETSc

from solver.nonlinear import DEFAULT_PREFIX, parse_petsc_args

SOLVER_OPTION_STARTS = ("snes_", "ksp_", "pc_", "mat_", "mg_", DEFAULT_PREFIX)
"""Option names with these starts are given to the step solver."""

EXIT_OK, EXIT_FAILED_RUN, EXIT_BAD_INPUT = 0, 1, 2


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m solver",
        description="Implicit-Euler hyperelastic FEM on FEniCSx (PETSc SNES, energy line search).",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser(
        "run",
        help="run a scene file",
        description="Run SCENE and write summary.json, steps.csv and displacement.xdmf to DIR. "
        f"Unknown -options are PETSc options (solver prefix -{DEFAULT_PREFIX}).",
    )
    r.add_argument("scene", help="the scene TOML file")
    r.add_argument("--out", required=True, help="output folder (created)")
    r.add_argument("--steps", type=int, default=None, help="override the number of steps")
    r.add_argument("--preset", default=None, metavar="NAME",
                   help="solver preset, over the scene's [solver] preset "
                   "(newton-lu, newton-cg-gamg, newton-cg-jacobi, newton-gmres-sor, lbfgs, ncg)")
    r.add_argument("--log", action="store_true", help="print one line per step")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    r.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a checkpoint to DIR/checkpoint every N steps")
    r.add_argument("--restart", default=None, metavar="PREVIOUS",
                   help="continue from the checkpoint in the output folder PREVIOUS")
    return p


def split_petsc_options(args: Sequence[str]) -> tuple[dict[str, str], dict[str, str]]:
    """Split PETSc command-line options into (step-solver options, global options)."""
    solver_opts, global_opts = {}, {}
    for key, value in parse_petsc_args(list(args)).items():
        if key.startswith(SOLVER_OPTION_STARTS):
            solver_opts[key.removeprefix(DEFAULT_PREFIX)] = value
        else:
            global_opts[key] = value
    return solver_opts, global_opts


def _error(comm: MPI.Comm, message: str) -> int:
    if comm.rank == 0:
        print(f"error: {message}", file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


def _run(ns: argparse.Namespace, extra: list[str], comm: MPI.Comm) -> int:
    from solver.meshes import MeshError
    from solver.output import OutputError, format_summary
    from solver.scene import SceneError, load_scene, with_overrides
    from solver.simulation import RestartError, run

    try:
        solver_opts, global_opts = split_petsc_options(extra)
        scene = with_overrides(load_scene(ns.scene), ns.steps, ns.preset)
    except (SceneError, ValueError) as err:
        return _error(comm, str(err))
    opts = PETSc.Options()
    for key, value in global_opts.items():
        opts.setValue(key, value)
    try:
        result = run(scene, ns.out, comm, petsc_options=solver_opts, log=ns.log,
                     checkpoint_every=ns.checkpoint_every, restart=ns.restart)
    except (SceneError, MeshError, OutputError, RestartError, ValueError) as err:
        return _error(comm, str(err))
    if comm.rank == 0 and not ns.quiet:
        print(format_summary(result.summary), flush=True)
        print(f"output      {ns.out}/summary.json, steps.csv, displacement.xdmf", flush=True)
    return EXIT_OK if result.status == "ok" else EXIT_FAILED_RUN


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m solver``; returns the exit code."""
    comm = MPI.COMM_WORLD
    args = list(sys.argv[1:] if argv is None else argv)
    ns, extra = _parser().parse_known_args(args)
    try:
        if ns.command == "run":
            return _run(ns, extra, comm)
    except Exception:
        # An unexpected error on one rank would leave the others waiting in a collective
        # call: show it and abort the whole job.
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            comm.Abort(EXIT_FAILED_RUN)
        return EXIT_FAILED_RUN
    return EXIT_BAD_INPUT
