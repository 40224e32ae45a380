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
from dataclasses import dataclass, field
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
from solver.model import TermModel
from solver.nonlinear import linesearch
from solver.nonlinear.solve_result import CONVERGED_ROUNDOFF, SolveResult
from solver.physics import motion
from solver.physics.diagnostics import Diagnostics, bounding_box
from solver.physics.network import (
    barycentric_cells,
    boundary_triangles,
    lumped_masses,
    spring_network,
    triangle_areas,
)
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
    NodalTerm,
    SparseSum,
    SpringDamping,
    SpringEnergy,
    Springs,
    SpringSurface,
    SpringTerm,
)
from solver.physics.terms import Report, Step, Terms

__all__ = ["MassSpringModel", "NetworkSetup", "fixed_dofs"]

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


Constraint = tuple[Any, np.ndarray, np.ndarray, np.ndarray]
"""A Dirichlet group on the network: its record, nodes, components and dofs."""


@dataclass(frozen=True)
class NetworkSetup:
    """What a scene adds to a spring network, all of it known before the model is made.

    Attributes:
        force: the nodal forces ``(n, 3)`` (gravity, tractions); ``None``: none.
        constraints: the Dirichlet groups (:data:`Constraint`).
        reaction_groups: their reaction columns.
        damping: the dashpots' coefficient ``c`` (N s/m) along every spring (0: none).
        probes: per probe, the vertices of a containing tetrahedron and their weights.
        tets: the mesh's tetrahedra (the XDMF cells).
        terms: the contact terms (obstacles, the surface with itself).
        contact: the obstacles' contact points (their assembly time goes into the summary).
        lagging: refreshes of the lagged terms per step, and their tolerance.
    """

    force: np.ndarray | None = None
    constraints: Sequence[Constraint] = ()
    reaction_groups: Sequence[ReactionGroup] = ()
    damping: float = 0.0
    probes: Sequence[tuple[np.ndarray, np.ndarray]] = ()
    tets: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), dtype=np.int64))
    terms: Sequence[NodalTerm] = ()
    contact: Any = None
    lagging: tuple[int, float] = (0, 0.0)


def fixed_dofs(constraints: Sequence[Constraint], n: int) -> np.ndarray:
    """``True`` at the ``3 n`` dofs the constraints prescribe."""
    fixed = np.zeros(3 * n, dtype=bool)
    for _, _, _, dofs in constraints:
        fixed[dofs] = True
    return fixed


