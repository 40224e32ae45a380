"""The FEM's contact: the parts of :mod:`solver.contact.rigid` on the surface dof nodes of ``V``.

:class:`PointTerms` carries point parts (on positions ``(n, 3)``) to the problem's PETSc
vectors: ``x_i = X_i + u_i`` at the owned contact nodes, gradients added to the free
components only (the constrained components of a contact point take no contact force: their
rows stay Dirichlet rows), Hessian blocks inserted into the assembled matrix.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from solver.contact.nodes import NodeContact
from solver.contact.obstacles import Obstacle
from solver.contact.rigid import (
    ContactPoints,
    ContactSettings,
    StartsInside,
    contact_parts,
)
from solver.physics.terms import Report

__all__ = ["PointTerms", "contact_problems", "fem_contact", "surface_weights"]


def surface_weights(V: Any, mesh_data: Any, groups: Sequence[str]) -> np.ndarray:
    """The area ``A_i`` of each owned dof node of ``V`` on the contact surface (0 elsewhere).

    The diagonal of the surface mass ``int phi_i phi_j ds`` over the groups (the whole
    boundary if none), scaled to the surface's area (HRZ lumping: positive for P2, the row
    sums for P1).
    """
    import dolfinx.fem
    import dolfinx.fem.petsc
    import ufl

    mesh = mesh_data.mesh
    if groups:
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=mesh_data.facet_tags)
        tags = []
        for group in groups:
            mesh_data.facets(group)  # a MeshError naming the groups if missing
            tags.append(mesh_data.groups[group][1])
        measure = ds(tuple(tags))
    else:
        measure = ufl.Measure("ds", domain=mesh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    M = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(ufl.inner(u, v) * measure))
    M.assemble()
    diagonal = M.getDiagonal().getArray(readonly=True).reshape(-1, 3)[:, 0].copy()
    M.destroy()
    one = dolfinx.fem.Constant(mesh, np.float64(1.0))
    area = mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure)),
                               op=MPI.SUM)
    total = mesh.comm.allreduce(diagonal.sum(), op=MPI.SUM)
    return diagonal * (area / total) if total > 0 else diagonal


def contact_problems(mesh_data: Any, obstacles: Sequence[Obstacle],
                     groups: Sequence[str]) -> list[str]:
    """The problems of a scene's contact on its mesh: unknown groups, a start inside.

    For ``validate``: the P1 contact points are checked as a run checks them.
    """
    from solver import _compat

    V = _compat.vector_function_space(mesh_data.mesh, "Lagrange", 1)
    try:
        weights = surface_weights(V, mesh_data, groups)
    except ValueError as err:  # solver.mesh.distribute.MeshError, naming the groups
        return [f"contact.groups: {err}"]
    term = fem_contact(V, weights, obstacles, ContactSettings(1.0, 1.0, 1.0),
                       np.zeros(0, dtype=np.int32))
    try:
        term.points.check_outside(term.points.X)
    except StartsInside as err:
        return [str(err)]
    return []


class PointTerms(NodeContact[PETSc.Vec, PETSc.Mat]):
    """The contact parts on the owned contact nodes of the FEM problem's PETSc vectors."""

    def entries(self, x: PETSc.Vec, writable: bool = False) -> np.ndarray:
        """The owned entries of ``x`` (a view)."""
        return x.getArray(readonly=not writable)

    def add_blocks(self, blocks: np.ndarray, J: PETSc.Mat) -> None:
        """Insert the nonzero blocks into the assembled matrix, and assemble it."""
        active = np.flatnonzero(np.abs(blocks).sum(axis=(1, 2)) > 0)
        if len(active):
            idx = self.nodes[active].astype(PETSc.IntType)[:, None]
            J.setValuesBlockedLocalRCV(idx, idx, blocks[active].reshape(-1, 9),
                                       addv=PETSc.InsertMode.ADD_VALUES)
        J.assemble()

    def write(self, x: PETSc.Vec, flat: np.ndarray) -> None:
        """Set the owned entries of ``x``."""
        x.setArray(flat)

    def repair(self, x: PETSc.Vec) -> int:
        """:meth:`NodeContact.repair`, then the ghosts of ``x`` updated."""
        moved = super().repair(x)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return moved


def fem_contact(V: Any, weights: np.ndarray, obstacles: Sequence[Obstacle],
                settings: ContactSettings, constrained_dofs: np.ndarray,
                info: Report | None = None) -> PointTerms:
    """The contact parts of ``obstacles`` on the owned nodes of ``V`` with a surface weight.

    Args:
        V: the displacement space.
        weights: :func:`surface_weights`.
        obstacles: the obstacles.
        settings: the contact settings.
        constrained_dofs: local indices of the constrained dofs (owned, blocked numbering).
        info: the settings as ``summary.json`` reports them.
    """
    n_owned = V.dofmap.index_map.size_local
    nodes = np.flatnonzero(weights[:n_owned] > 0).astype(np.int32)
    X = V.tabulate_dof_coordinates()[:n_owned][nodes]
    free = np.ones(3 * n_owned, dtype=bool)
    free[constrained_dofs] = False
    points = ContactPoints(X, weights[nodes], obstacles, settings, V.mesh.comm)
    return PointTerms(points, contact_parts(points), nodes,
                      free.reshape(-1, 3)[nodes].astype(float), info)
