"""Command line: ``python -m solver {run,validate,info,plot,render,status}``.

* ``run SCENE.toml --out DIR [--steps N] [--preset NAME] [PETSc options...]``: run a scene;
* ``validate SCENE.toml``: check a scene and its mesh groups and probes without running,
  reporting every problem at once;
* ``info``: versions of dolfinx, PETSc, MPI, and the PETSc external packages available;
* ``plot DIR``: energy and probe histories of ``DIR/steps.csv`` to ``DIR/steps.png``.
* ``render DIR``: PNG pictures of the fields, drawn by ParaView (:mod:`solver.io.render`).
* ``status DIR``: how the run in ``DIR`` ended (finished, running, killed after step N, ...).

Runs the same under ``mpirun -n K``. Bad input gives exit code 2 and one line
``error: <message>`` printed by rank 0 (every rank reaches the same decision, so none hangs);
a run whose step solve fails gives exit code 1 after writing its outputs.

PETSc options after the known arguments are passed through: options starting with
``snes_``, ``ksp_``, ``pc_``, ``mat_``, ``mg_`` or the prefix ``elasto_`` go to the step solver
(with its prefix), any other (``-log_view``, ...) to PETSc's global options database.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

from solver import interrupt
from solver.nonlinear.presets import DEFAULT_PREFIX, PRESET_NAMES, parse_petsc_args
from solver.trust.policy import CHECKED, VOUCHED, Trust

__all__ = ["EXTERNAL_PACKAGES", "SOLVER_OPTION_STARTS", "main", "split_petsc_options"]

SOLVER_OPTION_STARTS = ("snes_", "ksp_", "pc_", "mat_", "mg_", DEFAULT_PREFIX)
"""Option names with these starts are given to the step solver."""

EXIT_OK, EXIT_FAILED_RUN, EXIT_BAD_INPUT = 0, 1, 2


_SET_HELP = ("change a scene key, by its dotted name, e.g. --set time.dt=0.005 --set "
             "material.youngs_modulus=2e6 (VALUE is a TOML value; repeatable)")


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
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help=_SET_HELP)
    r.add_argument("--steps", type=int, default=None, help="override the number of steps")
    r.add_argument("--preset", default=None, metavar="NAME",
                   help="solver preset, over the scene's [solver] preset "
                   f"({', '.join(PRESET_NAMES)})")
    r.add_argument("--log", action="store_true", help="print one line per step")
    r.add_argument("--quiet", action="store_true", help="print nothing but errors")
    r.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                   help="write a checkpoint to DIR/checkpoint every N steps")
    r.add_argument("--restart", default=None, metavar="PREVIOUS",
                   help="continue from the checkpoint in the output folder PREVIOUS")
    r.add_argument("--max-cells", type=int, default=None, metavar="N",
                   help="refuse meshes of more cells, estimated before meshing (default 4e6)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace the files of an earlier run in DIR (refused otherwise)")
    r.add_argument("--trust-scene", action="store_true",
                   help="allow a .geo mesh to run commands that reach the system or other files "
                   "(refused by default: scene files may come from others)")
    r.add_argument("--progress", choices=["auto", "on", "off"], default="auto",
                   help="progress bar on rank 0 (auto: when stdout is a terminal and neither "
                   "--quiet nor --log is given)")
    v = sub.add_parser("validate", help="check a scene file and its mesh without running",
                       description="Check SCENE (keys, values, mesh file or generator, the "
                       "groups that Dirichlet and traction conditions name, the probes) and "
                       "report every problem at once. Exit code 0: valid, 2: problems.")
    v.add_argument("scene", help="the scene TOML file")
    v.add_argument("--set", action="append", metavar="KEY=VALUE", help=_SET_HELP)
    v.add_argument("--max-cells", type=int, default=None, metavar="N",
                   help="refuse meshes of more cells (default 4e6)")
    v.add_argument("--trust-scene", action="store_true",
                   help="allow a .geo mesh to run commands that reach the system or other files")
    i = sub.add_parser("info", help="versions and PETSc external packages",
                       description="Print the versions of dolfinx, PETSc, MPI and Python and "
                       "the PETSc external packages (solvers, partitioners, I/O) available.")
    i.add_argument("--json", action="store_true", help="print JSON")
    pl = sub.add_parser("plot", help="plot the histories of a run's steps.csv",
                        description="Plot the energies and the probe displacements of "
                        "DIR/steps.csv against time to a PNG (default DIR/steps.png).")
    pl.add_argument("dir", help="an output folder of `run`")
    pl.add_argument("--output", default=None, help="the PNG file")
    _render_parser(sub)
    _status_parser(sub)
    return p


def _status_parser(sub: Any) -> None:
    """The ``status`` command's arguments."""
    st = sub.add_parser("status", help="how the run in a folder ended",
                        description="One line: finished, running, killed after step N (its "
                        "summary says running, its process is gone), or the run's status. "
                        "Exit code 0: finished, 1: otherwise, 2: no run there.")
    st.add_argument("dir", help="an output folder of `run`")