class MassSpringModel(TermModel[np.ndarray, SparseSum]):
    """The incremental potential ``g`` on a spring network (serial, NumPy).

    ``g(u) = w/2 sum_i m_i |u_i - y_i|^2 + sum_s E_s(X + u) (+ dashpots) - s f.u`` over the
    free dofs; the time loop's :class:`solver.timeloop.Model`, its terms on the arrays of the
    time loop's vectors (:class:`solver.model.TermModel` does what only depends on them).
    """

    def __init__(self, points: np.ndarray, springs: Springs, mass: np.ndarray,
                 setup: NetworkSetup | None = None):
        """A network of ``springs`` between ``points`` with nodal ``mass``, and ``setup``."""
        setup = setup if setup is not None else NetworkSetup()
        n = len(points)
        self.X, self.n, self.springs = points, n, springs
        self.energy = SpringEnergy(springs, n)
        self.mass, self.m3 = mass, np.repeat(mass, 3)
        self.force = np.zeros((n, 3)) if setup.force is None else setup.force
        self.constraints = list(setup.constraints)
        self.fixed = fixed_dofs(self.constraints, n)
        self.free = np.flatnonzero(~self.fixed)
        self.constrained_dofs = np.flatnonzero(self.fixed).astype(np.int32)
        self.bodies: list[tuple[np.ndarray, Any]] = []  # [[body]]: the FEM's only
        self.h, self.t, self.rtol = 0.0, 0.0, 1e-9
        self._v = np.zeros(3 * n)
        self.probes = list(setup.probes)
        self.cells, self.dofs, self.tets = len(setup.tets), 3 * n, setup.tets
        self._m3 = _vec(self.m3)
        self.springs_term = SpringTerm(self.energy, points)
        self.load = NodalLoad(self.force)
        self.damping = SpringDamping(self.energy, setup.damping) if setup.damping > 0 else None
        dashpots = [] if self.damping is None else [DashpotTerm(self.damping, points)]
        parts: Terms[np.ndarray, SparseSum] = Terms(
            [self.springs_term, self.load, NodalInertia(self.m3), *dashpots, *setup.terms])
        """The terms of ``g``: springs, loads, inertia, then dashpots and contact if any."""
        diagnostics = Diagnostics(
            MPI.COMM_SELF, _vec(points.ravel().copy()),
            lambda x, y: y.pointwiseMult(self._m3, x),
            lambda u: self.energy.value(self.X + u.getArray(readonly=True).reshape(-1, 3)),
            lambda u: -self.load.factor * float(self.force.ravel() @ u.getArray(readonly=True)),
            float(np.abs(self.force).sum()))
        reactions = Reactions(setup.reaction_groups,
                              lambda u: self.full_gradient(u).reshape(-1, 3), MPI.COMM_SELF)
        super().__init__(parts, _array, reactions, diagnostics, setup.lagging, setup.contact)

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
        H = SparseSum(3 * self.n)
        self.parts.add_hessian(u, H)
        return H.tocsr()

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

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """Set ``g`` (or the acceleration) for the step of size ``step.h`` ending at ``step.t``.

        The dashpots and the friction are frozen at ``u_n`` (every term's hook, which gets the
        step's vectors as the network's arrays).
        """
        self.t, self.h = step.t, step.h
        self.parts.begin_step(step.map(lambda v: v.getArray(readonly=True).copy()))
        if step.v_start is not None:
            self._v = step.v_start.array  # a view: the state's velocity as it goes

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Write the step's prescribed values into ``x``."""
        _prescribed(self, x.array, self.t, self.load.factor)

    def model_summary(self, preset: str, reasons: dict[str, int], failed_its: int) -> Report:
        """The method, where it is computed and its size; no PETSc solver."""
        return {"method": "mass-spring", "computed_on": "rank 0",
                "springs": len(self.springs.k), "solver": None}

    def guess_ops(self) -> _ArrayOps:
        """The first guess's operations on the network's arrays."""
        return _ArrayOps(self)

    def solve_once(self, x: PETSc.Vec) -> SolveResult:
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

    def probe_values(self, u: PETSc.Vec) -> np.ndarray:
        """The displacement at the probes (barycentric interpolation)."""
        nodal = u.getArray(readonly=True).reshape(-1, 3)
        return np.array([w @ nodal[verts] for verts, w in self.probes]).reshape(-1, 3)

    def field_writer(self, path: Path, degree: int, enabled: bool, append: bool,
                     fields: Sequence[str] = ("displacement", "velocity")) -> VertexFieldWriter:
        """The XDMF writer of the nodal ``(u, v)`` (``fields``: both or one)."""
        return VertexFieldWriter(path, self.X, self.tets, enabled, append=append, fields=fields)


