"""Each rank's share of a collision mesh: the pairs it owns, on the triangles within their reach.

Every vertex of the collision mesh has one owning rank, by position (:func:`slabs`, found anew
with each band), and every edge its smaller vertex's owner. A rank evaluates
the barrier on a *band*: the triangles with a vertex within

    R = d + 2 M + 2 L

of a vertex it owns (``d`` the pairs' distance, ``M`` the largest motion of the query, ``L``
the longest edge), which holds every pair (point-triangle, edge-edge) that one of its
vertices or edges is part of. On the band the vertices and edges of other ranks weigh
nothing: the IPC Toolkit's area weights of a pair are sums of its primitives' areas
(``w = A_v / 4`` point-triangle, ``(A_a + A_b) / 4`` edge-edge, their sums where the pairs
merge), so each rank's barrier is its primitives' share and the ranks' sums are the serial
barrier, its gradient and its Hessian up to the order of the additions. A pair is computed by
every rank whose share of it is not zero and counted once (:meth:`Bands.count`); the largest
collision-free step is the minimum over the ranks. One rank, or the spring network: the band
is the whole mesh; where the Toolkit's areas cannot be set (ipctk 1.6.0, :func:`can_weigh`),
rank 0's band is the whole mesh and the others' are empty.

A band is kept within a step while the mesh moves less than ``L`` from where it was found (its
radius holds ``2 L`` to spare) and its reach is not far wider than the query's (one found for
a wild trial state), so a Newton iteration rarely builds one.
"""

from __future__ import annotations

from types import ModuleType
from typing import TYPE_CHECKING, Any

from mpi4py import MPI

import numpy as np
import scipy.sparse

if TYPE_CHECKING:
    import ipctk

__all__ = ["Band", "Bands", "Shares", "can_weigh", "every_pair", "slabs", "to_owners"]


class Band:
    """A rank's band: its triangles as an ``ipctk.CollisionMesh`` and their vertices.

    Attributes:
        mesh: the band's collision mesh (other ranks' vertices and edges weigh nothing).
        ids: the band's vertices in the whole collision mesh.
        owner: the rank owning each vertex of the whole mesh while the band is kept.
    """

    def __init__(self, mesh: ipctk.CollisionMesh, ids: np.ndarray, n: int, owner: np.ndarray):
        self.mesh, self.ids, self._n, self.owner = mesh, ids, n, owner
        self.dofs = (3 * ids[:, None] + np.arange(3)).ravel()
        """The band's dofs in the whole collision mesh's."""

    def at(self, V: np.ndarray) -> np.ndarray:
        """The band's rows of the whole mesh's positions ``V`` (Fortran order, for ipctk)."""
        return np.asfortranarray(V[self.ids])

    def vector(self, values: np.ndarray) -> np.ndarray:
        """A band vector (``3 n_band``) as the whole mesh's (``3 n``, zero off the band)."""
        if len(self.ids) == self._n:
            return np.array(values, dtype=float)
        out = np.zeros(3 * self._n)
        out[self.dofs] = values
        return out

    def matrix(self, hess: Any) -> scipy.sparse.csr_matrix:
        """A band matrix as the whole mesh's (rows and columns at :attr:`dofs`)."""
        if len(self.ids) == self._n:
            return scipy.sparse.csr_matrix(hess)
        coo = scipy.sparse.coo_matrix(hess)
        return scipy.sparse.csr_matrix((coo.data, (self.dofs[coo.row], self.dofs[coo.col])),
                                       shape=(3 * self._n, 3 * self._n))


