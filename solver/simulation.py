"""The time loop: the one place that joins scene, problem, integrator, solver and output.

Per step ``n -> n+1`` with ``t = (n+1) h``:

1. the integrator gives the predictor ``y``, the inertia weight ``w`` and the load factor ``s``;
2. the initial guess ``x = y`` gets the prescribed Dirichlet values;
3. SNES minimises ``g(x) = w/2 ||x - y||_M^2 + Psi(x) - s f.x``; its reason is checked;
4. the integrator updates the velocity; energies, momentum, centre of mass and probes are
   recorded in ``steps.csv`` and the fields in the XDMF file.

A failed solve stops the run with status ``diverged:<SNES reason>``; what was computed until
then stays in the output files.
"""

from __future__ import annotations

import sys
import time
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import numpy as np

from solver import _compat, meshes
from solver.integrators import make_integrator
from solver.materials import make_material
from solver.nonlinear import NonlinearSolver
from solver.output import FieldWriter, Probes, StepLog, prepare_directory, write_summary
from solver.problem import Problem
from solver.scene import Scene


@dataclass
class RunResult:
    """What a run returns.

    Attributes:
        status: ``"ok"`` or ``"diverged:<reason>"``.
        summary: the content of ``summary.json``.
        rows: the rows of ``steps.csv``.
        displacement: the final displacement (a dolfinx Function).
    """

    status: str
    summary: dict[str, Any]
    rows: list[dict[str, float]] = field(default_factory=list)
    displacement: Any = None


class _Timers:
    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)

    def add(self, phase: str, seconds: float) -> None:
        self.totals[phase] += seconds

    def phase(self, name: str) -> _Phase:
        return _Phase(self, name)


class _Phase:
    def __init__(self, timers: _Timers, name: str):
        self.timers, self.name = timers, name

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.timers.add(self.name, time.perf_counter() - self.t0)