def _render_parser(sub: Any) -> None:
    """The ``render`` command's arguments."""
    rd = sub.add_parser("render", help="pictures of a run's fields, drawn by ParaView",
                        description="Draw the body of DIR/displacement.xdmf deformed, coloured "
                        "by a field, with the obstacles of DIR/obstacles.pvd, the camera fitted "
                        "to the body; PNG files (default DIR/render.png, or DIR/render_0000.png "
                        "... for several times). Needs pvpython (and xvfb-run without a display).")
    rd.add_argument("dir", help="an output folder of `run`")
    rd.add_argument("--field", default=None,
                    help="the field to colour by (default velocity, else displacement; also "
                    "cauchy_stress, von_mises, J when the run wrote them)")
    rd.add_argument("--component", default="magnitude", choices=["x", "y", "z", "magnitude"],
                    help="of a vector field (default magnitude)")
    when = rd.add_mutually_exclusive_group()
    when.add_argument("--time", type=float, action="append", metavar="T",
                      help="draw the stored time nearest T (repeatable; default the last)")
    when.add_argument("--frames", action="store_true", help="draw every stored time")
    rd.add_argument("--png", default=None, help="the picture (numbered for several times)")
    rd.add_argument("--size", type=int, nargs=2, default=[1200, 800], metavar=("W", "H"),
                    help="pixels (default 1200 800)")
    rd.add_argument("--camera", default="iso", choices=["x", "y", "z", "iso"],
                    help="look along an axis at the body (from +x, -y, +z) or from above at "
                    "an angle (default iso)")
    rd.add_argument("--zoom", type=float, default=1.0,
                    help="closer (> 1) or farther (< 1) than the fitted camera (default 1)")


def split_petsc_options(args: Sequence[str]) -> tuple[dict[str, str], dict[str, str]]:
    """Split PETSc command-line options into (step-solver options, global options)."""
    solver_opts, global_opts = {}, {}
    for key, value in parse_petsc_args(list(args)).items():
        if key.startswith(SOLVER_OPTION_STARTS):
            solver_opts[key.removeprefix(DEFAULT_PREFIX)] = value
        else:
            global_opts[key] = value
    return solver_opts, global_opts


def _error(comm: MPI.Comm, message: str, code: int = 2) -> int:
    if comm.rank == 0:
        print(f"error: {message}", file=sys.stderr, flush=True)
    return code


def _trust(ns: argparse.Namespace) -> Trust:
    """The one trust decision of a command: ``--trust-scene`` vouches, else checked."""
    return VOUCHED if ns.trust_scene else CHECKED


def _max_cells(ns: argparse.Namespace) -> int:
    from solver.mesh.distribute import MAX_CELLS

    return MAX_CELLS if ns.max_cells is None else ns.max_cells