class Bands:
    """The bands of one collision mesh on this rank, found as the mesh moves.

    Args:
        ipc: the ``ipctk`` module.
        mesh: the whole collision mesh (its weights are the serial run's).
        comm: the ranks.
        patches: per vertex, the patch no pair is made within (a body and its obstacle).
    """

    def __init__(self, ipc: ModuleType, mesh: ipctk.CollisionMesh, comm: MPI.Comm,
                 patches: np.ndarray | None = None):
        self.ipc, self.whole, self.comm, self.patches = ipc, mesh, comm, patches
        self.faces = np.asarray(mesh.faces)
        self.edges = np.asarray(mesh.edges)
        self._face_edges = np.asarray(mesh.faces_to_edges)
        self.n = int(mesh.num_vertices)
        self._first = self.edges.min(axis=1)
        self._kept: dict[str, tuple[np.ndarray, float, Band, int]] = {}
        self._focus: np.ndarray | None = None
        self._epoch = 0
        self.shared = comm.size > 1 and can_weigh(ipc)
        """Whether the ranks share the pairs out; else rank 0 computes them all (below)."""

    def band(self, V: np.ndarray, distance: float, V1: np.ndarray | None = None,
             kind: str = "pairs") -> Band:
        """The band for pairs within ``distance`` at ``V`` (or along ``V`` to ``V1``).

        One kept per ``kind`` (the barrier's pairs, the swept paths, the reservation).
        """
        if not self.shared:  # (one rank, or a Toolkit whose areas cannot be set)
            return self._every() if self.comm.rank == 0 else self._none()
        motion = 0.0 if V1 is None else _largest(V1 - V)
        need = distance + 2.0 * motion
        kept = self._kept.get(kind)
        length = self._longest(V)
        if kept is not None and kept[3] == self._epoch and \
                need + 2.0 * _largest(V - kept[0]) <= kept[1] <= need + 4.0 * length:
            return kept[2]  # (not one found for a far wider reach: a wild trial state's)
        reach = need + 2.0 * length
        band = self._build(V, reach + 2.0 * length)
        self._kept[kind] = (V.copy(), reach, band, self._epoch)
        return band

    def _every(self) -> Band:
        kept = self._kept.get("every")
        if kept is None:
            kept = (np.zeros(0), np.inf, Band(self.whole, np.arange(self.n), self.n,
                                              np.zeros(self.n, dtype=int)), 0)
            self._kept["every"] = kept
        return kept[2]

    def _none(self) -> Band:
        """No triangles: a rank's band while rank 0 holds the whole mesh."""
        kept = self._kept.get("none")
        if kept is None:
            empty = np.zeros((0, 3))
            mesh = self.ipc.CollisionMesh(np.asfortranarray(empty),
                                          np.zeros((0, 2), dtype=np.int32, order="F"),
                                          np.zeros((0, 3), dtype=np.int32, order="F"))
            kept = (empty, np.inf, Band(mesh, np.zeros(0, dtype=int), self.n,
                                        np.zeros(self.n, dtype=int)), 0)
            self._kept["none"] = kept
        return kept[2]

    def _longest(self, V: np.ndarray) -> float:
        """The longest edge at ``V``."""
        if not len(self.edges):
            return 0.0
        return _largest(V[self.edges[:, 1]] - V[self.edges[:, 0]])

    def _build(self, V: np.ndarray, radius: float) -> Band:
        """The triangles with a vertex within ``radius`` of an owned vertex, as a band."""
        from scipy.spatial import cKDTree

        owner = slabs(V, self.comm.size, self._focus)
        mine = owner == self.comm.rank
        near = np.zeros(self.n, dtype=bool)
        if mine.any():
            dist, _ = cKDTree(V[mine]).query(V, k=1, distance_upper_bound=radius)
            near = np.isfinite(dist)
        inside = near[self.faces].any(axis=1)
        ids = np.unique(self.faces[inside])
        edges = np.unique(self._face_edges[inside])
        # the whole mesh's faces and edges, in its order and orientation, in the band's ids
        # (increasing as the whole's): its pairs and their distance types are the whole's
        local = lambda a: np.asfortranarray(np.searchsorted(ids, a).astype(np.int32))  # noqa: E731
        mesh = self.ipc.CollisionMesh(np.asfortranarray(self.whole.rest_positions[ids]),
                                      local(self.edges[edges]), local(self.faces[inside]))
        mesh.vertex_areas = (np.asarray(self.whole.vertex_areas) * mine)[ids]
        mesh.edge_areas = (np.asarray(self.whole.edge_areas) * mine[self._first])[edges]
        if self.patches is not None:
            mesh.can_collide = self.ipc.make_vertex_patches_filter(self.patches[ids])
        return Band(mesh, ids, self.n, owner)

    def renew(self) -> None:
        """Find every band anew at its next use (a new step: the slabs follow the contact)."""
        self._epoch += 1

    def observe(self, gradient: np.ndarray) -> None:
        """The vertices in pairs, from the ranks' summed gradient (alike on every rank).

        The first pairs found make every band anew, its slabs cut through them.
        """
        if not self.shared:
            return
        focus = np.flatnonzero(np.abs(gradient.reshape(-1, 3)).sum(axis=1))
        if len(focus) >= self.comm.size and (self._focus is None or not len(self._focus)):
            self._epoch += 1
        self._focus = focus

    def pair_keys(self, band: Band, pairs: list[Any]) -> np.ndarray:
        """Each of a band's ``pairs`` as ``(kind, vertices...)``, sorted, in the whole mesh's ids.

        The same pair has the same key on every rank that holds a share of it.
        """
        keys = np.full((len(pairs), 5), self.n, dtype=np.int64)
        edges, faces = band.mesh.edges, band.mesh.faces
        for k, pair in enumerate(pairs):
            ids = sorted(int(band.ids[i]) for i in pair.vertex_ids(edges, faces) if i >= 0)
            keys[k, 0] = _KINDS.index(type(pair).__name__.replace("Normal", ""))
            keys[k, 1:1 + len(ids)] = ids
        return keys

    def count(self, band: Band, pairs: list[Any]) -> int:
        """How many distinct pairs the ranks' ``pairs`` are (collective).

        A pair the ranks share is counted once, by its smallest vertex's owner, who is sent
        every rank's keys of it (:meth:`pair_keys`).
        """
        if not self.shared:  # (only rank 0 holds pairs)
            return int(self.comm.allreduce(len(pairs)))
        keys = self.pair_keys(band, pairs)
        (got,) = to_owners(self.comm, band.owner[keys[:, 1]], keys)
        return int(self.comm.allreduce(len(np.unique(got.reshape(-1, 5), axis=0))))


