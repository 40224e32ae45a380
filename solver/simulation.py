"""The time loop: the one place that joins scene, problem, integrator, solver and output.

Per step ``n -> n+1`` with the step ``h`` and ``t_{n+1} = t_n + h``:

1. implicit integrators: the predictor ``y``, inertia weight ``w`` and load factor ``s`` define
   ``g(x) = w/2 ||x - y||_M^2 + Psi(x) - s f.x``; SNES minimises it from ``x = y`` (with the
   prescribed Dirichlet values) and its converged reason is checked; explicit integrators
   advance ``(u, v)`` from the acceleration with the lumped mass;
2. a failed step (negative reason, non-finite values) restores the state and is retried with
   ``h/2``, at most ``max_cutbacks`` times in a row; after two successful steps ``h`` doubles
   again, never beyond the scene's ``dt``. Explicit integrators stop at the first step that
   blows up (non-finite values, or a total energy above ``E_0 + BLOWUP_FACTOR * E_ref`` with
   ``E_ref = K_0 + Psi_0 + ||f||_1 * diameter``);
3. energies, momentum, centre of mass and probes go to ``steps.csv``, fields to the XDMF file,
   and every ``checkpoint_every`` steps the state to ``<out>/checkpoint/``.

``summary.json`` ``status``: ``ok``, ``cutback-limit``, ``blew-up``, ``diverged:<reason>``
(cutbacks disabled), ``running`` (written at checkpoints), ``interrupted`` or ``error``.
Nothing non-finite is ever written to the XDMF file.
"""

from __future__ import annotations

import json
import os
import shutil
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
from solver.integrators import ExplicitEuler, ImplicitEuler, State, make_integrator
from solver.materials import make_material
from solver.nonlinear import NonlinearSolver, SolveResult
from solver.output import (
    FieldWriter,
    Probes,
    ProgressBar,
    StepLog,
    iteration_stats,
    parse_steps,
    prepare_directory,
    trim_xdmf,
    versions,
    write_summary,
)
from solver.problem import Problem
from solver.scene import Scene

BLOWUP_FACTOR = 1e3
"""Energy growth (in units of ``E_ref``) at which an explicit run counts as blown up."""

GROW_AFTER = 2
"""Successful steps after which a cut-back step size doubles again."""


class RestartError(ValueError):
    """A checkpoint that cannot continue this scene on this communicator."""


@dataclass
class RunResult:
    """What a run returns.

    Attributes:
        status: see the module docstring.
        summary: the content of ``summary.json``.
        rows: the rows of ``steps.csv``.
        displacement: the final displacement (a dolfinx Function).
    """

    status: str
    summary: dict[str, Any]
    rows: list[dict[str, float]] = field(default_factory=list)
    displacement: Any = None


ASSEMBLY_PHASES = ("objective", "residual", "jacobian")
"""Timed evaluations of ``g``, its gradient and Hessian (summed as ``wall_s.assemble``)."""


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
        X = dolfinx.fem.Function(problem.V)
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
        p.mass.mult(v, self._Mw)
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

    def reference_energy(self, first: dict[str, float]) -> float:
        """``E_ref = K_0 + Psi_0 + ||f||_1 * diameter``, the scale of bounded motions."""
        load = self.problem.load
        work = 0.0 if load is None else load.norm(PETSc.NormType.NORM_1)
        X = self.X.getArray(readonly=True).reshape(-1, 3)
        comm = self.problem.comm
        lo, hi = np.empty(3), np.empty(3)
        comm.Allreduce(X.min(axis=0) if len(X) else np.full(3, np.inf), lo, op=MPI.MIN)
        comm.Allreduce(X.max(axis=0) if len(X) else np.full(3, -np.inf), hi, op=MPI.MAX)
        diameter = float(np.linalg.norm(hi - lo))
        return max(first["kinetic"] + abs(first["elastic"]) + work * diameter, 1e-300)


def _all_finite(vecs: list[PETSc.Vec], comm: MPI.Comm) -> bool:
    local = all(bool(np.isfinite(v.getArray(readonly=True)).all()) for v in vecs)
    return bool(comm.allreduce(local, op=MPI.LAND))


