"""The finite-element model: a :class:`solver.problem.Problem`, its solver, probes and fields.

:class:`FemModel` is what the time loop (:mod:`solver.timeloop`) drives; :func:`build` maps a
scene onto the problem's parts (mesh, material, density, mass, boundary conditions, loads) and
picks the concrete solver preset (``auto`` by the number of dofs).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import numpy as np
import ufl

from solver import _compat
from solver.contact import dof_terms as contact_terms
from solver.contact import rigid as contact
from solver.contact.obstacles import describe
from solver.io.cell_fields import CELL_FIELDS, CellFields
from solver.io.fields import FieldWriter, Probes
from solver.mesh import distribute as meshes
from solver.model import TermModel
from solver.nonlinear.auto import StepSolver, make_solver
from solver.nonlinear.solve_result import SolveResult, SolverStats
from solver.physics.bodies import BodyColumns, BodySet
from solver.physics.damping import RayleighDamping
from solver.physics.diagnostics import Diagnostics, bounding_box
from solver.physics.fem_terms import DofTerm, assemble_scalar, quiet_form_builds
from solver.physics.reactions import (
    ReactionGroup,
    Reactions,
    components,
    disjoint,
    group_names,
    rotation_centre,
)
from solver.physics.terms import Report, Step, Terms
from solver.problem import Body, Loads, Problem

__all__ = ["FemModel", "build", "compiled", "reaction_forces", "surface_terms"]


class FemModel(TermModel[PETSc.Vec, PETSc.Mat]):
    """The FEM discretisation behind the time loop's :class:`solver.timeloop.Model` protocol.

    Its terms are the problem's, on its PETSc vectors (:class:`solver.model.TermModel` does
    what only depends on them).

    Args:
        problem: the incremental potential.
        solver: its nonlinear solver (``None`` for explicit schemes).
        probes: the probe points (``None``: none).
        contact: the contact points (for the summary's time), if the scene has obstacles.
        lagging: refreshes of lagged terms per step and their tolerance
            (:func:`solver.physics.terms.solve_lagged`).
        reactions: the reaction columns of the Dirichlet groups (``None``: none).
        bodies: the ``[[body]]`` (their columns and ``summary.json`` ``bodies``).
    """

    def __init__(self, problem: Problem, solver: StepSolver | None = None,
                 probes: Probes | None = None, contact: contact.ContactPoints | None = None,
                 lagging: tuple[int, float] = (0, 0.0),
                 reactions: Reactions | None = None, bodies: BodySet | None = None):
        self.problem, self.solver, self.probes = problem, solver, probes
        self.body_set = bodies
        self.bodies: list[tuple[np.ndarray, Any]] = [] if bodies is None else list(
            zip(bodies.blocks, bodies.specs, strict=True))
        """The owned dof nodes of each ``[[body]]`` and its spec (its initial motion)."""
        self.constrained_dofs = problem.constrained_dofs
        self.u_vec = _compat.petsc_vec(problem.u)
        self.v = dolfinx.fem.Function(problem.V, name="velocity")
        X = dolfinx.fem.Function(problem.V)
        X.interpolate(lambda x: x)
        load = problem.load
        diagnostics = Diagnostics(
            problem.comm, _compat.petsc_vec(X).copy(), problem.mass.mult, problem.elastic_energy,
            problem.potential_energy, 0.0 if load is None else load.norm(PETSc.NormType.NORM_1))
        super().__init__(problem.parts, _itself, reactions or Reactions.none(), diagnostics,
                         lagging, contact)
        self.body_columns = None if bodies is None else BodyColumns(
            self.comm, bodies, self.diagnostics.X, problem.mass.mult)
        mesh = problem.V.mesh
        self.cells = mesh.topology.index_map(mesh.topology.dim).size_global
        self.dofs = problem.V.dofmap.index_map.size_global * problem.V.dofmap.index_map_bs

    @property
    def X(self) -> PETSc.Vec:
        """The reference coordinates of the dof nodes."""
        return self.diagnostics.X

    def new_vector(self) -> PETSc.Vec:
        """A zero vector of the displacement dofs (ghosted)."""
        vec = self.u_vec.duplicate()
        vec.set(0.0)
        return vec

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """:meth:`solver.problem.Problem.begin_step` (every term's hook) for the step."""
        self.problem.begin_step(step)
        if self.solver is not None:
            self.solver.step_size(step.h)

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Overwrite the constrained entries of ``x`` with the prescribed values."""
        self.problem.apply_dirichlet(x)

    def guess_ops(self) -> _VecOps:
        """The first guess's operations on the problem's vectors."""
        return _VecOps(self.apply_dirichlet)

    def more_columns(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """Each ``[[body]]``'s columns."""
        return {} if self.body_columns is None else self.body_columns.record(u, v)

    def more_column_names(self) -> list[str]:
        """Each ``[[body]]``'s column names."""
        return [] if self.body_columns is None else self.body_columns.column_names()

    def more_summary(self) -> Report:
        """The ``[[body]]`` list."""
        return {} if self.body_set is None else self.body_set.summary()

    def solve_once(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x`` with the step solver (SNES)."""
        assert self.solver is not None, "an implicit step needs a NonlinearSolver"
        return self.solver.solve(x)

    def model_summary(self, preset: str, reasons: dict[str, int], failed_its: int) -> Report:
        """The quadrature degree and the step solver's settings, reasons and counters."""
        nls = self.solver
        return {
            "quadrature_degree": self.problem.quadrature_degree,
            "solver": None if nls is None else {
                "prefix": nls.prefix, "preset": preset, "merit": nls.merit,
                **nls.summary(), "reasons": dict(reasons), "failed_attempt_its": failed_its,
                "shortened_directions": nls.stats.shortened,
                "reversed_directions": nls.stats.reversed,
                "pattern_growths": dict(nls.stats.pattern_growths),
                "evaluations": dict(nls.stats.evaluations)},
        }

    def solver_stats(self) -> SolverStats | None:
        """The step solver's counters and times."""
        return None if self.solver is None else self.solver.stats

    def result_field(self, u: PETSc.Vec, v: PETSc.Vec) -> dolfinx.fem.Function:
        """The displacement function holding ``u`` (and the velocity ``v``)."""
        self.set_fields(u, v)
        return self.problem.u

    def close(self) -> None:
        """Free the step solver (and the factorisation options it keeps in PETSc's database)."""
        if self.solver is not None:
            self.solver.destroy()
            self.solver = None

    def acceleration(self, u: PETSc.Vec, a: PETSc.Vec) -> None:
        """``a = M^{-1} (s f - dPsi(u))`` with the lumped mass."""
        self.problem.acceleration(u, a)

    def set_fields(self, u: PETSc.Vec, v: PETSc.Vec) -> None:
        """Copy ``(u, v)`` into the displacement and velocity functions (ghosts updated)."""
        self.problem.set_u(u)
        vv = _compat.petsc_vec(self.v)
        v.copy(vv)
        vv.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def probe_values(self, u: PETSc.Vec) -> np.ndarray:
        """The displacement at the probes, on every rank."""
        if self.probes is None:
            return np.zeros((0, 3))
        self.problem.set_u(u)
        return self.probes.evaluate(self.problem.u)

    def field_writer(self, path: Path, degree: int, enabled: bool, append: bool,
                     fields: Sequence[str] = ("displacement", "velocity")) -> _Fields:
        """The XDMF writer of ``fields``: ``(u, v)`` as P1 interpolants, cell averages."""
        problem = self.problem
        cells = None
        if enabled and set(fields) & set(CELL_FIELDS):
            cells = compiled(lambda: CellFields(problem.u, problem.material,
                                                problem.quadrature_degree, problem.regions,
                                                problem.markers))
        return _Fields(self, FieldWriter(path, problem.V, degree, enabled, append=append,
                                         fields=fields, cells=cells))


class _Fields:
    def __init__(self, model: FemModel, writer: FieldWriter):
        self.model, self.writer = model, writer

    def write(self, u: PETSc.Vec, v: PETSc.Vec, t: float) -> None:
        self.model.set_fields(u, v)
        self.writer.write(self.model.problem.u, self.model.v, t)

    def close(self) -> None:
        self.writer.close()

    @property
    def vtx_path(self) -> Path | None:
        return self.writer.vtx_path


_STALE_BUILD = re.compile(r"remove (\S+\.c)\b")


def compiled(make: Callable[[], Any]) -> Any:
    """``make()``, once more after removing an unfinished FFCx build it waited for in vain.

    A run killed while FFCx compiled a form leaves the form's ``.c`` file in the cache without
    its ``.c.cached`` mark; every later run waits for the mark, then fails with a
    ``TimeoutError`` naming the file. The file is removed and the forms built again.
    """
    try:
        with quiet_form_builds():
            return make()
    except Exception as err:
        stale = _STALE_BUILD.search(str(err))
        if "timed out" not in str(err):
            raise
        if stale:
            Path(stale.group(1)).unlink(missing_ok=True)
        try:
            with quiet_form_builds():
                return make()
        except Exception as again:
            if "timed out" in str(again):
                where = stale.group(1) if stale else "the FFCx cache (~/.cache/fenics)"
                raise ValueError(f"an unfinished form build in {where} blocks compiling: "
                                 "delete it and run again") from None
            raise


def build(scene: Any, comm: MPI.Comm, implicit: bool, petsc_options: dict[str, str],
          merit: str = "energy", timer: Callable[[str, float], None] | None = None,
          mesh_data: meshes.MeshData | None = None) -> FemModel:
    """Map ``scene`` onto a :class:`FemModel` (mesh built unless ``mesh_data`` is given)."""
    with quiet_form_builds():
        return _build(scene, comm, implicit, petsc_options, merit, timer, mesh_data)


def _build(scene: Any, comm: MPI.Comm, implicit: bool, petsc_options: dict[str, str],
           merit: str, timer: Callable[[str, float], None] | None,
           mesh_data: meshes.MeshData | None) -> FemModel:
    if mesh_data is None:
        mesh_data = meshes.from_spec(scene.mesh, comm)
    m, d = scene.material, scene.discretization
    material = m.make()
    bodies = [Body(body_cells(mesh_data, b.group, i), b.material.make(), b.material.density)
              for i, b in enumerate(scene.bodies)]
    problem = compiled(lambda: Problem(
        mesh_data, material, m.density, degree=d.degree, mass=d.mass,
        quadrature_degree=d.quadrature_degree, dirichlet=scene.dirichlet,
        loads=Loads(scene.gravity, tuple((t.group, t.value) for t in scene.traction)),
        bodies=bodies))
    contact_term = None
    between: list[DofTerm] = []
    obstacles: list[DofTerm] = []
    analytic = tuple(ob for ob in scene.obstacles if ob.shape != "mesh")
    if analytic:
        contact_term = _contact(scene.contact, m.youngs_modulus, analytic, mesh_data, problem)
        obstacles.append(contact_term)
    meshed = [(k, ob) for k, ob in enumerate(scene.obstacles) if ob.shape == "mesh"]
    if scene.contact.self or meshed:
        softest = min([m.youngs_modulus, *(b.material.youngs_modulus for b in scene.bodies)])
        for term, other in surface_terms(scene.contact, softest, problem, meshed, mesh_data):
            problem.add_term(term)
            (obstacles if other else between).append(term)
    if scene.damping is not None:
        problem.add_term(RayleighDamping(problem, scene.damping.mass, scene.damping.stiffness))
    solver = None
    if implicit:
        dofs = problem.V.dofmap.index_map.size_global * problem.V.dofmap.index_map_bs
        solver = make_solver(problem, scene.solver.preset, dofs,
                             {**scene.solver.options, **petsc_options}, merit=merit,
                             safeguard=material.requires_positive_j, timer=timer)
    model = FemModel(problem, solver, Probes(mesh_data.mesh, scene.output.probes),
                     contact=None if contact_term is None else contact_term.points,
                     lagging=(scene.contact.friction_iterations,
                              scene.contact.friction_tolerance),
                     reactions=compiled(lambda: reaction_forces(problem, mesh_data,
                                                                scene.dirichlet)),
                     bodies=_body_set(scene, mesh_data, problem, bodies, between, obstacles))
    return model


def _body_set(scene: Any, mesh_data: meshes.MeshData, problem: Problem, bodies: list[Body],
              between: list[DofTerm], obstacles: list[DofTerm]) -> BodySet | None:
    """The ``[[body]]`` of ``scene`` with their dof nodes, sizes and contact terms."""
    if not bodies:
        return None
    names = tuple(b.group for b in scene.bodies)
    return BodySet(names, tuple(_owned_nodes(problem.V, b.cells) for b in bodies),
                   tuple(scene.bodies), tuple(meshes.body_table(mesh_data, scene.bodies)),
                   Terms(between) if between else None, Terms(obstacles) if obstacles else None)


def body_cells(mesh_data: meshes.MeshData, group: str, index: int) -> np.ndarray:
    """The local cells of the volume group ``group`` of ``[[body]]`` number ``index``.

    Raises:
        MeshError: if the mesh has no such volume group (naming its groups).
    """
    dim, tag = mesh_data.groups.get(group, (-1, -1))
    if dim != mesh_data.mesh.topology.dim:
        raise meshes.MeshError(f"body[{index}].group: the mesh has no volume group {group!r}; "
                               f"{mesh_data.describe_groups()}")
    tags = mesh_data.cell_tags
    return tags.indices[tags.values == tag].astype(np.int32)


def _owned_nodes(V: Any, cells: np.ndarray) -> np.ndarray:
    """The owned dof nodes (blocks) of ``cells`` (from the cells' dofs: no connectivity)."""
    nodes = np.unique(_compat.cell_dofs(V)[cells].ravel()) if len(cells) else \
        np.zeros(0, dtype=np.int64)
    return nodes[nodes < V.dofmap.index_map.size_local]


def _contact(spec: Any, youngs_modulus: float, obstacles: Any, mesh_data: meshes.MeshData,
             problem: Problem) -> contact_terms.PointTerms:
    """The contact term of ``obstacles``, added to ``problem`` (its summary: the settings)."""
    mesh = mesh_data.mesh
    settings, info = contact.settings_for(spec, youngs_modulus, obstacles,
                                          bounding_box(mesh.geometry.x, mesh.comm))
    try:
        weights = contact_terms.surface_weights(problem.V, mesh_data, spec.groups)
    except meshes.MeshError as err:
        raise meshes.MeshError(f"contact.groups: {err}") from None
    term = contact_terms.fem_contact(problem.V, weights, obstacles, settings,
                                     problem.constrained_dofs, info)
    term.points.check_outside(term.points.X)
    problem.add_term(term)
    return term


def reaction_forces(problem: Problem, mesh_data: meshes.MeshData,
                    specs: Any) -> Reactions:
    """The reaction columns of the Dirichlet groups of ``specs`` (:mod:`.reactions`)."""
    names = group_names(specs)
    if not names:
        return Reactions.none()
    V = problem.V
    owned = V.dofmap.index_map.size_local
    fdim = mesh_data.mesh.topology.dim - 1
    found = []
    for name in names:
        nodes = dolfinx.fem.locate_dofs_topological(V, fdim, mesh_data.facets(name))
        nodes = nodes[nodes < owned].astype(np.int64)
        found.append((3 * nodes[:, None] + np.asarray(components(specs, name))).ravel())
    coords = V.tabulate_dof_coordinates()
    groups = []
    for name, dofs in zip(names, disjoint(found, 3 * owned), strict=True):
        centre = rotation_centre(specs, name)
        if centre is None:
            centre = _facet_centroid(mesh_data, name)
        groups.append(ReactionGroup(name, dofs, coords[dofs // 3], centre))
    b = problem.new_vector()

    def gradient(x: PETSc.Vec) -> np.ndarray:
        with b.localForm() as local:
            local.set(0.0)
        problem.parts.add_gradient(x, b)
        return b.getArray(readonly=True).reshape(-1, 3)

    return Reactions(groups, gradient, problem.comm)


def _facet_centroid(mesh_data: meshes.MeshData, name: str) -> np.ndarray:
    """The area centroid of the facet group ``name`` in the reference configuration."""
    mesh = mesh_data.mesh
    ds = ufl.Measure("ds", domain=mesh, subdomain_data=mesh_data.facet_tags)(
        mesh_data.groups[name][1])
    one = dolfinx.fem.Constant(mesh, PETSc.ScalarType(1.0))
    area = assemble_scalar(dolfinx.fem.form(one * ds), mesh.comm)
    x = ufl.SpatialCoordinate(mesh)
    return np.array([assemble_scalar(dolfinx.fem.form(x[i] * ds), mesh.comm)
                     for i in range(3)]) / area


def surface_terms(spec: Any, youngs_modulus: float, problem: Problem,
                  meshed: Any = (), mesh_data: meshes.MeshData | None = None
                  ) -> list[tuple[DofTerm, bool]]:
    """The terms of the mesh's surface touching itself and the mesh obstacles.

    Each with whether it is an obstacle's (else between the mesh's own surfaces).

    :mod:`solver.contact.surface`: ``[contact] self`` and each ``(index, obstacle)`` of
    ``meshed`` give a barrier, with friction where ``self_friction`` or the obstacle's
    ``friction`` is positive. ``d_hat`` and ``kappa`` follow the obstacles' rule
    (:func:`solver.contact.rigid.settings_for`); the surface barrier's stiffness is ``kappa d_hat``.

    Raises:
        SurfaceIntersects: if a surface intersects or touches another at the start.
    """
    from solver.contact.boundary import Surface
    from solver.contact.surface import SurfaceContact
    from solver.contact.surface_checks import check_start, volume_names
    from solver.contact.surface_friction import SurfaceFriction

    mesh = problem.V.mesh
    settings, info = contact.settings_for(spec, youngs_modulus, (),
                                          bounding_box(mesh.geometry.x, mesh.comm))
    tags = None if mesh_data is None else mesh_data.cell_tags
    names = {} if mesh_data is None else volume_names(mesh_data)
    surface = Surface(problem.V, problem.constrained_dofs, tags)
    kappa = settings.stiffness * settings.distance
    rest = problem.new_vector()
    rest.set(0.0)
    plan = ([(None, spec.self_friction)] if spec.self else []) + [
        ((k, ob), ob.friction) for k, ob in meshed]
    terms: list[tuple[DofTerm, bool]] = []
    for obstacle, mu in plan:
        try:
            term = SurfaceContact(surface, settings.distance, kappa, obstacle, info=(
                {"stiffness_rule": f"{info['stiffness_rule']}, times d_hat"} if obstacle is None
                else {**info, "obstacles": [describe(obstacle[1])]}))
        except ValueError as err:  # an unreadable surface file
            raise ValueError(f"obstacle[{obstacle[0] if obstacle else 0}].file: {err}") from None
        check_start(term, rest, names, problem.V.mesh)
        terms.append((term, obstacle is not None))
        if mu > 0:
            terms.append((SurfaceFriction(term, mu, settings.friction_velocity),
                          obstacle is not None))
    return terms


def _itself(x: PETSc.Vec) -> PETSc.Vec:
    """The FEM's terms work on the time loop's vectors."""
    return x


class _VecOps:
    """:class:`solver.physics.terms.GuessOps` on PETSc vectors (ghosts updated)."""

    def __init__(self, prescribe: Callable[[PETSc.Vec], None]):
        self._prescribe = prescribe

    def minus(self, a: PETSc.Vec, b: PETSc.Vec) -> PETSc.Vec:
        """``a - b``."""
        d = a.copy()
        d.axpy(-1.0, b)
        return d

    def prescribed(self, u: PETSc.Vec) -> PETSc.Vec:
        """``u`` with the prescribed values."""
        x = u.copy()
        self._prescribe(x)
        return x

    def blend(self, x: PETSc.Vec, base: PETSc.Vec, a: float) -> None:
        """``x = base + a (x - base)``."""
        x.axpby(1.0 - a, a, base)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