_KINDS = ("VertexVertexCollision", "EdgeVertexCollision", "EdgeEdgeCollision",
          "FaceVertexCollision")


def to_owners(comm: MPI.Comm, owner: np.ndarray, *arrays: np.ndarray) -> list[np.ndarray]:
    """The rows of ``arrays`` (alike in length) sent to the rank ``owner`` of each (collective).

    Returns the rows this rank was sent, in the order of their senders' ranks.
    """
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=comm.size).astype(np.int64)
    received = np.empty(comm.size, dtype=np.int64)
    comm.Alltoall(counts, received)
    out = []
    for a in arrays:
        send = np.ascontiguousarray(a[order])
        width = int(np.prod(send.shape[1:]))
        got = np.empty((int(received.sum()), *send.shape[1:]), dtype=send.dtype)
        comm.Alltoallv([send, counts * width], [got, received * width])
        out.append(got)
    return out


class Shares:
    """The ranks' shares of the contact's sums, added (every call collective under ``mpirun``).

    Args:
        comm: the ranks.
        n: the whole collision mesh's dofs.
        clock: times the additions as its part ``communication``.
    """

    def __init__(self, comm: MPI.Comm, n: int, clock: Any):
        self.comm, self.n, self.clock = comm, n, clock

    def total(self, value: float) -> float:
        """A sum of the ranks' shares (the same number on every rank)."""
        if self.comm.size > 1:
            with self.clock("communication"):
                value = self.comm.allreduce(value, op=MPI.SUM)
        return float(self.comm.bcast(value, root=0))  # every rank decides alike

    def rows(self, band: Band | None, values: np.ndarray | None) -> np.ndarray:
        """A band vector's shares (``None``: none here), summed over the whole mesh's dofs."""
        whole = np.zeros(self.n) if band is None or values is None else band.vector(values)
        if self.comm.size > 1:
            with self.clock("communication"):
                self.comm.Allreduce(MPI.IN_PLACE, whole, op=MPI.SUM)
        return whole

    def anywhere(self, here: bool) -> bool:
        """Whether ``here`` holds on any rank."""
        return bool(self.comm.allreduce(here, op=MPI.LOR)) if self.comm.size > 1 else here


def can_weigh(ipc: ModuleType) -> bool:
    """Whether the Toolkit lets a band's vertex and edge areas be set (ipctk 1.6.1, not 1.6.0).

    Debian 13's Python takes ipctk 1.6.0 (``scripts/python-packages-py313.txt``), whose
    areas are read-only: there rank 0 computes every pair and the other ranks none.
    """
    face = np.asfortranarray(np.array([[0, 1, 2]], dtype=np.int32))
    mesh = ipc.CollisionMesh(np.asfortranarray(np.eye(3)), ipc.edges(face), face)
    try:
        mesh.vertex_areas = np.asarray(mesh.vertex_areas)
        mesh.edge_areas = np.asarray(mesh.edge_areas)
    except AttributeError:
        return False
    return True


def slabs(V: np.ndarray, size: int, focus: np.ndarray | None = None) -> np.ndarray:
    """The rank owning each vertex of ``V``, by slabs across the vertices ``focus``.

    ``size`` slabs across the longest side of the vertices ``focus`` (those in pairs; all if
    none), each holding as many of them.

    Spatial, not the dofs' owners: where the mesh is partitioned by body (one block a rank),
    the pairs between two bodies would be every rank's; slabs across the contact zone give
    each rank its part of it.
    """
    if size == 1 or not len(V):
        return np.zeros(len(V), dtype=int)
    P = V[focus] if focus is not None and len(focus) >= size else V
    axis = int(np.argmax(P.max(axis=0) - P.min(axis=0)))
    cuts = np.quantile(P[:, axis], np.arange(1, size) / size)
    return np.searchsorted(cuts, V[:, axis], side="right")


def _largest(D: np.ndarray) -> float:
    """The largest row norm of ``D`` (0 for none)."""
    return float(np.sqrt((D * D).sum(axis=1)).max(initial=0.0))


def every_pair(pairs: Any) -> list[Any]:
    """The pairs of a collision set (normal or tangential), of every kind."""
    return [*pairs.vv_collisions, *pairs.ev_collisions, *pairs.ee_collisions,
            *pairs.fv_collisions]