def _obstacle_contact(scene: Any, raw: RawMesh, fixed: np.ndarray) -> tuple[Any, Any]:
    """The scene's obstacles in contact with the boundary vertices: the points and the term.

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
    area = triangle_areas(raw.points, tri)
    n = len(raw.points)
    weights = np.bincount(tri.ravel(), weights=np.repeat(area / 3, 3), minlength=n)
    settings, info = contact.settings_for(scene.contact, scene.material.youngs_modulus,
                                          scene.obstacles, bounding_box(raw.points, MPI.COMM_SELF))
    nodes = np.flatnonzero(weights > 0)
    points = contact.ContactPoints(raw.points[nodes], weights[nodes], scene.obstacles, settings)
    points.check_outside(points.X)
    free = (~fixed).reshape(-1, 3)[nodes]
    term = NodalPoints(points, contact.contact_parts(points), n, nodes, free.astype(float), info)
    return points, term


def _loads(scene: Any, raw: RawMesh, mass: np.ndarray) -> np.ndarray:
    """The nodal forces ``(n, 3)``: gravity ``m_i g``, tractions ``t A / 3`` a vertex."""
    force = np.zeros((len(raw.points), 3))
    if scene.gravity is not None:
        force += mass[:, None] * np.asarray(scene.gravity)
    for t in scene.traction:
        raw.facet_vertices(t.group)
        tri = raw.facets[t.group]
        area = triangle_areas(raw.points, tri)
        np.add.at(force, tri.ravel(), np.repeat(area / 3, 3)[:, None] * t.value)
    return force


def _constraints(scene: Any, raw: RawMesh) -> list[Constraint]:
    """The Dirichlet groups of ``scene`` on ``raw``."""
    out = []
    for d in scene.dirichlet:
        nodes = raw.facet_vertices(d.group)
        comps = (0, 1, 2) if d.rotation is not None else d.components
        dofs = (3 * nodes[:, None] + np.asarray(comps)[None, :]).ravel()
        out.append((d, nodes, np.asarray(comps), dofs))
    return out


def _reaction_groups(constraints: Sequence[Constraint], specs: Any,
                     raw: RawMesh) -> list[ReactionGroup]:
    """The reaction columns of the Dirichlet groups (:mod:`solver.physics.reactions`)."""
    names = group_names(specs)
    found = [np.concatenate([dofs for d, _, _, dofs in constraints if d.group == name])
             for name in names]
    groups = []
    for name, mine in zip(names, disjoint(found, 3 * len(raw.points)), strict=True):
        centre = rotation_centre(specs, name)
        if centre is None:
            x = raw.points[raw.facets[name]]
            area = triangle_areas(raw.points, raw.facets[name])
            centre = (area[:, None] * x.mean(axis=1)).sum(axis=0) / area.sum()
        groups.append(ReactionGroup(name, mine, raw.points[mine // 3], centre))
    return groups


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
    """:meth:`MassSpringModel.from_scene`: every part built first, then the model."""
    m = scene.material
    mass = lumped_masses(raw.points, raw.tets, m.density)
    constraints = _constraints(scene, raw)
    fixed = fixed_dofs(constraints, len(raw.points))
    names = list(scene.output.probes)
    points = np.array([scene.output.probes[k] for k in names]).reshape(-1, 3)
    terms: list[NodalTerm] = []
    obstacles = None
    if scene.obstacles:
        obstacles, term = _obstacle_contact(scene, raw, fixed)
        terms.append(term)
    if scene.contact.self:
        terms += _surface_contact(scene, raw, fixed)
    spec = scene.contact
    setup = NetworkSetup(
        force=_loads(scene, raw, mass), constraints=constraints,
        reaction_groups=_reaction_groups(constraints, scene.dirichlet, raw),
        damping=scene.discretization.spring_damping,
        probes=barycentric_cells(raw.points, raw.tets, points, names) if names else (),
        tets=raw.tets, terms=terms, contact=obstacles,
        lagging=(spec.friction_iterations, spec.friction_tolerance) if terms else (0, 0.0))
    return cls(raw.points, spring_network(raw.points, raw.tets, m.youngs_modulus), mass, setup)


def _surface_contact(scene: Any, raw: RawMesh, fixed: np.ndarray) -> list[NodalTerm]:
    """The boundary touching itself (``[contact] self``): the FEM's barrier and friction.

    :class:`solver.contact.surface.SurfaceContact` on the network's boundary triangles
    (:class:`solver.physics.spring_terms.SpringSurface`), ``d_hat`` and ``kappa d_hat`` by the
    obstacles' rule.

    Raises:
        SurfaceIntersects: if the surface intersects or touches itself at the start.
    """
    from solver.contact.surface import SurfaceContact
    from solver.contact.surface_checks import check_start
    from solver.contact.surface_friction import SurfaceFriction

    spec = scene.contact
    settings, info = contact.settings_for(spec, scene.material.youngs_modulus, (),
                                          bounding_box(raw.points, MPI.COMM_SELF))
    surface = SpringSurface(raw.points, boundary_triangles(raw.tets), fixed)
    term: SurfaceContact[np.ndarray, SparseSum] = SurfaceContact(
        surface, settings.distance, settings.stiffness * settings.distance,
        info={"stiffness_rule": f"{info['stiffness_rule']}, times d_hat"})
    check_start(term, np.zeros(3 * len(raw.points)))
    if spec.self_friction > 0:
        return [term, SurfaceFriction(term, spec.self_friction, settings.friction_velocity)]
    return [term]


def _array(x: PETSc.Vec) -> np.ndarray:
    """The network's terms work on the local array of a time-loop vector (a view)."""
    return np.asarray(x.array)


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