def _run(ns: argparse.Namespace, extra: list[str], comm: MPI.Comm) -> int:
    from pathlib import Path

    from solver.io.console import format_summary, say
    from solver.io.output import OutputError
    from solver.mesh.distribute import MeshError
    from solver.scene import SceneError, parse_scene, read_toml, with_changes, with_overrides
    from solver.scene.overrides import keeping_end, parse_sets
    from solver.simulation import RestartError, RunOptions, run

    try:
        solver_opts, global_opts = split_petsc_options(extra)
        data = read_toml(ns.scene)
        sets, note = keeping_end(data, parse_sets(ns.set))
        scene = parse_scene(data, Path(ns.scene).parent, Path(ns.scene))
        scene = with_overrides(with_changes(scene, sets) if sets else scene, ns.steps, ns.preset)
        if note and ns.steps is None and comm.rank == 0:
            print(f"note: {note}", file=sys.stderr, flush=True)
        # under mpirun the ranks' stdout is a pty even when mpirun's output goes to a file
        under_mpirun = any(k in os.environ for k in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE"))
        progress = {"on": True, "off": False}.get(
            ns.progress, sys.stdout.isatty() and not (ns.quiet or ns.log or under_mpirun))
    except (SceneError, ValueError) as err:
        return _error(comm, str(err))
    opts = PETSc.Options()
    for key, value in global_opts.items():
        opts.setValue(key, value)
    if ns.restart is not None:
        _note_unfinished(ns.restart, comm)  # continuing a killed run: say how it ended
    try:
        result = run(scene, ns.out, comm, RunOptions(
            petsc_options=solver_opts, log=ns.log, checkpoint_every=ns.checkpoint_every,
            restart=ns.restart, progress=progress, trust=_trust(ns),
            overwrite=ns.overwrite, max_cells=_max_cells(ns), handle_signals=True))
    except (SceneError, MeshError, OutputError, RestartError, ValueError) as err:
        return _error(comm, str(err))
    except OSError as err:  # a full disk, a folder removed under the run
        return _error(comm, f"cannot write the outputs in {ns.out!r}: {err.strerror or err}",
                      EXIT_FAILED_RUN)
    if result.status == "interrupted":
        name = result.summary.get("interrupted_by") or "SIGINT"
        _error(comm, f"interrupted by {name} after step {result.summary['steps']}; "
                     f"{ns.out}/summary.json says interrupted, steps.csv ends at that step")
        return 128 + int(getattr(signal.Signals, name))
    unread = [f"-{DEFAULT_PREFIX}{name}" for name in
              (result.summary.get("solver") or {}).get("unread_options") or []]
    from solver import _compat

    unread += [f"-{key}" for key in global_opts if _compat.option_used(key) is False]
    if unread and comm.rank == 0:
        print(f"warning: PETSc did not read {' '.join(unread)} (misspelt, or for another "
              "solver type)", file=sys.stderr, flush=True)
    if comm.rank == 0 and not ns.quiet:
        say(format_summary(result.summary))
        say(f"output      {ns.out}/summary.json, steps.csv, displacement.xdmf")
    return EXIT_OK if result.status == "ok" else EXIT_FAILED_RUN


EXTERNAL_PACKAGES = ("mumps", "hypre", "superlu_dist", "scalapack", "metis", "parmetis",
                     "ptscotch", "suitesparse", "hdf5")
"""PETSc external packages that ``info`` reports."""


def _info(ns: argparse.Namespace, comm: MPI.Comm) -> int:
    import json

    import mpi4py
    import petsc4py

    from solver import _compat
    from solver.io.output import versions

    report = {
        **versions(comm),
        "petsc4py": petsc4py.__version__,
        "mpi4py": mpi4py.__version__,
        "scalar_type": str(PETSc.ScalarType.__name__),
        "external_packages": {name: bool(PETSc.Sys.hasExternalPackage(name))
                              for name in EXTERNAL_PACKAGES},
        "adios2": _compat.has_adios2(),
        "presets": list(PRESET_NAMES),
    }
    if comm.rank == 0:
        if ns.json:
            print(json.dumps(report, indent=2))
        else:
            width = max(len(k) for k in report)
            for key, value in report.items():
                if isinstance(value, dict):
                    value = ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in value.items())
                elif isinstance(value, list):
                    value = ", ".join(value)
                elif isinstance(value, bool):
                    value = "yes" if value else "no"
                print(f"{key:{width}s}  {value}")
    return EXIT_OK


def _validate(ns: argparse.Namespace, comm: MPI.Comm) -> int:
    from pathlib import Path

    from solver.mesh.distribute import check_mesh
    from solver.scene import SceneError, apply_changes, read_toml, scene_problems
    from solver.scene.overrides import keeping_end, parse_sets

    path = Path(ns.scene)
    try:
        data = read_toml(path)
        data = apply_changes(data, keeping_end(data, parse_sets(ns.set))[0])
    except SceneError as err:
        return _error(comm, str(err))
    problems, parts = scene_problems(data, path.parent)
    summary = ""
    if "mesh" in parts:
        mesh_problems, summary = check_mesh(parts, comm, trust=_trust(ns),
                                            max_cells=_max_cells(ns))
        problems += mesh_problems
    if comm.rank == 0:
        for message in problems:
            print(f"error: {message}", file=sys.stderr, flush=True)
        if problems:
            print(f"{path}: {len(problems)} problem(s)", file=sys.stderr, flush=True)
        else:
            print(f"{path}: valid; {summary}", flush=True)
    return EXIT_BAD_INPUT if problems else EXIT_OK


