"""The mass-spring reference discretisation, on the same gmsh meshes as the FEM.

Nodes are the mesh vertices with the lumped P1 masses ``m_i = rho sum_{e ∋ i} V_e / 4`` (the
FEM's lumped P1 mass); springs are the mesh edges with the rest lengths of the reference
configuration and the energy

    E_ij = k_ij / 2 (|x_j - x_i| - l0_ij)^2,    k_ij = E sum_{e ∋ ij} V_e / l0_ij^2,

(optionally with dashpots along the springs, ``[discretization] spring_damping = c``), with
the volume-over-squared-length rule of Van Gelder (1998, "Approximate simulation of elastic
membranes by triangulated spring meshes", J. Graphics Tools 3(2), in its three-dimensional
form). For a mesh whose edge directions are isotropically distributed this reproduces Young's
modulus in uniaxial stress. Known limits: a central-force network obeys the Cauchy relation
``lambda = mu``, so its Poisson ratio is 1/4 whatever ``nu`` the scene gives (Golec et al.
2019); real meshes are not isotropic, so the effective modulus depends on the mesh; bending and
shear are only approximated. Gravity and tractions are nodal forces (``m_i g``; ``t A / 3`` per
vertex of each loaded triangle).

The model satisfies the time loop's :class:`solver.timeloop.Model` protocol, so it runs
through the same loop as the FEM (integrators, cutbacks, checkpoints, output); the implicit
schemes minimise the same incremental potential with :func:`solver.nonlinear.linesearch.newton`
(Newton with the energy line search, the seed's Algorithm 2): the exact Hessian's direction where it
descends, else that of the Hessian made positive semi-definite by clamping the springs'
compressive term ``(1 - l0/l)`` at zero. Assembly is vectorised NumPy/SciPy (no Python loop
over springs or vertices); the model is serial (under ``mpirun`` rank 0 computes it).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from solver.contact import rigid as contact
from solver.io.xdmf import VertexFieldWriter
from solver.mesh.gmsh_sources import RawMesh
from solver.nonlinear import linesearch
from solver.nonlinear.solve_result import CONVERGED_ROUNDOFF, SolveResult
from solver.physics import motion
from solver.physics.diagnostics import Diagnostics, bounding_box
from solver.physics.reactions import (
    ReactionGroup,
    Reactions,
    disjoint,
    group_names,
    rotation_centre,
)
from solver.physics.spring_terms import (
    DashpotTerm,
    NodalInertia,
    NodalLoad,
    NodalPoints,
    SpringDamping,
    SpringEnergy,
    Springs,
    SpringSurface,
    SpringTerm,
)
from solver.physics.terms import Step, Terms, free_first_guess, solve_lagged

__all__ = ["MassSpringModel", "barycentric_cells", "boundary_triangles", "lumped_masses",
           "spring_network", "tet_volumes"]

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return ``|det(x1 - x0, x2 - x0, x3 - x0)| / 6`` per tetrahedron."""
    x = points[tets]
    return np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0


def spring_network(points: np.ndarray, tets: np.ndarray, youngs_modulus: float) -> Springs:
    """Return the edges of ``tets`` as springs with ``k = E sum_e V_e / l0^2``."""
    pairs = np.sort(tets[:, _EDGES].reshape(-1, 2), axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    volume = np.bincount(inverse.ravel(), weights=np.repeat(tet_volumes(points, tets), 6),
                         minlength=len(edges))
    rest = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    return Springs(edges[:, 0], edges[:, 1], rest, youngs_modulus * volume / rest**2)


def lumped_masses(points: np.ndarray, tets: np.ndarray, density: float) -> np.ndarray:
    """Return ``m_i = rho sum_{e ∋ i} V_e / 4``."""
    return np.bincount(tets.ravel(), weights=np.repeat(density * tet_volumes(points, tets) / 4, 4),
                       minlength=len(points))


def boundary_triangles(tets: np.ndarray) -> np.ndarray:
    """The faces of ``tets`` that belong to one tetrahedron only (the boundary)."""
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]],
                            tets[:, [1, 2, 3]]])
    key = np.sort(faces, axis=1)
    _, index, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    return np.asarray(faces[index[counts == 1]])