def _comparable(raw: dict[str, Any]) -> dict[str, Any]:
    """The scene without the keys a restart may change (the length of the run)."""
    out = json.loads(json.dumps(raw, default=str))
    for key in ("steps", "end"):
        out.get("time", {}).pop(key, None)
    return out


def _node_keys(coords: np.ndarray, scale: float) -> np.ndarray:
    """Exact, partition-independent keys of dof nodes: coordinates on a 1e-10 * scale grid."""
    grid = meshes.node_grid(coords, scale)
    return np.ascontiguousarray(grid).view(np.dtype((np.void, 24))).ravel()


class _Checkpoints:
    """``<out>/checkpoint/``: the state keyed by dof-node coordinates, and ``meta.json``.

    The state is gathered on rank 0 with the coordinates of every dof node, so a restart does
    not depend on how the mesh was partitioned (which can differ from run to run) nor on the
    number of ranks.
    """

    VECTORS = ("u", "v", "u_prev", "v_prev")

    def __init__(self, out: Path, comm: MPI.Comm, X: PETSc.Vec):
        self.dir = out / "checkpoint"
        self.comm = comm
        self.coords = X.getArray(readonly=True).reshape(-1, 3).copy()
        lo = comm.allreduce(float(self.coords.min()) if len(self.coords) else np.inf, op=MPI.MIN)
        hi = comm.allreduce(float(self.coords.max()) if len(self.coords) else -np.inf, op=MPI.MAX)
        self.scale = max(hi - lo, 1e-300)

    def write(self, meta: dict[str, Any], state: State) -> None:
        comm, step = self.comm, int(meta["step"])
        local = {k: getattr(state, k).getArray(readonly=True).reshape(-1, 3) for k in self.VECTORS}
        gathered = comm.gather({"coords": self.coords, **local}, root=0)
        if comm.rank == 0:
            assert gathered is not None
            self.dir.mkdir(exist_ok=True)
            arrays = {k: np.concatenate([g[k] for g in gathered]) for k in gathered[0]}
            name = self.dir / f"state{step}.npz"
            with open(str(name) + ".tmp", "wb") as f:
                np.savez(f, **arrays)
            os.replace(str(name) + ".tmp", name)
            tmp = self.dir / "meta.json.tmp"
            tmp.write_text(json.dumps({**meta, "scale": self.scale}, indent=1))
            os.replace(tmp, self.dir / "meta.json")  # the commit point
            for old in self.dir.glob("state*.npz"):
                if old.name != name.name:
                    old.unlink()
        comm.barrier()

    def read(self, source: Path, scene: Scene, dofs: int, state: State) -> dict:
        comm = self.comm
        meta_path = source / "checkpoint" / "meta.json"
        if not meta_path.is_file():
            raise RestartError(f"--restart {str(source)!r}: no checkpoint/meta.json there")
        meta = json.loads(meta_path.read_text())
        if meta["dofs"] != dofs or meta["scene"] != _comparable(scene.raw):
            raise RestartError("--restart: the checkpoint belongs to another scene or mesh")
        data = None
        if comm.rank == 0:
            with np.load(source / "checkpoint" / f"state{meta['step']}.npz") as f:
                data = {k: f[k] for k in f.files}
        data = comm.bcast(data, root=0)
        assert data is not None
        saved = _node_keys(data["coords"], meta["scale"])
        order = np.argsort(saved)
        mine = _node_keys(self.coords, meta["scale"])
        pos = np.clip(np.searchsorted(saved[order], mine), 0, len(order) - 1)
        found = bool(comm.allreduce(bool(np.all(saved[order][pos] == mine)), op=MPI.LAND))
        if not found:
            raise RestartError("--restart: the checkpoint's mesh nodes differ from this mesh")
        index = order[pos]
        for k in self.VECTORS:
            getattr(state, k).setArray(data[k][index].ravel())
        state.h_prev = float(meta["h_prev"])
        return meta