def _plot(ns: argparse.Namespace, comm: MPI.Comm) -> int:
    from pathlib import Path

    from solver.io.plot import plot_steps

    steps = Path(ns.dir) / "steps.csv"
    if not steps.is_file():
        return _error(comm, f"no steps.csv in {ns.dir!r}: give the output folder of a run")
    out = Path(ns.output) if ns.output else Path(ns.dir) / "steps.png"
    if comm.rank == 0:
        try:
            plot_steps(steps, out)
        except ValueError as err:
            print(f"error: {err}", file=sys.stderr, flush=True)
            return EXIT_BAD_INPUT
        print(f"written to {out}", flush=True)
    _note_unfinished(ns.dir, comm)
    return EXIT_OK


def _render(ns: argparse.Namespace, comm: MPI.Comm) -> int:
    from pathlib import Path

    from solver.io.render import RenderError, RenderRequest, render

    if not all(16 <= n <= 8192 for n in ns.size):
        return _error(comm, f"--size must be two numbers of pixels in [16, 8192], got {ns.size}")
    if not 1e-3 <= ns.zoom <= 1e3:
        return _error(comm, f"--zoom must be in [0.001, 1000], got {ns.zoom:g}")
    request = RenderRequest(Path(ns.dir), "all" if ns.frames else ns.time, ns.field,
                            ns.component, Path(ns.png) if ns.png else None, tuple(ns.size),
                            ns.camera, ns.zoom)
    if comm.rank != 0:
        return EXIT_OK
    try:
        print(render(request), end="", flush=True)
    except RenderError as err:
        return _error(comm, str(err))
    except (RuntimeError, subprocess.TimeoutExpired) as err:
        return _error(comm, str(err), EXIT_FAILED_RUN)
    _note_unfinished(ns.dir, comm)
    return EXIT_OK


def _status(ns: argparse.Namespace, comm: MPI.Comm) -> int:
    from solver.io.run_state import read_state

    try:
        state = read_state(ns.dir)
    except ValueError as err:
        return _error(comm, str(err))
    if comm.rank == 0:
        print(state.line, flush=True)
    return EXIT_OK if state.finished else EXIT_FAILED_RUN


def _note_unfinished(folder: str, comm: MPI.Comm) -> None:
    """A line on stderr where the run in ``folder`` did not finish (plot, render, restart)."""
    from solver.io.run_state import read_state

    try:
        state = read_state(folder)
    except ValueError:
        return
    if not state.finished and comm.rank == 0:
        print(f"note: {state.line}", file=sys.stderr, flush=True)


def entry() -> int:
    """The process's entry: :func:`main`, then :func:`leaving`.

    ``python -m solver`` and the ``solver`` command start here.
    """
    return leaving(main())


def leaving(code: int) -> int:
    """The process's exit after ``main``: an interrupted run ignores SIGINT and SIGTERM.

    :func:`entry` calls it (process-wide state, so not ``main``, which a program may call in
    its own process). Otherwise one more Ctrl-C while the process ends (MPI's
    finalisation) would kill it by the signal (exit -2) instead of the documented
    ``128 + signal``.
    """
    if code in (128 + signal.SIGINT, 128 + signal.SIGTERM):
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return code


_COMMANDS = {"validate": _validate, "info": _info, "plot": _plot, "render": _render,
             "status": _status}
"""The commands other than ``run``, by name."""


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m solver``; returns the exit code."""
    comm = MPI.COMM_WORLD
    args = list(sys.argv[1:] if argv is None else argv)
    ns, extra = _parser().parse_known_args(args)
    try:
        if ns.command == "run":
            with interrupt.handling():  # from the start; the run's own block nests in it
                return _run(ns, extra, comm)
        if extra:
            return _error(comm, f"unrecognized arguments: {' '.join(extra)}")
        return _COMMANDS[ns.command](ns, comm)
    except interrupt.Interrupted as stop:  # while meshing, before the run began
        return _error(comm, str(stop), 128 + stop.signum)
    except KeyboardInterrupt:  # a second Ctrl-C: stop at once
        return _error(comm, "interrupted (a second SIGINT: the last step may be incomplete)",
                      128 + signal.SIGINT)
    except Exception:
        # An unexpected error on one rank would leave the others waiting in a collective
        # call: show it and abort the whole job.
        import traceback

        traceback.print_exc()
        sys.stderr.flush()
        if comm.size > 1:
            comm.Abort(EXIT_FAILED_RUN)
        return EXIT_FAILED_RUN