class _Diagnostics:
    """Energies, momentum and centre of mass from the scene's mass matrix."""

    def __init__(self, problem: Problem):
        self.problem = problem
        V = problem.V
        X = dolfinx.fem.Function(V)
        X.interpolate(lambda x: x)
        self.X = _compat.petsc_vec(X).copy()
        self._work = self.X.duplicate()
        self._Mw = self.X.duplicate()
        ones = self.X.duplicate()
        ones.set(1.0)
        self.total_mass = float(self._component_sums(ones)[0])

    def _component_sums(self, w: PETSc.Vec) -> np.ndarray:
        """Return ``sum_i (M w)_i`` per component: ``int rho w dx`` for each direction."""
        self.problem.mass.mult(w, self._Mw)
        local = self._Mw.getArray(readonly=True).reshape(-1, 3).sum(axis=0)
        return np.asarray(self.problem.comm.allreduce(local, op=MPI.SUM))

    def record(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        p = self.problem
        self.problem.mass.mult(v, self._Mw)
        kinetic = 0.5 * v.dot(self._Mw)
        momentum = self._component_sums(v)
        self._work.waxpy(1.0, self.X, u)
        com = self._component_sums(self._work) / self.total_mass
        elastic = p.elastic_energy(u)
        potential = p.potential_energy(u)
        return {
            "kinetic": kinetic,
            "elastic": elastic,
            "potential": potential,
            "total_energy": kinetic + elastic + potential,
            "momentum_x": momentum[0],
            "momentum_y": momentum[1],
            "momentum_z": momentum[2],
            "com_x": com[0],
            "com_y": com[1],
            "com_z": com[2],
        }


def _versions(comm: MPI.Comm) -> dict[str, Any]:
    return {
        "dolfinx": dolfinx.__version__,
        "petsc": ".".join(str(p) for p in PETSc.Sys.getVersion()),
        "mpi": MPI.Get_library_version().splitlines()[0].strip(),
        "mpi_ranks": comm.size,
        "python": sys.version.split()[0],
    }


def _stats(values: list[int]) -> dict[str, Any]:
    return {
        "total": int(sum(values)),
        "mean": float(np.mean(values)) if values else 0.0,
        "max": int(max(values)) if values else 0,
        "per_step": [int(v) for v in values],
    }


def run(
    scene: Scene,
    out: str | Path,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc_options: dict[str, str] | None = None,
    merit: str = "energy",
    log: bool = False,
) -> RunResult:
    """Run ``scene`` and write its outputs to the folder ``out``.

    Args:
        scene: a validated scene.
        out: the output folder (created).
        comm: the MPI communicator.
        petsc_options: options without prefix (``{"snes_rtol": "1e-10"}``), over the preset
            and the scene's ``[solver] options``.
        merit: ``"energy"`` (default) or ``"residual"``, see
            :class:`solver.nonlinear.NonlinearSolver`.
        log: print one line per step on rank 0.

    Returns:
        The :class:`RunResult`; its ``status`` is ``"ok"`` or ``"diverged:<reason>"``.
    """
    timers = _Timers()
    t_start = time.perf_counter()
    out = prepare_directory(out, comm)

    with timers.phase("mesh"):
        mesh_data = meshes.from_spec(scene.mesh, comm)
    with timers.phase("compile"):
        m = scene.material
        material = make_material(m.model, m.youngs_modulus, m.poisson_ratio)
        problem = Problem(scene, mesh_data, material)
        integrator = make_integrator(scene.time.integrator)
        options = {**scene.solver.options, **(petsc_options or {})}
        nls = NonlinearSolver(problem, scene.solver.preset, options, merit=merit,
                              safeguard=material.requires_positive_j, timer=timers.add)
        probes = Probes(mesh_data.mesh, scene.output.probes)
        diagnostics = _Diagnostics(problem)

    mesh = mesh_data.mesh
    tdim = mesh.topology.dim
    cells = mesh.topology.index_map(tdim).size_global
    dofs = problem.V.dofmap.index_map.size_global * problem.V.dofmap.index_map_bs

    u_vec = _compat.petsc_vec(problem.u)
    u = u_vec.duplicate()
    u.set(0.0)
    v = u.duplicate()
    v.set(0.0)
    if scene.initial_velocity is not None:
        arr = np.tile(np.asarray(scene.initial_velocity), v.getLocalSize() // 3)
        arr[problem.constrained_dofs] = 0.0  # constrained dofs start at rest
        v.setArray(arr)
    x = u.duplicate()
    v_fn = dolfinx.fem.Function(problem.V, name="velocity")

    def fields(u_state: PETSc.Vec, v_state: PETSc.Vec) -> None:
        u_state.copy(u_vec)
        u_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        vv = _compat.petsc_vec(v_fn)
        v_state.copy(vv)
        vv.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    h = scene.time.dt
    steps = scene.time.steps
    t_end = scene.time.end
    status = "ok"
    newton: list[int] = []
    krylov: list[int] = []
    reasons: dict[str, int] = defaultdict(int)

    steplog = StepLog(out / "steps.csv", comm, probes.columns())
    writer = FieldWriter(out / "displacement.xdmf", problem.V, scene.discretization.degree,
                         scene.output.xdmf)
    summary: dict[str, Any] = {}
    completed = 0
    probe_values = np.zeros((len(probes.names), 3))
    try:

        def record(n: int, t: float, its: int, kits: int, wall: float) -> np.ndarray:
            with timers.phase("output"):
                fields(u, v)
                row: dict[str, float] = {"step": n, "t": t, "dt": h if n else 0.0,
                                         "newton_its": its, "ksp_its": kits}
                row.update(diagnostics.record(u, v))
                row["wall_s"] = wall
                values = probes.evaluate(problem.u)
                for name, val in zip(probes.names, values, strict=True):
                    for c, comp in enumerate("xyz"):
                        row[f"{name}_u{comp}"] = float(val[c])
                steplog.append(row)
                if n % scene.output.every == 0 or n == steps:
                    writer.write(problem.u, v_fn, t)
                return values

        probe_values = record(0, 0.0, 0, 0, 0.0)
        for n in range(1, steps + 1):
            t_step = time.perf_counter()
            t = n * h
            s = integrator.load_factor(t, t_end)
            problem.set_dirichlet(s)
            problem.load_factor = s
            problem.inertia_weight = integrator.inertia_weight(h)
            integrator.predictor(u, v, h, problem.y)
            problem.y.copy(x)
            problem.apply_dirichlet(x)
            result = nls.solve(x)
            timers.add("solve", result.wall_s)
            reasons[result.reason_name] += 1
            finite = bool(comm.allreduce(np.isfinite(x.getArray(readonly=True)).all(),
                                         op=MPI.LAND))
            if not result.converged or not finite:
                status = f"diverged:{result.reason_name if finite else 'NON_FINITE'}"
                break
            integrator.velocity(x, u, h, v)
            x.copy(u)
            newton.append(result.newton_its)
            krylov.append(result.ksp_its)
            completed = n
            probe_values = record(n, t, result.newton_its, result.ksp_its,
                                  time.perf_counter() - t_step)
            if log and comm.rank == 0:
                print(f"step {n:5d}  t = {t:.5g}  newton {result.newton_its:2d}  "
                      f"E = {steplog.rows[-1]['total_energy']:.6e}", flush=True)
    finally:
        steplog.close()
        writer.close()
        wall = dict(timers.totals)
        wall["solve"] = max(0.0, wall.get("solve", 0.0) - wall.get("assemble", 0.0))
        for k in ("mesh", "compile", "assemble", "solve", "output"):
            wall.setdefault(k, 0.0)
        wall["total"] = time.perf_counter() - t_start
        summary = {
            "scene": {"path": scene.path, **scene.raw},
            "versions": _versions(comm),
            "status": status,
            "cells": cells,
            "dofs": dofs,
            "steps": completed,
            "steps_requested": steps,
            "dt": h,
            "t": completed * h,
            "integrator": scene.time.integrator,
            "degree": scene.discretization.degree,
            "mass": scene.discretization.mass,
            "quadrature_degree": problem.quadrature_degree,
            "solver": {"prefix": nls.prefix, "preset": scene.solver.preset,
                       "merit": merit, "options": nls.options, "reasons": dict(reasons)},
            "wall_s": wall,
            "newton_its": _stats(newton),
            "ksp_its": _stats(krylov),
            "probes": {n: [float(c) for c in probe_values[i]]
                       for i, n in enumerate(probes.names)},
        }
        write_summary(out / "summary.json", summary, comm)
    fields(u, v)
    return RunResult(status, summary, steplog.rows, problem.u)
