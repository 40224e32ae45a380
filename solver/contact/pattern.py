"""The surface contact's entries of the Jacobian: added to PETSc's matrix, reserved ahead.

The contact Hessian couples the vertices of every pair closer than ``d_hat`` (a point and a
triangle, two edges): entries the mesh's own pattern does not have. PETSc keeps a nonzero once
it is allocated, so the pattern only grows, and every growth makes the solver build its
preconditioner anew (:mod:`solver.nonlinear.evaluations`). A growth within a solve is the one
that hurts: L-BFGS applies a kept factorisation as its initial Hessian without a new Jacobian,
and PETSc 3.22 with MUMPS crashed there under ``mpirun``. So before each step's solve the
entries of every pair that may come within ``d_hat`` during the step are added as zeros
(:func:`step_couplings`): the pairs closer than ``DISTANCE_RANGE d_hat`` at the step's start,
at its predictor or halfway (two bodies that meet within the step). A Newton iterate that
brings other pairs within ``d_hat`` still gets their entries: the pattern then grows within
the solve, as it did before, and ``summary.json`` counts it (``solver`` ``pattern_growths``).
"""

from __future__ import annotations

from collections.abc import Sequence
from types import ModuleType
from typing import TYPE_CHECKING, Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import scipy.sparse

from solver.contact.band import to_owners

if TYPE_CHECKING:
    from solver.contact.band import Bands


__all__ = ["StepPattern", "add_rows", "step_couplings"]


def step_couplings(ipc: ModuleType, bands: Bands, states: Sequence[np.ndarray],
                   distance: float) -> scipy.sparse.csr_matrix:
    """The couplings of every pair closer than ``distance`` in one of ``states``, as ones.

    Args:
        ipc: the ``ipctk`` module.
        bands: this rank's bands of the states' collision mesh (its pairs: the rank's).
        states: collision-mesh positions (Fortran order): the step's start, halfway to its
            predictor, the predictor.
        distance: how near a pair must be to be reserved.

    Returns:
        A SciPy CSR matrix over the collision mesh's dofs (``3 n``): 1 in the whole 3x3 block
        of every two vertices of one such pair (point-triangle, edge-edge, ...), or ``None``
        where there is none. The pairs' vertices come from a barrier Hessian at ``distance``
        (computed in the Toolkit, not pair by pair here); a zero entry of it (a flat
        configuration's) still gets its block.
    """
    barrier = ipc.BarrierPotential(distance, 1.0, True)
    n = len(states[0])
    vertices = None  # vertex-by-vertex: nonzero where two vertices share a pair
    for V in states:
        band = bands.band(V, distance, kind="reserve")
        pairs = ipc.NormalCollisions()
        pairs.build(band.mesh, band.at(V), distance)
        if len(pairs):
            hess = barrier.hessian(pairs, band.mesh, band.at(V),
                                   ipc.PSDProjectionMethod.NONE).tocoo()
            ones = np.ones(len(hess.row))
            rows, cols = band.ids[hess.row // 3], band.ids[hess.col // 3]
            here = scipy.sparse.csr_matrix((ones, (rows, cols)), shape=(n, n))
            vertices = here if vertices is None else vertices + here
    if vertices is None:
        return None
    vertices.data[:] = 1.0
    return scipy.sparse.kron(vertices, np.ones((3, 3)), format="csr")


def add_rows(surface: Any, free: np.ndarray, hess: Any, H: PETSc.Mat, zeros: bool = False
             ) -> None:
    """Add the free rows and free columns of ``hess`` to ``H``, each row at its owner.

    ``hess`` is over the collision mesh's dofs (the surface's first, then an obstacle's, whose
    ``free`` is 0), with this rank's share of any rows: the rows of other ranks' dofs are sent
    to them (one ``Alltoallv``). The entries go into a matrix of their own (one CSR build)
    that is added to ``H``: inserting them into ``H`` one by one, where they are new
    nonzeros, makes PETSc reallocate ``H`` for each (seconds at 1e4 surface vertices); the
    addition merges the two patterns once. ``zeros``: every entry of ``hess``'s pattern, as
    a zero (a reservation).
    """
    sub = scipy.sparse.coo_matrix(hess)
    keep = (free[sub.row] > 0) & (free[sub.col] > 0) & ((sub.data != 0.0) | zeros)
    rows = surface.global_dofs[sub.row[keep]].astype(np.int64)
    cols = surface.global_dofs[sub.col[keep]].astype(np.int64)
    values = 0.0 * sub.data[keep] if zeros else sub.data[keep]
    comm = H.getComm().tompi4py()
    if comm.size > 1:
        ranges = np.asarray(H.getOwnershipRanges())
        owner = np.searchsorted(ranges, rows, side="right") - 1
        rows, cols, values = to_owners(comm, owner, rows, cols, values)
    start, end = H.getOwnershipRange()
    local = scipy.sparse.csr_matrix((values, (rows - start, cols)),
                                    shape=(end - start, H.getSize()[1]))
    local.sum_duplicates()
    local.sort_indices()
    C = PETSc.Mat().createAIJ(size=H.getSizes(), comm=H.getComm(), csr=(
        local.indptr.astype(PETSc.IntType), local.indices.astype(PETSc.IntType), local.data))
    C.assemble()
    H.axpy(1.0, C, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    C.destroy()


class StepPattern:
    """The reservation of one step: the states of its motion, until reserved in ``H``.

    Args:
        ipc: the ``ipctk`` module.
        mesh: the collision mesh.
        surface: the :class:`solver.contact.boundary.Surface` (owned rows, global dofs).
        free: 1 at the collision mesh's free dofs.
        distance: the pairs reserved are those closer than this in one of the states.
    """

    def __init__(self, ipc: ModuleType, bands: Bands, surface: Any, free: np.ndarray,
                 distance: float):
        self.ipc, self.bands, self.surface, self.free = ipc, bands, surface, free
        self.distance = distance
        self.states: list[np.ndarray] | None = None

    def begin(self, states: list[np.ndarray] | None) -> None:
        """A step through ``states`` (:func:`step_couplings`; ``None``: nothing to reserve)."""
        self.states = states

    def reserve(self, H: PETSc.Mat) -> None:
        """The step's pairs in ``H`` as zeros, once; kept for later while ``H`` has no values.

        (Before the run's first Jacobian: then at that Jacobian, before any preconditioner.)
        """
        if self.states is None or not H.assembled:
            return
        couplings = step_couplings(self.ipc, self.bands, self.states, self.distance)
        self.states = None
        comm = H.getComm().tompi4py()
        found = couplings is not None
        if comm.size > 1:  # (the addition is collective)
            found = comm.allreduce(found, op=MPI.LOR)
        if found:
            n = 3 * self.bands.n
            add_rows(self.surface, self.free, couplings if couplings is not None else
                     scipy.sparse.csr_matrix((n, n)), H, zeros=True)