def barycentric_cells(points: np.ndarray, tets: np.ndarray, probes: np.ndarray,
                      names: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return, per probe, the vertices of a containing tetrahedron and the weights."""
    x = points[tets]
    T = np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1))
    Tinv = np.linalg.inv(T)
    out = []
    for name, p in zip(names, probes, strict=True):
        lam = np.einsum("mij,mj->mi", Tinv, p - x[:, 0])
        weights = np.column_stack([1.0 - lam.sum(axis=1), lam])
        inside = np.flatnonzero(weights.min(axis=1) >= -1e-10)
        if len(inside) == 0:
            raise ValueError(f"output.probes: {name} lie(s) outside the mesh (at {list(p)})")
        out.append((tets[inside[0]], weights[inside[0]]))
    return out


_REASONS = {
    "tolerance": int(PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE),
    "roundoff": CONVERGED_ROUNDOFF,
    "polished": CONVERGED_ROUNDOFF,
    "max_it": int(PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT),
    "line_search": int(PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH),
}
"""The SNES reason each end of :func:`solver.nonlinear.linesearch.newton` is reported as."""


def _vec(arr: np.ndarray) -> PETSc.Vec:
    return PETSc.Vec().createWithArray(arr, comm=PETSc.COMM_SELF)


class MassSpringModel:
    """The incremental potential ``g`` on a spring network (serial, NumPy).

    ``g(u) = w/2 sum_i m_i |u_i - y_i|^2 + sum_s E_s(X + u) (+ dashpots) - s f.u`` over the
    free dofs; the time loop's :class:`solver.timeloop.Model`.
    """

    def __init__(self, points: np.ndarray, springs: Springs, mass: np.ndarray):
        """A network of ``springs`` between ``points`` with nodal ``mass``; no loads, no BCs."""
        n = len(points)
        self.X, self.n, self.springs = points, n, springs
        self.energy = SpringEnergy(springs, n)
        self.mass, self.m3 = mass, np.repeat(mass, 3)
        self.force = np.zeros((n, 3))
        self.constraints: list[tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = []
        self.fixed, self.free = np.zeros(3 * n, dtype=bool), np.arange(3 * n)
        self.constrained_dofs = np.zeros(0, dtype=np.int32)
        self.damping: SpringDamping | None = None
        self.reactions = Reactions.none()
        self.bodies: list[tuple[np.ndarray, Any]] = []  # [[body]]: the FEM's only
        self.h, self.t, self.rtol = 0.0, 0.0, 1e-9
        self.lagging = (0, 0.0)  # refreshes of lagged terms per step, their tolerance
        self._v = np.zeros(3 * n)
        self.probes: list[tuple[np.ndarray, np.ndarray]] = []
        self.contact: contact.ContactPoints | None = None
        self.cells, self.dofs, self.tets = 0, 3 * n, np.zeros((0, 4), dtype=np.int64)
        self.comm = MPI.COMM_SELF
        self._m3 = _vec(self.m3)
        self.springs_term = SpringTerm(self.energy, points)
        self.load = NodalLoad(self.force)
        self.inertia = NodalInertia(self.m3)
        self.parts = Terms([self.springs_term, self.load, self.inertia])
        """The terms of ``g``: springs, loads, inertia, then dashpots and contact if any."""
        self.diagnostics = Diagnostics(
            self.comm, _vec(points.ravel().copy()), lambda x, y: y.pointwiseMult(self._m3, x),
            lambda u: self.energy.value(self.X + u.getArray(readonly=True).reshape(-1, 3)),
            lambda u: -self.load.factor * float(self.force.ravel() @ u.getArray(readonly=True)),
            0.0)

    def set_damping(self, c: float) -> None:
        """Add dashpots of coefficient ``c`` (N s/m) along every spring (0: none)."""
        if c > 0.0:
            self.damping = SpringDamping(self.energy, c)
            self.parts.add(DashpotTerm(self.damping, self.X))

    @classmethod
    def from_scene(cls, scene: Any, raw: RawMesh) -> MassSpringModel:
        """The network, masses, loads, Dirichlet groups and probes of ``scene`` on ``raw``."""
        return _from_scene(cls, scene, raw)

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """The terms of ``g(u)`` by name (:meth:`solver.physics.terms.Terms.values`)."""
        return self.parts.values(u)

    def objective(self, u: np.ndarray) -> float:
        """Return ``g(u)``."""
        return sum(self.terms(u).values())

    def full_gradient(self, u: np.ndarray) -> np.ndarray:
        """Return ``dg/du`` (flat, every dof)."""
        g = np.zeros(3 * self.n)
        self.parts.add_gradient(u, g)
        return g

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """Return ``dg/du`` on the free dofs."""
        return self.full_gradient(u)[self.free]

    def hessian(self, u: np.ndarray, clamp: bool = True) -> scipy.sparse.csr_matrix:
        """Return ``d2g/du2``; ``clamp``: the springs' compressive part dropped (PSD)."""
        self.springs_term.clamp = clamp
        mats: list[Any] = []
        self.parts.add_hessian(u, mats)
        H = mats[0]
        for M in mats[1:]:
            H = H + M
        return H

    @property
    def limits_steps(self) -> bool:
        """Whether a term filters steps (contact)."""
        return self.parts.limits_steps

    def max_step(self, u: np.ndarray, step: np.ndarray) -> float:
        """The terms' largest fraction of ``step`` (free dofs); 1 without a step filter."""
        if not self.limits_steps:
            return 1.0
        dx = np.zeros(3 * self.n)
        dx[self.free] = step
        return self.parts.max_step(u, dx)

    def direction(self, u: np.ndarray, grad: np.ndarray) -> np.ndarray:
        """The Newton direction on the free dofs.

        The exact Hessian's where it descends (quadratic convergence; the mass term usually
        keeps it positive definite), else the clamped (positive semi-definite) Hessian's.
        """
        free = self.free
        for clamp in (False, True):
            H = self.hessian(u, clamp=clamp)[free][:, free]
            du = scipy.sparse.linalg.spsolve(H.tocsc(), -grad)
            if np.all(np.isfinite(du)) and float(grad @ du) < 0.0:
                break
        return np.asarray(du)

    def moved(self, u: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Return ``u`` with ``step`` added to the free dofs."""
        out = u.copy()
        out[self.free] = u[self.free] + step
        return out

    # -- the time loop's Model ----------------------------------------------------------------

    def new_vector(self) -> PETSc.Vec:
        """A zero vector of the ``3 n`` nodal dofs."""
        return _vec(np.zeros(3 * self.n))

    def begin_step(self, step: Step) -> None:
        """Set ``g`` (or the acceleration) for the step of size ``step.h`` ending at ``step.t``.

        The dashpots and the friction are frozen at ``u_n`` (every term's hook).
        """
        self.t, self.h = step.t, step.h
        self.parts.begin_step(step)
        self._v = step.v_start.array

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Write the step's prescribed values into ``x``."""
        _prescribed(self, x.array, self.t, self.load.factor)

    def finite_energy(self, x: PETSc.Vec) -> bool:
        """Springs are defined everywhere; a term (contact) may not be."""
        return not self.parts.can_be_infinite or bool(np.isfinite(self.objective(x.array)))

    def safe_start(self, u: PETSc.Vec, x: PETSc.Vec) -> bool:
        """``x`` on a free path from ``u``: :func:`solver.physics.terms.free_first_guess`."""
        return not self.limits_steps or free_first_guess(self.parts, u.array, x.array,
                                                         _ArrayOps(self))

    def repair(self, x: PETSc.Vec) -> None:
        """Move ``x`` to where every term is defined (contact points out of obstacles)."""
        self.parts.repair(x.array)

    def term_columns(self, u: PETSc.Vec) -> dict[str, float]:
        """The terms' ``steps.csv`` columns of ``u``, then the reactions'."""
        x = u.getArray(readonly=True)
        return {**self.parts.columns(x), **self.reactions.columns(x, x.reshape(-1, 3))}

    def column_names(self) -> list[str]:
        """The terms' ``steps.csv`` column names, then the reactions'."""
        return self.parts.column_names() + self.reactions.column_names()

    def term_summary(self) -> dict[str, Any]:
        """The terms' parts of ``summary.json``."""
        return self.parts.summary()

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x`` (again after each lagging refresh)."""
        return solve_lagged(lambda: self._newton(x), self.parts, x.array,
                            *self.lagging)

    def _newton(self, x: PETSc.Vec) -> SolveResult:
        """:func:`solver.nonlinear.linesearch.newton` from ``x``: one direct solve per iteration."""
        t0 = time.perf_counter()
        out = linesearch.newton(self, x.array, rtol=self.rtol)
        return SolveResult(_REASONS[out.stop], out.iterations, out.iterations,
                           time.perf_counter() - t0)

    def acceleration(self, u: PETSc.Vec, a: PETSc.Vec) -> None:
        """``a = M^{-1} (s f - dE + dashpot forces)``, zero on constrained dofs."""
        x = self.X + u.getArray(readonly=True).reshape(-1, 3)
        f = self.load.factor * self.force.ravel() - self.energy.gradient(x).ravel()
        if self.damping is not None:
            f += self.damping.force(x, self._v.reshape(-1, 3)).ravel()
        acc = f / self.m3
        acc[self.fixed] = 0.0
        a.setArray(acc)

    def all_finite(self, vecs: list[PETSc.Vec]) -> bool:
        """True if every entry is finite."""
        return all(bool(np.isfinite(v.getArray(readonly=True)).all()) for v in vecs)

    def energies(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """The energy, momentum and centre-of-mass columns of ``(u, v)``."""
        return self.diagnostics.record(u, v)

    def reference_energy(self, first: dict[str, float]) -> float:
        """``E_ref = K_0 + |Psi_0| + ||f||_1 * diameter``."""
        return self.diagnostics.reference_energy(first)

    def probe_values(self, u: PETSc.Vec) -> np.ndarray:
        """The displacement at the probes (barycentric interpolation)."""
        nodal = u.getArray(readonly=True).reshape(-1, 3)
        return np.array([w @ nodal[verts] for verts, w in self.probes]).reshape(-1, 3)

    def field_writer(self, path: Path, degree: int, enabled: bool, append: bool,
                     fields: Sequence[str] = ("displacement", "velocity")) -> VertexFieldWriter:
        """The XDMF writer of the nodal ``(u, v)`` (``fields``: both or one)."""
        return VertexFieldWriter(path, self.X, self.tets, enabled, append=append, fields=fields)


def _set_contact(model: MassSpringModel, scene: Any, raw: RawMesh) -> None:
    """Put the scene's obstacles in contact with the boundary vertices.

    A vertex's area weight is a third of each adjacent triangle of the contact groups (or
    of the whole boundary).
    """
    spec = scene.contact
    if spec.groups:
        for group in spec.groups:
            try:
                raw.facet_vertices(group)
            except ValueError as err:
                raise ValueError(f"contact.groups: {err}") from None
        tri = np.concatenate([raw.facets[g] for g in spec.groups])
    else:
        tri = boundary_triangles(raw.tets)
    x = model.X[tri]
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    weights = np.bincount(tri.ravel(), weights=np.repeat(area / 3, 3), minlength=model.n)
    settings, info = contact.settings_for(scene.contact, scene.material.youngs_modulus,
                                          scene.obstacles, bounding_box(model.X, MPI.COMM_SELF))
    nodes = np.flatnonzero(weights > 0)
    points = contact.ContactPoints(model.X[nodes], weights[nodes], scene.obstacles, settings)
    points.check_outside(points.X)
    model.contact = points
    free = (~model.fixed).reshape(-1, 3)[nodes]
    term = NodalPoints(points, contact.contact_parts(points), model.n, nodes, free.astype(float))
    term.info = info
    model.parts.add(term)
    model.lagging = (scene.contact.friction_iterations, scene.contact.friction_tolerance)


def _loads_and_constraints(model: MassSpringModel, scene: Any, raw: RawMesh) -> None:
    """The nodal loads and the Dirichlet groups of ``scene`` on ``raw``."""
    n = model.n
    if scene.gravity is not None:
        model.force += model.mass[:, None] * np.asarray(scene.gravity)
    for t in scene.traction:
        raw.facet_vertices(t.group)
        tri = raw.facets[t.group]
        x = raw.points[tri]
        area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
        np.add.at(model.force, tri.ravel(), np.repeat(area / 3, 3)[:, None] * t.value)
    fixed = np.zeros(3 * n, dtype=bool)
    for d in scene.dirichlet:
        nodes = raw.facet_vertices(d.group)
        comps = (0, 1, 2) if d.rotation is not None else d.components
        dofs = (3 * nodes[:, None] + np.asarray(comps)[None, :]).ravel()
        fixed[dofs] = True
        model.constraints.append((d, nodes, np.asarray(comps), dofs))
    model.fixed = fixed
    model.free = np.flatnonzero(~fixed)
    model.constrained_dofs = np.flatnonzero(fixed).astype(np.int32)
    model.diagnostics.load_norm1 = float(np.abs(model.force).sum())
    model.reactions = _reactions(model, scene.dirichlet, raw)


def _reactions(model: MassSpringModel, specs: Any, raw: RawMesh) -> Reactions:
    """The reaction columns of the Dirichlet groups (:mod:`solver.physics.reactions`)."""
    names = group_names(specs)
    found = [np.concatenate([dofs for d, _, _, dofs in model.constraints if d.group == name])
             for name in names]
    groups = []
    for name, mine in zip(names, disjoint(found, 3 * model.n), strict=True):
        centre = rotation_centre(specs, name)
        if centre is None:
            x = raw.points[raw.facets[name]]
            area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
            centre = (area[:, None] * x.mean(axis=1)).sum(axis=0) / area.sum()
        groups.append(ReactionGroup(name, mine, model.X[mine // 3], centre))
    return Reactions(groups, lambda u: model.full_gradient(u).reshape(-1, 3), MPI.COMM_SELF)


def _prescribed(model: MassSpringModel, u: np.ndarray, t: float, factor: float) -> None:
    """Write the Dirichlet values at time ``t`` into the displacement ``u`` (flat)."""
    for d, nodes, comps, dofs in model.constraints:
        if d.rotation is not None:
            rot = d.rotation
            u[dofs] = motion.rotation_displacement(model.X[nodes], rot.axis, rot.center,
                                                       rot.rate * t).ravel()
        else:
            value = factor * motion.ramp_factor(t, d.ramp) * np.asarray(
                d.displacement)[comps]
            u[dofs] = np.tile(value, len(nodes))


def _from_scene(cls: type[MassSpringModel], scene: Any, raw: RawMesh) -> MassSpringModel:
    """:meth:`MassSpringModel.from_scene`."""
    m = scene.material
    model = cls(raw.points, spring_network(raw.points, raw.tets, m.youngs_modulus),
                lumped_masses(raw.points, raw.tets, m.density))
    _loads_and_constraints(model, scene, raw)
    model.set_damping(scene.discretization.spring_damping)
    names = list(scene.output.probes)
    points = np.array([scene.output.probes[k] for k in names]).reshape(-1, 3)
    model.probes = barycentric_cells(raw.points, raw.tets, points, names) if names else []
    model.cells, model.tets = len(raw.tets), raw.tets
    if scene.obstacles:
        _set_contact(model, scene, raw)
    if scene.contact.self:
        _set_surface_contact(model, scene)
    return model


def _set_surface_contact(model: MassSpringModel, scene: Any) -> None:
    """The boundary touching itself (``[contact] self``): the FEM's barrier and friction.

    :class:`solver.contact.surface.SurfaceContact` on the network's boundary triangles
    (:class:`solver.physics.spring_terms.SpringSurface`), ``d_hat`` and ``kappa d_hat`` by the
    obstacles' rule.

    Raises:
        SurfaceIntersects: if the surface intersects or touches itself at the start.
    """
    from solver.contact.surface import SurfaceContact, SurfaceFriction
    from solver.contact.surface_checks import check_start

    spec = scene.contact
    settings, info = contact.settings_for(spec, scene.material.youngs_modulus, (),
                                          bounding_box(model.X, MPI.COMM_SELF))
    surface = SpringSurface(model.X, boundary_triangles(model.tets), model.fixed)
    term = SurfaceContact(surface, settings.distance, settings.stiffness * settings.distance)
    term.info = {"stiffness_rule": f"{info['stiffness_rule']}, times d_hat"}
    check_start(term, np.zeros(3 * model.n))
    model.parts.add(term)
    if spec.self_friction > 0:
        model.parts.add(SurfaceFriction(term, spec.self_friction, settings.friction_velocity))
    model.lagging = (spec.friction_iterations, spec.friction_tolerance)


class _ArrayOps:
    """:class:`solver.physics.terms.GuessOps` on the network's flat displacement arrays."""

    def __init__(self, model: MassSpringModel):
        self._model = model

    def minus(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """``a - b``."""
        return a - b

    def prescribed(self, u: np.ndarray) -> np.ndarray:
        """``u`` with the step's prescribed values."""
        x = u.copy()
        _prescribed(self._model, x, self._model.t, self._model.load.factor)
        return x

    def blend(self, x: np.ndarray, base: np.ndarray, a: float) -> None:
        """``x = base + a (x - base)``."""
        x[:] = base + a * (x - base)

# -- the energy (solver.nonlinear.linesearch.Energy) ----------------------------------------------
