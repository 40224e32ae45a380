"""A run of a scene: the builder that joins scene, model, time loop and output.

:func:`run` maps the scene onto a model (:mod:`solver.fem`, or :mod:`solver.mass_spring`
computed on rank 0), its integrator and step control, and drives them with
:func:`solver.timeloop.run_steps`; rows and fields go to the output folder as the run goes,
``summary.json`` at its end (also when it failed) and at every checkpoint.

``summary.json`` ``status``: ``ok``, ``cutback-limit``, ``blew-up``, ``diverged:<reason>``
(cutbacks disabled), ``running`` (written at checkpoints), ``interrupted`` or ``error``.
Nothing non-finite is ever written to the XDMF file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import socket
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver import fem, interrupt
from solver.contact.obstacles import surface
from solver.contact.surface import one_thread
from solver.io.checkpoint import Checkpoints, RestartError, comparable, restore_outputs
from solver.io.console import ProgressBar, say
from solver.io.output import (
    DirectoryLock,
    StepLog,
    iteration_stats,
    prepare_directory,
    probe_columns,
    versions,
    write_summary,
)
from solver.io.recorder import Recorder
from solver.io.xdmf import write_obstacles
from solver.mass_spring import MassSpringModel
from solver.mesh import distribute as meshes
from solver.model import TermModel
from solver.parallel import free_dropped, on_rank0
from solver.physics.diagnostics import bounding_box
from solver.physics.integrators import ImplicitScheme, State, make_integrator
from solver.profiling import ASSEMBLY_PHASES, Timers
from solver.scene import Scene
from solver.stepsize import ErrorControl, StepControl
from solver.timeloop import RunStats, Stepper, run_steps
from solver.trust.policy import CHECKED, Trust

__all__ = ["RestartError", "RunOptions", "RunResult", "run"]


@dataclass
class RunResult:
    """What a run returns.

    Attributes:
        status: see the module docstring.
        summary: the content of ``summary.json``.
        rows: the rows of ``steps.csv``.
        displacement: the final displacement (a dolfinx Function; ``None`` for mass-spring).
    """

    status: str
    summary: dict[str, Any]
    rows: list[dict[str, float]] = field(default_factory=list)
    displacement: Any = None


@dataclass(frozen=True)
class RunOptions:
    """How to run (the command line's part).

    Attributes:
        petsc_options: options without prefix (``{"snes_rtol": "1e-10"}``), over the preset
            and the scene's ``[solver] options``.
        merit: ``"energy"`` or ``"residual"``, see :class:`solver.nonlinear.snes.NonlinearSolver`.
        log: print one line per step (and every cutback) on rank 0.
        checkpoint_every: write a checkpoint every N steps (0: never).
        restart: continue from the checkpoint in this output folder (same scene, any number
            of ranks); ``steps.csv`` then continues row for row.
        progress: draw a progress bar on rank 0.
        trust: how a ``.geo`` is meshed (:class:`solver.trust.policy.Trust`): checked and
            confined by default; ``VOUCHED`` (``--trust-scene``) lifts the allow-list and
            Landlock, never the limits.
        overwrite: remove an earlier run's files from ``out`` (``False``: refuse to start;
            the command line's default, ``--overwrite`` to allow).
        max_cells: refuse a mesh of more cells (estimated before meshing).
        handle_signals: SIGINT and SIGTERM stop the run after the current step with status
            ``interrupted`` (:mod:`solver.interrupt`; installed when the time loop starts,
            after every library that could reset them has loaded).
    """

    petsc_options: dict[str, str] = field(default_factory=dict)
    merit: str = "energy"
    log: bool = False
    checkpoint_every: int = 0
    restart: str | Path | None = None
    progress: bool = False
    trust: Trust = CHECKED
    overwrite: bool = True
    max_cells: int = meshes.MAX_CELLS
    handle_signals: bool = False


def run(scene: Scene, out: str | Path, comm: MPI.Comm = MPI.COMM_WORLD,
        options: RunOptions | None = None, **changes: Any) -> RunResult:
    """Run ``scene`` and write its outputs to the folder ``out``.

    Args:
        scene: a validated scene.
        out: the output folder (created).
        comm: the MPI communicator.
        options: how to run (default :class:`RunOptions`).
        **changes: fields of :class:`RunOptions` that replace those of ``options``, e.g.
            ``run(scene, out, checkpoint_every=4)``.

    Returns:
        The :class:`RunResult`, on every rank.

    Raises:
        RestartError: for a checkpoint that does not fit.
        ValueError: for options the scene's model cannot use.
        TypeError: for a change that is not a field of :class:`RunOptions`.
    """
    opts = dataclasses.replace(options or RunOptions(), **changes)
    opts = dataclasses.replace(opts, petsc_options=dict(opts.petsc_options or {}))
    if opts.checkpoint_every < 0:
        raise ValueError(f"--checkpoint-every must be >= 0, got {opts.checkpoint_every}")
    if scene.discretization.method == "mass-spring" and (opts.petsc_options or
                                                         opts.merit != "energy"):
        raise ValueError("PETSc solver options and --merit do not apply to the mass-spring "
                         "model (it has its own Newton solver)")
    restart = opts.restart
    continues = restart is not None and Path(restart).resolve() == Path(out).resolve()
    out = prepare_directory(out, comm, keep=True)  # exists, writable: the lock file goes there
    lock = DirectoryLock(out, comm)
    try:
        prepare_directory(out, comm, overwrite=opts.overwrite, keep=continues)
        if scene.discretization.method != "mass-spring":
            return _Run(scene, out, comm, opts, comm.size).execute()
        return on_rank0(comm, lambda: _Run(scene, out, MPI.COMM_SELF, opts,
                                           comm.size).execute())
    finally:
        lock.release()


def set_initial_state(scene: Scene, X: np.ndarray, constrained: np.ndarray,
                      state: State, bodies: Sequence[tuple[np.ndarray, Any]] = ()) -> None:
    """Set ``u_0`` (zero, or a reflection of the body) and ``v_0`` from ``[initial]``.

    ``u_0 = -2 ((X - p) . n) n`` for a reflection through the plane ``(p, n)``;
    ``v_0 = velocity + omega x (X - center)``, zero on the constrained dofs. A ``[[body]]``
    with its own velocity or spin (``bodies``: its nodes and spec) replaces ``[initial]``'s
    at its nodes.
    """
    X = X.reshape(-1, 3)
    if scene.initial.reflection is not None:
        ref = scene.initial.reflection
        n = np.asarray(ref.normal) / np.linalg.norm(ref.normal)
        dist = (X - np.asarray(ref.point)) @ n
        state.u.setArray((-2.0 * dist[:, None] * n[None, :]).ravel())
    v = _motion(X, scene.initial.velocity, scene.initial.spin)
    for nodes, body in bodies:
        if body.velocity is not None or body.spin is not None:
            v[nodes] = _motion(X[nodes], body.velocity or scene.initial.velocity,
                               body.spin or scene.initial.spin)
    arr = v.ravel()
    arr[constrained] = 0.0
    state.v.setArray(arr)


def _motion(X: np.ndarray, velocity: Any, spin: Any) -> np.ndarray:
    """``velocity + omega x (X - center)`` at the points ``X`` (either part may be absent)."""
    v = np.zeros_like(X)
    if velocity is not None:
        v += np.asarray(velocity)
    if spin is not None:
        omega, center = (np.asarray(a) for a in spin)
        v += np.cross(omega, X - center)
    return v


SUMMARY_EVERY_S = 1.0
"""A running summary is replaced at most this often (wall seconds); steps.csv has every step."""


STEP_COUNTERS = ("t", "dt", "newton_its", "ksp_its", "wall_s", "cutbacks")
"""A row's counters from the time loop (all 0 for the initial state)."""


def _smallest_step(rows: list[dict[str, float]]) -> float | None:
    """The smallest step taken (``None`` before the first)."""
    return min((float(r["dt"]) for r in rows if r["step"] > 0), default=None)


def _contact_summary(info: dict[str, Any] | None, model: TermModel[Any, Any],
                    rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The contact settings used and the smallest gap of the run (``None``: no obstacles)."""
    if info is None:
        return None
    gaps = [row["min_distance"] for row in rows if "min_distance" in row]
    stats = model.solver_stats()
    points = model.contact
    return {**info, "min_distance": min(gaps, default=None),
            "filtered_directions": None if stats is None else stats.filtered,
            "wall_s": {"assembly": None if points is None else points.seconds,
                       "filter": None if stats is None else stats.filter_s}}


def _build_model(scene: Scene, comm: MPI.Comm, implicit: bool, opts: RunOptions,
                 timers: Timers) -> TermModel[Any, Any]:
    """The scene's model: the FEM on ``comm``, or the mass-spring network (serial)."""
    if scene.discretization.method == "mass-spring":
        with timers.phase("mesh"):
            raw = meshes.raw_from_spec(scene.mesh, trust=opts.trust,
                                       max_cells=opts.max_cells)
        with timers.phase("compile"):
            return MassSpringModel.from_scene(scene, raw)
    with timers.phase("mesh"):
        mesh_data = meshes.from_spec(scene.mesh, comm, trust=opts.trust,
                                     max_cells=opts.max_cells)
    with timers.phase("compile"):
        return fem.build(scene, comm, implicit, opts.petsc_options, opts.merit, timers.add,
                         mesh_data)


def _resume(control: StepControl, meta: dict[str, Any], source: Path, t_end: float) -> None:
    """Restore a checkpoint's step-size policy.

    Raises:
        RestartError: a checkpoint past ``t_end`` (it would take no step and end "ok" after
            the end) or with a step that is not one of this scene's.
    """
    where = source / "checkpoint" / "meta.json"
    if meta["t"] > t_end * (1 + 1e-12):
        raise RestartError(f"{where}: the checkpoint is at t = {meta['t']:g} s, past the end "
                           f"t = {t_end:g} s; give --steps more than {meta['step']}")
    try:
        control.restore(meta.get("control", {"h": meta["h"]}))
    except ValueError as err:
        raise RestartError(f"{where}: {err}") from None


def _step_control(scene: Scene, scheme: Any, model: Any, comm: MPI.Comm) -> StepControl:
    """The step-size policy of ``scene`` (error control with ``[time] tolerance``).

    The body's size for the error control is its bounding box's diagonal.
    """
    error = None
    if scene.time.tolerance is not None:
        lo, hi = bounding_box(model.diagnostics.X.getArray(readonly=True).reshape(-1, 3), comm)
        error = ErrorControl(scene.time.tolerance, scheme.order, float(np.linalg.norm(hi - lo)))
    return StepControl(scene.time.dt, scene.time.max_cutbacks, scene.output.every, error)


class _Run:
    """One run of a scene on ``comm`` (``ranks``: the job's size, for the summary)."""

    def __init__(self, scene: Scene, out: Path, comm: MPI.Comm, opts: RunOptions, ranks: int):
        self.t_start = time.perf_counter()
        self.scene, self.out, self.comm, self.opts, self.ranks = scene, out, comm, opts, ranks
        self.timers = Timers()
        scheme = make_integrator(scene.time.integrator)
        self.model = _build_model(scene, comm, isinstance(scheme, ImplicitScheme), opts,
                                  self.timers)
        self.stepper = Stepper(self.model, scheme, scene.time.end, timer=self.timers.add)
        self.control = _step_control(scene, scheme, self.model, comm)
        self.stats = RunStats()
        self.checkpoints = Checkpoints(out, comm, self.model.diagnostics.X)
        self.status, self.summary_written = "running", 0.0  # (wall time of the last summary)
        self.interrupted_by: str | None = None
        self.probe_values = np.zeros((len(scene.output.probes), 3))
        self.files: dict[str, Any] | None = None
        self.recorder: Recorder | None = None
        self.run_id = comm.bcast(uuid.uuid4().hex if comm.rank == 0 else None, root=0)

    def _say(self, line: str) -> None:
        if self.opts.log and self.comm.rank == 0:
            say(line)

    def _start(self) -> list[dict[str, float]]:
        """Set the initial state, or load the checkpoint; return the rows before it."""
        state, scene = self.stepper.state, self.scene
        if self.opts.restart is None:
            set_initial_state(scene, self.model.diagnostics.X.getArray(readonly=True),
                              self.model.constrained_dofs, state, self.model.bodies)
            return []
        source = Path(self.opts.restart)
        meta = self.checkpoints.read(source, comparable(scene.to_dict()), self.model.dofs, state)
        self.stepper.t, self.stepper.n = meta["t"], meta["step"]
        _resume(self.control, meta, source, scene.time.end)
        self.stats = RunStats.from_dict(meta["stats"])
        self.run_id = meta.get("run_id", self.run_id)
        return restore_outputs(source, self.out, self.comm, meta["step"], meta["t"],
                               scene.output.xdmf)

    def _recorder(self, prior: list[dict[str, float]]) -> Recorder:
        scene, out = self.scene, self.out
        names = list(scene.output.probes)
        columns = probe_columns(names) + self.model.column_names()
        writer = self.model.field_writer(out / "displacement.xdmf", scene.discretization.degree,
                                         scene.output.xdmf, append=self.opts.restart is not None,
                                         fields=scene.output.fields)
        bar = ProgressBar(scene.time.end, self.opts.progress and self.comm.rank == 0)
        recorder = Recorder(self.model, StepLog(out / "steps.csv", self.comm, columns, prior),
                            names, writer, bar,
                            self._say if self.opts.log else None,
                            lambda s: self.timers.add("output", s), self.stats.cutbacks)
        return recorder

    def _stop(self) -> str | None:
        """``interrupted`` once SIGINT or SIGTERM reached a rank (:mod:`solver.interrupt`)."""
        signum = interrupt.stop_requested(self.comm)
        if not signum:
            return None
        self.interrupted_by = interrupt.signal_name(signum)
        return "interrupted"

    def _after_step(self) -> None:
        """A due checkpoint; ``summary.json`` again once a second (:mod:`solver.io.run_state`).

        The step's dropped PETSc objects are destroyed (:func:`solver.parallel.free_dropped`).
        """
        free_dropped(self.model.diagnostics.X.getComm())
        self._checkpoint()
        if self.comm.bcast(time.perf_counter() - self.summary_written >= SUMMARY_EVERY_S):
            with self.timers.phase("output"):
                write_summary(self.out / "summary.json", self.summary("running"), self.comm)
            self.summary_written = time.perf_counter()

    def _checkpoint(self) -> None:
        n, every = self.stepper.n, self.opts.checkpoint_every
        if not every or n % every:
            return
        with self.timers.phase("output"):
            meta = {"step": n, "t": self.stepper.t, "h": self.control.h,
                    "control": self.control.to_dict(), "h_prev": self.stepper.state.h_prev,
                    "ranks": self.ranks, "dofs": self.model.dofs,
                    "scene": comparable(self.scene.to_dict()), "stats": self.stats.to_dict(),
                    "run_id": self.run_id}
            self.checkpoints.write(meta, self.stepper.state)

    def execute(self) -> RunResult:
        """Run to the end (or the first failure); write ``summary.json`` in every case.

        Stop handlers (:func:`interrupt.handling`), ipctk's threads (:func:`.one_thread`): its own.
        """
        record = self.out / "signals" if self.comm.rank == 0 else None
        handled = self.opts.handle_signals
        with interrupt.handling(record) if handled else contextlib.nullcontext(), one_thread():
            return self._execute()

    def _execute(self) -> RunResult:
        recorder = self.recorder = self._recorder(self._start())
        stepper = self.stepper
        try:
            if self.opts.restart is None:
                recorder.record({**dict.fromkeys(STEP_COUNTERS, 0), "step": 0, "output": True},
                                stepper.state.u, stepper.state.v)
            else:  # the probes at the restored state (a restart may take no step at all)
                recorder.observe(stepper.state.u)
            stepper.watch_energy(recorder.steps.rows[0])
            write_summary(self.out / "summary.json", self.summary("running"), self.comm)
            self.status = run_steps(stepper, self.control, self.stats, recorder, self._say,
                                    self._after_step, self._stop)
            if self.status == "interrupted" and self.interrupted_by is None:
                self._stop()  # a Newton iteration ended by the request: which signal
        except KeyboardInterrupt:
            self.status = "interrupted"
            raise
        except BaseException:
            self.status = "error"
            raise
        finally:
            recorder.close()
            self._write_obstacles()
            self.probe_values = recorder.probe_values
            self.files = _files(self.scene, recorder.writer)
            summary = self.summary(self.status)
            write_summary(self.out / "summary.json", summary, self.comm)
            self.model.close()
        displacement = self.model.result_field(stepper.state.u, stepper.state.v)
        return RunResult(self.status, summary, recorder.steps.rows, displacement)

    def summary(self, status: str) -> dict[str, Any]:
        """The content of ``summary.json`` for the run so far."""
        scene, stats, model = self.scene, self.stats, self.model
        probes = self.probe_values
        return {
            "run_id": self.run_id,
            "pid": os.getpid(),  # rank 0's: the summary is its
            "host": socket.gethostname(),
            "interrupted_by": self.interrupted_by,
            "scene": {"path": scene.path, **scene.to_dict()},
            "versions": {**versions(self.comm), "mpi_ranks": self.ranks},
            "status": status,
            "cells": model.cells, "dofs": model.dofs,
            "steps": self.stepper.n, "t": self.stepper.t,
            "t_end": scene.time.end, "dt": scene.time.dt, "integrator": scene.time.integrator,
            "degree": scene.discretization.degree, "mass": scene.discretization.mass,
            "cutbacks": stats.cutbacks, "rejected_steps": stats.rejected,
            "smallest_dt": _smallest_step(self.rows()),
            **model.model_summary(scene.solver.preset, stats.reasons, stats.failed_its),
            "wall_s": self._wall(),
            "newton_its": iteration_stats(stats.newton),
            "ksp_its": iteration_stats(stats.krylov),
            "probes": {name: [float(c) for c in probes[i]]
                       for i, name in enumerate(scene.output.probes)},
            "self_contact": None,
            **self._term_summary(),
            "files": self.files,
        }

    def _term_summary(self) -> dict[str, Any]:
        """Every term's part of ``summary.json`` under its own key; ``contact`` with the run's."""
        parts = self.model.term_summary()
        info = parts.get("contact")
        return {**parts, "contact": _contact_summary(info if isinstance(info, dict) else None,
                                                    self.model, self.rows())}

    def _write_obstacles(self) -> None:
        """The obstacles at the XDMF output times, for ParaView (``obstacles.pvd``)."""
        if not self.scene.obstacles:
            return
        lo, hi = bounding_box(self.model.diagnostics.X.getArray(readonly=True).reshape(-1, 3),
                              self.comm)
        end = self.scene.time.end
        times = [float(r["t"]) for r in self.rows() if self.control.is_output_time(r["t"], end)]
        surfaces = []
        for k, ob in enumerate(self.scene.obstacles):
            moving = any(ob.velocity) or getattr(ob, "moves", False)
            surfaces += [(t, k, *surface(ob, t, lo, hi)) for t in (times if moving else [0.0])]
        with self.timers.phase("output"):
            on_rank0(self.comm, lambda: write_obstacles(self.out, surfaces))

    def rows(self) -> list[dict[str, float]]:
        """The rows recorded so far."""
        return self.recorder.steps.rows if self.recorder is not None else []

    def _wall(self) -> dict[str, float]:
        wall = dict(self.timers.totals)
        for k in ("mesh", "compile", "solve", "output", *ASSEMBLY_PHASES):
            wall.setdefault(k, 0.0)
        wall["assemble"] = sum(wall[k] for k in ASSEMBLY_PHASES)
        # solve: the step solves outside assembly (linear solves, vector work, Python)
        wall["solve"] = max(0.0, wall["solve"] - wall["assemble"])
        nls = self.model.solver_stats()
        wall["linear_solve"] = 0.0 if nls is None else nls.linear_solve_s
        wall["pc_setup"] = 0.0 if nls is None else nls.pc_setup_s
        wall["total"] = time.perf_counter() - self.t_start
        return wall


def _files(scene: Scene, writer: Any) -> dict[str, Any]:
    """What the field files hold (``summary.json``: ``files``)."""
    if not scene.output.xdmf:
        return {"xdmf": None, "vtx": None}
    degree = scene.discretization.degree
    vtx = getattr(writer, "vtx_path", None)
    return {
        "xdmf": "displacement.xdmf",
        "xdmf_fields": "P1" if degree == 1 else f"P1 interpolants of the P{degree} fields",
        "vtx": None if vtx is None else vtx.name,
    }
