"""The incremental potential of one time step, as a sum of the energy terms a scene declares.

For the unknown displacement vector ``x`` (a PETSc Vec of the P1/P2 coefficients),

    g(x) = w/2 (x - y)^T M (x - y) + Psi(x) - s f . x  (+ the added terms),

where ``Psi(x) = int psi(F(u)) dx`` is the elastic energy (UFL), ``M`` the consistent or lumped
mass matrix, ``w`` the integrator's inertia weight (``1/h^2`` for implicit Euler, 0 for a
quasi-static solve), ``y`` the predictor, ``f`` the external load vector (gravity ``M g`` and
tractions ``int t.v ds``, each present only if the scene declares it) and ``s`` a load factor.
:class:`Problem` gives value, gradient and Hessian of ``g`` for the nonlinear solver; the
Dirichlet rows are handled the dolfinx way (identity rows, residual ``x - x_D``). Terms a
scene declares beyond these (contact, friction, damping) are added with :meth:`Problem.add_term`
as :data:`solver.physics.fem_terms.DofTerm` parts; inertia, elasticity and loads are terms too
(:mod:`solver.physics.fem_terms`), and :class:`solver.physics.terms.Terms` is their one sum.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.mesh
import numpy as np
import ufl

from solver import _compat
from solver.mesh.distribute import MeshData
from solver.physics import motion
from solver.physics.fem_terms import (
    ConsistentMass,
    DofTerm,
    ElasticTerm,
    InertiaTerm,
    LoadTerm,
    LumpedMass,
    assemble_scalar,
    assembled_vector,
    copy_into,
    elastic_forms,
    quiet_form_builds,
)
from solver.physics.materials import (
    Material,
    default_quadrature_degree,
    parameters,
    with_parameters,
)
from solver.physics.terms import Step, Terms

__all__ = ["Body", "ConsistentMass", "Loads", "LumpedMass", "Problem", "rigid_body_modes"]


@dataclass(frozen=True)
class Body:
    """A region of the mesh with its own material: its local cells, material and density."""

    cells: np.ndarray
    material: Material
    density: float


def _regions(mesh: Any, bodies: Sequence[Body], density: float
             ) -> tuple[list[tuple[Material, int]], Any, Any]:
    """The bodies' ``(material, marker)`` pairs, the cell markers and the density.

    Marker 0 is the cells of ``[material]``, ``k`` those of the ``k``-th body; the density is
    a cell-wise (DG0) function.
    """
    tdim = mesh.topology.dim
    n = mesh.topology.index_map(tdim).size_local + mesh.topology.index_map(tdim).num_ghosts
    marker = np.zeros(n, dtype=np.int32)
    rho_cells = np.full(n, float(density))
    regions = []
    for k, body in enumerate(bodies, start=1):
        marker[body.cells] = k
        rho_cells[body.cells] = body.density
        values = parameters(body.material)
        consts = {name: _constant(mesh, v) for name, v in values.items()}
        regions.append((with_parameters(body.material, **consts), k))
    markers = dolfinx.mesh.meshtags(mesh, tdim, np.arange(n, dtype=np.int32), marker)
    Q = _compat.function_space(mesh, "DG", 0)
    rho = dolfinx.fem.Function(Q)
    rho.x.array[_compat.cell_dofs(Q)[:, 0]] = rho_cells
    return regions, markers, rho


@dataclass(frozen=True)
class Loads:
    """The declared loads: gravity (an acceleration) and tractions ``(facet group, value)``."""

    gravity: tuple[float, float, float] | None = None
    traction: tuple[tuple[str, tuple[float, float, float]], ...] = ()


class Problem:
    """Value, gradient and Hessian of the incremental potential ``g`` on one mesh.

    Args:
        mesh_data: the mesh with its named groups.
        material: the material (its parameters become ``dolfinx.fem.Constant`` values, so one
            compiled kernel serves every value).
        density: ``rho`` (also a ``Constant``).
        degree: the Lagrange degree of ``u``.
        mass: ``"consistent"`` or ``"lumped"``.
        quadrature_degree: of the elastic forms (``None``: the documented default).
        dirichlet: prescribed displacements (:class:`solver.scene.records.Dirichlet` records).
        loads: the declared loads.

    Attributes:
        V: the displacement space; ``u`` the displacement function the forms are built on.
        bcs: the Dirichlet conditions (values set by :meth:`begin_step`).
        mass: a :class:`ConsistentMass` or :class:`LumpedMass`.
        constants: the ``Constant`` of each material parameter by name, and ``density``.
    """

    def __init__(self, mesh_data: MeshData, material: Material, density: float,
                 degree: int = 1, mass: str = "consistent",
                 quadrature_degree: int | None = None, dirichlet: Sequence[Any] = (),
                 loads: Loads = Loads(), bodies: Sequence[Body] = ()):
        mesh = mesh_data.mesh
        self.comm = mesh.comm
        self.V = _compat.vector_function_space(mesh, "Lagrange", degree)
        self.u = dolfinx.fem.Function(self.V, name="displacement")
        values = parameters(material)
        self.constants = {name: _constant(mesh, v) for name, v in values.items()}
        self.constants["density"] = _constant(mesh, density)
        self.material = with_parameters(material, **{k: self.constants[k] for k in values})
        self.rho = self.constants["density"]
        everyone = [material, *(b.material for b in bodies)]
        self.quadrature_degree = (max(default_quadrature_degree(m, degree) for m in everyone)
                                  if quadrature_degree is None else quadrature_degree)
        self.regions: list[tuple[Material, int]] = []
        """The bodies' ``(material, marker)`` pairs over :attr:`markers` (none: one material)."""
        self.markers: Any = None
        if bodies:
            self.regions, self.markers, self.rho = _regions(mesh, bodies, density)
        self.forms = elastic_forms(self.u, self.material, self.quadrature_degree, self.regions,
                                   self.markers)
        self.bcs, self._bc_values = _dirichlet(self.V, mesh_data, dirichlet)
        self.constrained_dofs = _owned_bc_dofs(self.u, self.bcs)
        self.J = dolfinx.fem.petsc.create_matrix(self.forms.jacobian)
        self.mass = _mass(self.V, self.rho, self.forms.jacobian, self.bcs, self.constrained_dofs,
                          degree, mass)
        self._declared_load = _load(self.u, self.mass, mesh_data, loads)
        self._extra_loads: list[Any] = []
        self._extra_vector: PETSc.Vec | None = None
        self.nearnullspace = rigid_body_modes(self.V)
        self.degree = degree
        self.elastic = ElasticTerm(self.forms, self.u, self.bcs, self.comm,
                                   any(m.requires_positive_j for m in everyone))
        self.inertia = InertiaTerm(self.mass, _compat.petsc_vec(self.u))
        self.loads = LoadTerm(self._declared_load)
        self.parts: Terms[PETSc.Vec, PETSc.Mat] = Terms([self.elastic, self.inertia, self.loads])
        """The terms of ``g``: elastic, inertia, loads, then those of :meth:`add_term`."""
        # the explicit schemes' dPsi - s f
        self._forces: Terms[PETSc.Vec, PETSc.Mat] = Terms([self.elastic, self.loads])

    @property
    def load(self) -> PETSc.Vec | None:
        """The external load vector ``f`` (``None`` if nothing is declared)."""
        return self.loads.f

    @property
    def load_factor(self) -> float:
        """The step's load factor ``s``."""
        return self.loads.factor

    def add_term(self, term: DofTerm) -> None:
        """Add ``term`` to ``g`` (its values, gradient and Hessian join the others')."""
        self.parts.add(term)

    @property
    def limits_steps(self) -> bool:
        """Some term limits the line search's steps (the contact filter)."""
        return self.parts.limits_steps

    def max_step(self, x: PETSc.Vec, dx: PETSc.Vec) -> float:
        """The largest step fraction along ``dx`` the terms allow (1: no limit)."""
        return self.parts.max_step(x, dx)

    def add_load(self, form: Any) -> None:
        """Add the linear form ``L(v)`` to the load: ``f = f_declared + assemble(L)``.

        For loads a scene file cannot declare, e.g. the body force ``int rho b(x, t) . v dx``
        and traction ``int t(x, t) . v ds`` of a manufactured solution. ``form`` is a UFL form
        linear in ``ufl.TestFunction(problem.V)``; when it depends on ``dolfinx.fem.Constant``
        values (time), change them and call :meth:`update_loads` before each step.
        """
        with quiet_form_builds():  # (compiled after build(): its log would show)
            self._extra_loads.append(dolfinx.fem.form(form))
        if self._extra_vector is None:
            self._extra_vector = self.new_vector()
        self.update_loads()

    def update_loads(self) -> None:
        """Reassemble ``f = f_declared + sum assemble(L)`` of the forms of :meth:`add_load`."""
        f = self._extra_vector
        if f is None:
            return
        with f.localForm() as f_local:
            f_local.set(0.0)
        for form in self._extra_loads:
            dolfinx.fem.petsc.assemble_vector(f, form)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self._declared_load is not None:
            f.axpy(1.0, self._declared_load)
        self.loads.f = f

    def new_vector(self) -> PETSc.Vec:
        """Return a new ghosted vector of the displacement space."""
        return dolfinx.fem.petsc.create_vector(self.forms.residual)

    # -- per-step state -------------------------------------------------------------------------

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """Set ``g`` for the step that ends at ``step.t``: prescribed values, every term's hook.

        The prescribed displacements are taken at ``step.t``, scaled by ``step.load_factor``;
        the inertia term needs ``step.predictor`` where ``step.weight != 0``. The terms then
        reserve their entries of the step's Jacobians in ``J``
        (:meth:`solver.physics.terms.Terms.reserve`), before the solver sees it.
        """
        for update in self._bc_values:
            update(step.t, step.load_factor)
        self.parts.begin_step(step)
        self.parts.reserve(self.J)

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Overwrite the constrained entries of ``x`` with their prescribed values."""
        dolfinx.fem.petsc.set_bc(x, self.bcs)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def set_u(self, x: PETSc.Vec) -> None:
        """Copy ``x`` into the displacement function ``u`` (ghosts updated)."""
        copy_into(x, self.u)

    # -- energy terms -------------------------------------------------------------------------

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """Return the separate terms of ``g(x)`` by name.

        See :meth:`solver.physics.terms.Terms.values`.
        """
        return self.parts.values(x)

    def objective(self, snes: Any, x: PETSc.Vec) -> float:
        """SNES objective: ``g(x)``."""
        return float(sum(self.terms(x).values()))

    def residual(self, snes: Any, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """SNES function: ``b = dg/dx`` with Dirichlet rows ``x - x_D``."""
        self._gradient(x, b, self.parts)

    def _gradient(self, x: PETSc.Vec, b: PETSc.Vec, terms: Terms[PETSc.Vec, PETSc.Mat]) -> None:
        """``b = sum_k dg_k(x)`` of ``terms``, Dirichlet rows ``x - x_D``."""
        with b.localForm() as b_local:
            b_local.set(0.0)
        terms.add_gradient(x, b)
        dolfinx.fem.petsc.set_bc(b, self.bcs, x, -1.0)

    def acceleration(self, x: PETSc.Vec, a: PETSc.Vec) -> None:
        """Set ``a = M^{-1} (s f - dPsi(x))`` with the lumped mass, zero on constrained dofs."""
        if not isinstance(self.mass, LumpedMass):
            raise ValueError("explicit integrators need the lumped mass")
        self._gradient(x, a, self._forces)  # dPsi - s f, Dirichlet rows x - x_D
        a.pointwiseDivide(a, self.mass.m)
        a.scale(-1.0)
        arr = a.getArray()
        arr[self.constrained_dofs] = 0.0

    def jacobian(self, snes: Any, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        """SNES Jacobian: ``J = sum_k d2g_k`` with identity Dirichlet rows (elastic first)."""
        J.zeroEntries()
        self.parts.add_hessian(x, J)

    # -- diagnostics ----------------------------------------------------------------------------

    def elastic_energy(self, x: PETSc.Vec) -> float:
        """Return ``Psi(x) = int psi(F) dx``."""
        self.set_u(x)
        return assemble_scalar(self.forms.energy, self.comm)

    def potential_energy(self, x: PETSc.Vec) -> float:
        """Return the load potential ``-s f . x`` (``-int rho g.u dx - int t.u ds``)."""
        return 0.0 if self.load is None else -self.load_factor * self.load.dot(x)


def _dirichlet(V: Any, mesh_data: MeshData, specs: Sequence[Any]) -> tuple[list[Any], list[Any]]:
    """The Dirichlet conditions of ``specs`` and the updates of their values."""
    mesh = mesh_data.mesh
    fdim = mesh.topology.dim - 1
    bcs: list[Any] = []
    updates: list[Any] = []
    for d in specs:
        facets = mesh_data.facets(d.group)
        if d.rotation is not None:
            value = dolfinx.fem.Function(V)
            dofs = dolfinx.fem.locate_dofs_topological(V, fdim, facets)
            bcs.append(dolfinx.fem.dirichletbc(value, dofs))
            updates.append(_RotationValue(value, d))
            continue
        for c in d.components:
            Vc = V.sub(c)
            dofs = dolfinx.fem.locate_dofs_topological(Vc, fdim, facets)
            const = dolfinx.fem.Constant(mesh, PETSc.ScalarType(d.displacement[c]))
            bcs.append(dolfinx.fem.dirichletbc(const, dofs, Vc))
            updates.append(_RampValue(const, d, c))
    return bcs, updates


def _owned_bc_dofs(u: Any, bcs: list[Any]) -> np.ndarray:
    """Local indices (into the owned part of the blocked vector) of constrained dofs."""
    ones = _compat.petsc_vec(u).duplicate()
    ones.set(1.0)
    zero = ones.duplicate()
    zero.set(0.0)
    dolfinx.fem.petsc.set_bc(ones, bcs, zero, 0.0)  # b_D = 0 * (x_D - 0) = 0
    arr = ones.getArray(readonly=True)
    return np.flatnonzero(arr == 0.0).astype(np.int32)


def _mass(V: Any, rho: Any, jacobian: Any, bcs: list[Any], constrained: np.ndarray, degree: int,
          kind: str) -> ConsistentMass | LumpedMass:
    """The consistent or HRZ-lumped mass of density ``rho`` (zero Dirichlet rows in ``M_bc``)."""
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    dx = ufl.Measure("dx", domain=V.mesh, metadata={"quadrature_degree": 2 * degree})
    a = dolfinx.fem.form(rho * ufl.inner(u, v) * dx)
    M = dolfinx.fem.petsc.create_matrix(jacobian)
    M.zeroEntries()
    dolfinx.fem.petsc.assemble_matrix(M, a)
    M.assemble()
    if kind == "consistent":
        M_bc = dolfinx.fem.petsc.create_matrix(jacobian)
        M_bc.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(M_bc, a, bcs=bcs, diagonal=0.0)
        M_bc.assemble()
        return ConsistentMass(M, M_bc)
    # HRZ lumping: scale the diagonal so that each component carries the total mass. On
    # affine simplices the per-element HRZ factor is the same for every element, so one
    # global factor is exact; for P1 this equals the row sums (vertex quadrature).
    d = M.getDiagonal()
    total = 3.0 * assemble_scalar(dolfinx.fem.form(rho * dx), V.mesh.comm)
    d.scale(total / d.sum())
    d_bc = d.copy()
    arr = d_bc.getArray()
    arr[constrained] = 0.0
    d_bc.setArray(arr)
    M.destroy()
    return LumpedMass(d, d_bc)


def _load(u: Any, mass: Any, mesh_data: MeshData, loads: Loads) -> PETSc.Vec | None:
    """The load vector ``f`` of the declared loads (``None``: none)."""
    f = None
    if loads.gravity is not None:
        g = _compat.petsc_vec(u).duplicate()  # u must outlive the call (0.9: its Vec views u)
        g.setArray(np.tile(np.asarray(loads.gravity), g.getLocalSize() // 3))
        f = g.duplicate()
        mass.mult(g, f)  # f = M g: int rho g . phi_i dx (consistent) or m_i g
    if loads.traction:
        mesh = mesh_data.mesh
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=mesh_data.facet_tags)
        v = ufl.TestFunction(u.function_space)
        terms = []
        for group, value in loads.traction:
            mesh_data.facets(group)  # raises a MeshError naming the groups if missing
            _, tag = mesh_data.groups[group]
            t = dolfinx.fem.Constant(mesh, np.asarray(value, dtype=PETSc.ScalarType))
            terms.append(ufl.inner(t, v) * ds(tag))
        ft = assembled_vector(dolfinx.fem.form(sum(terms[1:], terms[0])))
        if f is None:
            f = ft
        else:
            f.axpy(1.0, ft)
    return f


def _constant(mesh: Any, value: float) -> Any:
    return dolfinx.fem.Constant(mesh, PETSc.ScalarType(value))


class _RampValue:
    """Component ``c`` of ``displacement * min(1, t / ramp)``."""

    def __init__(self, const: Any, spec: Any, c: int):
        self.const, self.value, self.ramp = const, spec.displacement[c], spec.ramp

    def __call__(self, t: float, factor: float) -> None:
        self.const.value = PETSc.ScalarType(factor * motion.ramp_factor(t, self.ramp)
                                            * self.value)


class _RotationValue:
    """The displacement ``R(rate t) (X - c) + c - X`` of a rigidly rotated group."""

    def __init__(self, function: Any, spec: Any):
        self.function = function
        self.rotation = spec.rotation
        self.X = function.function_space.tabulate_dof_coordinates()

    def __call__(self, t: float, factor: float) -> None:
        rot = self.rotation
        values = motion.rotation_displacement(self.X, rot.axis, rot.center, rot.rate * t)
        self.function.x.array[:] = values.ravel()


def rigid_body_modes(V: Any) -> PETSc.NullSpace:
    """Return the six rigid-body modes (3 translations, 3 rotations) as an orthonormal basis.

    For GAMG on elasticity these are the near-nullspace of the elastic operator.
    """
    index_map = V.dofmap.index_map
    bs = V.dofmap.index_map_bs
    n = index_map.size_local
    x = V.tabulate_dof_coordinates()[:n]
    template = dolfinx.fem.Function(V)
    basis = [_compat.petsc_vec(template).duplicate() for _ in range(6)]
    arrays = [np.zeros((n, bs)) for _ in range(6)]
    for i in range(3):
        arrays[i][:, i] = 1.0
    arrays[3][:, 0], arrays[3][:, 1] = -x[:, 1], x[:, 0]
    arrays[4][:, 0], arrays[4][:, 2] = x[:, 2], -x[:, 0]
    arrays[5][:, 2], arrays[5][:, 1] = x[:, 1], -x[:, 2]
    for vec, arr in zip(basis, arrays, strict=True):
        vec.setArray(arr.ravel())
    # modified Gram-Schmidt
    for i, vi in enumerate(basis):
        for vj in basis[:i]:
            vi.axpy(-vi.dot(vj), vj)
        vi.normalize()
    return PETSc.NullSpace().create(vectors=basis, comm=V.mesh.comm)
