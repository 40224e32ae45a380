"""The FEM mesh's boundary surface for the surface contact, gathered on every rank.

P1: the boundary triangles through their vertex dofs. P2: a linear proxy, as in high-order
IPC (Ferguson et al. 2023), each boundary facet's six nodes (vertices and edge midpoints) as
four triangles; the proxy's vertices are the P2 nodes, so its positions are the dofs' values
and its forces the dofs' forces. :class:`solver.contact.surface.SurfaceContact` reads and
writes the dofs only through the members of :class:`Surface` (the spring network's
:class:`solver.physics.spring_terms.SpringSurface` has the same).
"""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING, Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import scipy.sparse

from solver import _compat
from solver.contact.pattern import StepPattern, add_rows

if TYPE_CHECKING:
    from solver.contact.band import Bands

__all__ = ["Surface"]


class Surface:
    """The boundary triangles (P1) or their proxy (P2), gathered on every rank; maps to the dofs.

    Attributes:
        faces: the triangles, as indices into the surface vertices.
        X: the surface vertices' reference positions, ``(n_s, 3)``, on every rank.
        free: 1 where a surface vertex's component is free, 0 where it is constrained.
        owned: ``(positions in the surface, local blocks)`` of the vertices this rank owns.
    """

    def __init__(self, V: Any, constrained_dofs: np.ndarray, cell_tags: Any = None):
        import dolfinx.mesh

        mesh, self.comm = V.mesh, V.mesh.comm
        tdim = mesh.topology.dim
        for a, b in ((tdim - 1, tdim), (tdim - 1, 0), (tdim, 0)):
            mesh.topology.create_connectivity(a, b)
        facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
        facets = facets[facets < mesh.topology.index_map(tdim - 1).size_local]
        local, cells = _triangles(mesh, V, facets)
        imap = V.dofmap.index_map
        glob = np.asarray(imap.local_to_global(local.ravel().astype(np.int32)),
                          dtype=np.int64).reshape(-1, 3)
        every = np.concatenate(self.comm.allgather(glob))
        labels = np.full(mesh.topology.index_map(tdim).size_local
                         + mesh.topology.index_map(tdim).num_ghosts, -1)
        if cell_tags is not None:
            labels[cell_tags.indices] = cell_tags.values
        self.face_labels = np.concatenate(self.comm.allgather(labels[cells]))
        """The cell tag (volume group) of each triangle's cell (-1: none)."""
        self.vertices = np.unique(every)  # global blocks
        self.faces = np.searchsorted(self.vertices, every).astype(np.int32)
        start, end = imap.local_range
        mine = np.flatnonzero((self.vertices >= start) & (self.vertices < end))
        self.owned = (mine, (self.vertices[mine] - start).astype(np.int64))
        coords = V.tabulate_dof_coordinates()
        self.X = self.gather(coords[: imap.size_local])
        free = np.ones(3 * imap.size_local)
        free[constrained_dofs] = 0.0
        self.free = self.gather(free.reshape(-1, 3))
        self.global_dofs = (3 * self.vertices[:, None] + np.arange(3)).ravel()

    def gather(self, local: np.ndarray) -> np.ndarray:
        """Per surface vertex, the rows of ``local`` (owned blocks) of their owners."""
        out = np.zeros((len(self.vertices), 3))
        pos, blocks = self.owned
        out[pos] = local.reshape(-1, 3)[blocks]
        total = np.zeros_like(out)
        self.comm.Allreduce(out, total, op=MPI.SUM)
        return total

    def scatter_add(self, values: np.ndarray, local: np.ndarray) -> None:
        """Add the owned vertices' rows of ``values`` (free components) to ``local``."""
        pos, blocks = self.owned
        local.reshape(-1, 3)[blocks] += (values.reshape(-1, 3) * self.free)[pos]

    # -- what the contact terms use: the same for the spring network's surface ----------------

    def displacement(self, x: PETSc.Vec) -> np.ndarray:
        """The surface vertices' displacements ``(n_s, 3)`` in the dof vector ``x`` (a Vec)."""
        return self.gather(x.getArray(readonly=True))

    def add_rows(self, values: np.ndarray, g: PETSc.Vec) -> None:
        """Add the surface rows ``values`` (``3 n_s``) to the vector ``g`` (owned, free)."""
        self.scatter_add(values, g.getArray())

    def add_matrix(self, hess: scipy.sparse.csr_matrix, free: np.ndarray, H: PETSc.Mat) -> None:
        """Add a collision-mesh matrix's free rows and columns to ``H`` (rows sent to owners)."""
        add_rows(self, free, hess, H)

    def finish(self, H: PETSc.Mat) -> None:
        """``H`` assembled after the additions."""
        H.assemble()

    def step_pattern(self, ipc: ModuleType, bands: Bands, free: np.ndarray,
                     distance: float) -> StepPattern:
        """The reservation of each step's pairs in ``H`` (:class:`.pattern.StepPattern`)."""
        return StepPattern(ipc, bands, self, free, distance)


_SPLIT = np.array([[0, 3, 5], [3, 1, 4], [5, 4, 2], [3, 4, 5]])
"""A P2 facet's nodes ``(a, b, c, m_ab, m_bc, m_ca)`` as four triangles, each turned as ``abc``."""


def _triangles(mesh: Any, V: Any, facets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The surface's triangles (local dof blocks) on the boundary ``facets``, and their cells.

    P1: each facet, through its vertex dofs. P2: the linear collision proxy of high-order IPC
    (Ferguson et al. 2023), each facet's six nodes (vertices and edge midpoints) as four
    triangles (:data:`_SPLIT`), each edge's node the cell's edge node nearest its midpoint. The
    proxy's vertices are the P2 nodes, so its positions are the dofs' values and its forces
    the dofs' forces, with no map between.
    """
    tdim = mesh.topology.dim
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    f2v = mesh.topology.connectivity(tdim - 1, 0).array.reshape(-1, tdim)[facets]
    c2v = mesh.topology.connectivity(tdim, 0).array.reshape(-1, tdim + 1)
    cells = f2c.array[f2c.offsets[facets]].astype(np.int64)
    dofs = _compat.cell_dofs(V)[cells]
    where = (c2v[cells][:, None, :] == f2v[:, :, None]).argmax(axis=2)
    corners = np.take_along_axis(dofs, where, axis=1).astype(np.int64)
    if dofs.shape[1] == tdim + 1:
        return corners, cells
    x, edges = V.tabulate_dof_coordinates(), dofs[:, tdim + 1:]
    mid = 0.5 * (x[corners] + x[np.roll(corners, -1, axis=1)])
    gap = np.linalg.norm(x[edges][:, None, :, :] - mid[:, :, None, :], axis=3)
    midside = np.take_along_axis(edges, gap.argmin(axis=2), axis=1).astype(np.int64)
    nodes = np.c_[corners, midside]
    return nodes[:, _SPLIT].reshape(-1, 3), np.repeat(cells, len(_SPLIT))