def _initial_state(scene: Scene, problem: Problem, X: PETSc.Vec, state: State) -> None:
    """Set ``u_0`` (zero, or a reflection of the body) and ``v_0`` (Dirichlet dofs at rest).

    ``v_0 = velocity + omega x (X - center)`` from ``[initial]``.
    """
    if scene.initial_reflection is not None:
        ref = scene.initial_reflection
        n = np.asarray(ref.normal) / np.linalg.norm(ref.normal)
        dist = (X.getArray(readonly=True).reshape(-1, 3) - np.asarray(ref.point)) @ n
        state.u.setArray((-2.0 * dist[:, None] * n[None, :]).ravel())
    Xa = X.getArray(readonly=True).reshape(-1, 3)
    v = np.zeros_like(Xa)
    if scene.initial_velocity is not None:
        v += np.asarray(scene.initial_velocity)
    if scene.initial_spin is not None:
        omega, center = (np.asarray(a) for a in scene.initial_spin)
        v += np.cross(omega, Xa - center)
    arr = v.ravel()
    arr[problem.constrained_dofs] = 0.0
    state.v.setArray(arr)


def run(
    scene: Scene,
    out: str | Path,
    comm: MPI.Comm = MPI.COMM_WORLD,
    petsc_options: dict[str, str] | None = None,
    merit: str = "energy",
    log: bool = False,
    checkpoint_every: int = 0,
    restart: str | Path | None = None,
    progress: bool = False,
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
        log: print one line per step (and every cutback) on rank 0.
        checkpoint_every: write a checkpoint every N steps (0: never).
        restart: continue from the checkpoint in this output folder (same scene, any number
            of ranks); ``steps.csv`` then continues row for row.
        progress: draw a progress bar on rank 0 (:class:`solver.output.ProgressBar`).

    Returns:
        The :class:`RunResult`.

    Raises:
        RestartError: for a checkpoint that does not fit.
    """
    if scene.discretization.method == "mass-spring":
        if checkpoint_every or restart is not None:
            raise ValueError("--checkpoint-every and --restart are not available for the "
                             "mass-spring model")
        from solver import mass_spring

        return mass_spring.run(scene, out, comm, log=log)  # type: ignore[no-any-return]
    timers = _Timers()
    t_start = time.perf_counter()
    out = prepare_directory(out, comm)
    if checkpoint_every < 0:
        raise ValueError(f"--checkpoint-every must be >= 0, got {checkpoint_every}")

    with timers.phase("mesh"):
        mesh_data = meshes.from_spec(scene.mesh, comm)
    with timers.phase("compile"):
        m = scene.material
        material = make_material(m.model, m.youngs_modulus, m.poisson_ratio)
        problem = Problem(scene, mesh_data, material)
        integrator = make_integrator(scene.time.integrator)
        nls: NonlinearSolver | None = None
        if isinstance(integrator, ImplicitEuler):
            options = {**scene.solver.options, **(petsc_options or {})}
            nls = NonlinearSolver(problem, scene.solver.preset, options, merit=merit,
                                  safeguard=material.requires_positive_j, timer=timers.add)
        probes = Probes(mesh_data.mesh, scene.output.probes)
        diagnostics = _Diagnostics(problem)

    mesh = mesh_data.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    dofs = problem.V.dofmap.index_map.size_global * problem.V.dofmap.index_map_bs

    u_vec = _compat.petsc_vec(problem.u)
    state = State.at_rest_like(u_vec)
    x, v_new, work = (u_vec.duplicate() for _ in range(3))
    v_fn = dolfinx.fem.Function(problem.V, name="velocity")
    checkpoints = _Checkpoints(out, comm, diagnostics.X)

    h_max, t_end = scene.time.dt, scene.time.end
    t, n, h, good = 0.0, 0, h_max, 0
    stats: dict[str, Any] = {"newton": [], "krylov": [], "cutbacks": 0, "failed_its": 0,
                             "reasons": defaultdict(int), "wall": []}
    prior_rows: list[dict[str, float]] = []
    if restart is not None:
        source = Path(restart)
        meta = checkpoints.read(source, scene, dofs, state)
        t, n, h, good = meta["t"], meta["step"], meta["h"], meta["good"]
        stats.update({k: meta["stats"][k] for k in ("newton", "krylov", "cutbacks",
                                                    "failed_its", "wall")})
        stats["reasons"] = defaultdict(int, meta["stats"]["reasons"])
        # rank 0 reads (the folder may be the output folder, whose steps.csv it rewrites)
        prior_rows = comm.bcast(
            [r for r in parse_steps(source / "steps.csv") if r["step"] <= n]
            if comm.rank == 0 else None, root=0)
        if comm.rank == 0 and scene.output.xdmf:
            if source.resolve() != out.resolve():
                for suffix in (".xdmf", ".h5"):
                    shutil.copyfile(source / f"displacement{suffix}", out / f"displacement{suffix}")
            trim_xdmf(out / "displacement.xdmf", t)
        comm.barrier()
    else:
        _initial_state(scene, problem, diagnostics.X, state)

    def fields(u_state: PETSc.Vec, v_state: PETSc.Vec) -> None:
        u_state.copy(u_vec)
        u_vec.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        vv = _compat.petsc_vec(v_fn)
        v_state.copy(vv)
        vv.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    steplog = StepLog(out / "steps.csv", comm, probes.columns(), prior_rows)
    writer = FieldWriter(out / "displacement.xdmf", problem.V, scene.discretization.degree,
                         scene.output.xdmf, append=restart is not None)
    probe_values = np.zeros((len(probes.names), 3))
    status = "ok"
    bar = ProgressBar(t_end, progress and comm.rank == 0)

    def record(step: int, t_now: float, dt: float, its: int, kits: int, cut: int,
               wall: float, energies: dict[str, float] | None = None) -> None:
        """Append the row of ``state`` (``energies``: already computed for it, if given)."""
        nonlocal probe_values
        with timers.phase("output"):
            fields(state.u, state.v)
            row: dict[str, float] = {"step": step, "t": t_now, "dt": dt, "newton_its": its,
                                     "ksp_its": kits}
            row.update(energies or diagnostics.record(state.u, state.v))
            row["wall_s"] = wall
            probe_values = probes.evaluate(problem.u)
            for name, val in zip(probes.names, probe_values, strict=True):
                for c, comp in enumerate("xyz"):
                    row[f"{name}_u{comp}"] = float(val[c])
            row["cutbacks"] = cut
            steplog.append(row)
            if step % scene.output.every == 0 or t_now >= t_end * (1 - 1e-12):
                writer.write(problem.u, v_fn, t_now)

    trial_energies: dict[str, float] | None = None  # of (x, v_new), when an attempt has them

    def attempt(h_try: float) -> tuple[str | None, SolveResult | None]:
        """Try the step ``t -> t + h_try`` into ``(x, v_new)``; return a failure word or None."""
        nonlocal trial_energies
        trial_energies = None
        t_new = t + h_try
        s = integrator.load_factor(t_new, t_end)
        problem.set_dirichlet(t_new, s)
        problem.load_factor = s
        if isinstance(integrator, ImplicitEuler):
            assert nls is not None
            problem.inertia_weight = integrator.inertia_weight(state, h_try)
            integrator.predictor(state, h_try, problem.y)
            problem.y.copy(x)
            problem.apply_dirichlet(x)
            if nls.safeguard and not np.isfinite(problem.objective(None, x)):
                # the predictor inverts elements (ln J undefined): start from u_n instead
                state.u.copy(x)
                problem.apply_dirichlet(x)
            result = nls.solve(x)
            timers.add("solve", result.wall_s)
            stats["reasons"][result.reason_name] += 1
            if not result.converged:
                return f"diverged:{result.reason_name}", result
            if not _all_finite([x], comm):
                return "diverged:NON_FINITE", result
            integrator.velocity(state, h_try, x, v_new)
            return None, result
        assert isinstance(integrator, ExplicitEuler)
        with timers.phase("solve"):
            integrator.step(state, h_try, problem.acceleration, work, x, v_new)
            problem.apply_dirichlet(x)
            # constrained dofs move with the prescribed motion: v = (x - u) / h there
            va, xa, ua = v_new.array, x.getArray(readonly=True), state.u.getArray(readonly=True)
            c = problem.constrained_dofs
            va[c] = (xa[c] - ua[c]) / h_try
        if not _all_finite([x, v_new], comm):
            return "blew-up", None
        e = diagnostics.record(x, v_new)
        if not np.isfinite(e["total_energy"]) or e["total_energy"] > e0 + BLOWUP_FACTOR * e_ref:
            return "blew-up", None
        trial_energies = e  # the explicit step's row reuses them
        return None, None

    def locals_for_summary() -> dict[str, Any]:
        return {"scene": scene, "stats": stats, "timers": timers, "t_start": t_start,
                "nls": nls, "probes": probes, "comm": comm, "cells": cells, "dofs": dofs,
                "n": n, "t": t, "problem": problem, "merit": merit,
                "probe_values": probe_values, "writer": writer}

    try:
        if restart is None:
            record(0, 0.0, 0.0, 0, 0, 0, 0.0)
        first = steplog.rows[0]
        e0, e_ref = first["total_energy"], diagnostics.reference_energy(first)
        while t < t_end - 1e-12 * h_max and status == "ok":
            t_step = time.perf_counter()
            h_try = min(h, t_end - t)
            tries = 0
            while True:
                failure, result = attempt(h_try)
                if failure is None:
                    break
                if result is not None:
                    stats["failed_its"] += result.newton_its
                if not isinstance(integrator, ImplicitEuler):
                    status = failure
                    break
                if tries >= scene.time.max_cutbacks:
                    status = failure if scene.time.max_cutbacks == 0 else "cutback-limit"
                    break
                tries += 1
                stats["cutbacks"] += 1
                if log and comm.rank == 0:
                    print(f"step {n + 1:5d}  {failure}: retrying with dt = {h_try / 2:.4g}",
                          flush=True)
                h_try *= 0.5
            if status != "ok":
                break
            state.advance(x, v_new, h_try)
            t, n = t + h_try, n + 1
            its = result.newton_its if result is not None else 0
            kits = result.ksp_its if result is not None else 0
            stats["newton"].append(its)
            stats["krylov"].append(kits)
            if tries:
                h, good = h_try, 0
            else:
                good += 1
                if h < h_max and good >= GROW_AFTER:
                    h, good = min(2.0 * h, h_max), 0
            wall = time.perf_counter() - t_step
            stats["wall"].append(wall)
            record(n, t, h_try, its, kits, tries, wall, trial_energies)
            bar.update(n, t, its, stats["cutbacks"])
            if log and comm.rank == 0:
                print(f"step {n:5d}  t = {t:.5g}  dt = {h_try:.4g}  newton {its:2d}  "
                      f"E = {steplog.rows[-1]['total_energy']:.6e}", flush=True)
            if checkpoint_every and n % checkpoint_every == 0:
                with timers.phase("output"):
                    meta = {"step": n, "t": t, "h": h, "good": good, "h_prev": state.h_prev,
                            "ranks": comm.size, "dofs": dofs,
                            "scene": _comparable(scene.raw),
                            "stats": {**stats, "reasons": dict(stats["reasons"])}}
                    checkpoints.write(meta, state)
                    write_summary(out / "summary.json",
                                  _summary("running", locals_for_summary()), comm)
    except KeyboardInterrupt:
        status = "interrupted"
        raise
    except BaseException:
        status = "error"
        raise
    finally:
        bar.close()
        steplog.close()
        writer.close()
        summary = _summary(status, locals_for_summary())
        write_summary(out / "summary.json", summary, comm)
    fields(state.u, state.v)
    return RunResult(status, summary, steplog.rows, problem.u)


def _summary(status: str, ctx: dict[str, Any]) -> dict[str, Any]:
    """Assemble ``summary.json`` from the run's state."""
    scene, stats, timers = ctx["scene"], ctx["stats"], ctx["timers"]
    wall = dict(timers.totals)
    nls = ctx["nls"]
    for k in ("mesh", "compile", "solve", "output", *ASSEMBLY_PHASES):
        wall.setdefault(k, 0.0)
    wall["assemble"] = sum(wall[k] for k in ASSEMBLY_PHASES)
    # solve: the step solves outside assembly (linear solves, vector work, Python)
    wall["solve"] = max(0.0, wall["solve"] - wall["assemble"])
    wall["linear_solve"] = 0.0 if nls is None else nls.linear_solve_s
    wall["pc_setup"] = 0.0 if nls is None else nls.pc_setup_s
    wall["total"] = time.perf_counter() - ctx["t_start"]
    probes = ctx["probes"]
    return {
        "scene": {"path": scene.path, **scene.raw},
        "versions": versions(ctx["comm"]),
        "status": status,
        "cells": ctx["cells"],
        "dofs": ctx["dofs"],
        "steps": ctx["n"],
        "t": ctx["t"],
        "t_end": scene.time.end,
        "dt": scene.time.dt,
        "integrator": scene.time.integrator,
        "degree": scene.discretization.degree,
        "mass": scene.discretization.mass,
        "quadrature_degree": ctx["problem"].quadrature_degree,
        "cutbacks": stats["cutbacks"],
        "solver": None if nls is None else {
            "prefix": nls.prefix, "preset": scene.solver.preset,
            "resolved_preset": nls.preset, "merit": ctx["merit"],
            "options": nls.options, "reasons": dict(stats["reasons"]),
            "failed_attempt_its": stats["failed_its"], "shortened_directions": nls.shortened,
            "reversed_directions": nls.reversed, "evaluations": dict(nls.evaluations)},
        "wall_s": wall,
        "newton_its": iteration_stats(stats["newton"]),
        "ksp_its": iteration_stats(stats["krylov"]),
        "probes": {name: [float(c) for c in ctx["probe_values"][i]]
                   for i, name in enumerate(probes.names)},
        "files": _files(scene, ctx["writer"]),
    }


def _files(scene: Scene, writer: FieldWriter) -> dict[str, Any]:
    """What the field files hold (``summary.json``: ``files``)."""
    if not scene.output.xdmf:
        return {"xdmf": None, "vtx": None}
    degree = scene.discretization.degree
    return {
        "xdmf": "displacement.xdmf",
        "xdmf_fields": "P1" if degree == 1 else f"P1 interpolants of the P{degree} fields",
        "vtx": None if writer.vtx_path is None else writer.vtx_path.name,
    }


def check_mesh(parts: dict[str, Any], comm: MPI.Comm = MPI.COMM_WORLD) -> tuple[list[str], str]:
    """Build a scene's mesh and check what the scene asks of it, without running.

    Args:
        parts: the valid parts of a scene (:func:`solver.scene.scene_problems`): ``mesh``
            and, where valid, ``dirichlet``, ``traction`` and ``output``.
        comm: the communicator the mesh is built on.

    Returns:
        ``(problems, summary)``: one message per missing group (Dirichlet and traction
        conditions) or probe outside the mesh, and a one-line description of the mesh.
    """
    try:
        mesh_data = meshes.from_spec(parts["mesh"], comm)
    except meshes.MeshError as err:
        return [str(err)], ""
    problems = []
    named: list[tuple[str, str]] = [(f"dirichlet[{i}]", d.group)
                                    for i, d in enumerate(parts.get("dirichlet", ()))]
    named += [(f"traction[{i}]", t.group) for i, t in enumerate(parts.get("traction", ()))]
    for where, group in named:
        try:
            mesh_data.facets(group)
        except meshes.MeshError as err:
            problems.append(f"{where}: {err}")
    if "output" in parts:
        try:
            Probes(mesh_data.mesh, parts["output"].probes)
        except ValueError as err:
            problems.append(str(err))
    mesh = mesh_data.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    vertices = mesh.topology.index_map(0).size_global
    groups = ", ".join(sorted(mesh_data.groups))
    return problems, f"{cells} cells, {vertices} vertices, groups: {groups}"
