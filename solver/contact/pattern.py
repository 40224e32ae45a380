"""The surface contact's entries of the Jacobian: added to PETSc's matrix, reserved ahead.

The contact Hessian couples the vertices of every pair closer than ``d_hat`` (a point and a
triangle, two edges): entries the mesh's own pattern does not have. PETSc keeps a nonzero once
it is allocated, so the pattern only grows, and every growth makes the solver build its
preconditioner anew (:mod:`solver.nonlinear.evaluations`). A growth within a solve is the one
that hurts: L-BFGS applies a kept factorisation as its initial Hessian without a new Jacobian,
and PETSc 3.22 with MUMPS crashed there under ``mpirun``. So before each step's solve the
entries of every pair that may come within ``d_hat`` during the step are added as zeros
(:func:`step_couplings`): the IPC Toolkit's broad-phase candidates of the straight motion from
the step's start to its predictor, each box inflated by ``d_hat`` plus the largest
displacement of that motion. A Newton iterate that strays further still gets its entries; the
pattern then grows within the solve, as it did before.
"""

from __future__ import annotations

from typing import Any

from petsc4py import PETSc

import numpy as np

__all__ = ["add_owned", "step_couplings"]


def step_couplings(ipc: Any, mesh: Any, V0: np.ndarray, V1: np.ndarray, d_hat: float) -> Any:
    """The couplings of every candidate pair of the motion ``V0 -> V1``, as a matrix of ones.

    Args:
        ipc: the ``ipctk`` module.
        mesh: the ``ipctk.CollisionMesh`` of ``V0`` and ``V1`` (Fortran-ordered positions).
        V0: the positions at the step's start.
        V1: the positions at its predictor.
        d_hat: the barrier's activation distance.

    Returns:
        A SciPy CSR matrix over the collision mesh's dofs (``3 n``): 1 at the 3x3 blocks of
        every two vertices of one candidate pair (point-triangle, edge-edge, ...), or ``None``
        where there is none.
    """
    import scipy.sparse

    reach = float(np.linalg.norm(V1 - V0, axis=1).max()) if len(V0) else 0.0
    candidates = ipc.Candidates()
    candidates.build(mesh, V0, V1, d_hat + reach)
    E, F = mesh.edges, mesh.faces
    groups = [np.asarray(c.vertex_ids(E, F)) for kind in
              (candidates.vv_candidates, candidates.ev_candidates, candidates.ee_candidates,
               candidates.fv_candidates) for c in kind]
    if not groups:
        return None
    rows, cols = [], []
    for ids in groups:
        dofs = (3 * ids[ids >= 0][:, None] + np.arange(3)).ravel()
        rows.append(np.repeat(dofs, len(dofs)))
        cols.append(np.tile(dofs, len(dofs)))
    n = 3 * len(V0)
    r, c = np.concatenate(rows), np.concatenate(cols)
    return scipy.sparse.csr_matrix((np.ones(len(r)), (r, c)), shape=(n, n))


def add_owned(surface: Any, free: np.ndarray, hess: Any, H: PETSc.Mat, zeros: bool = False
              ) -> None:
    """Add the owned, free rows and free columns of ``hess`` to ``H``.

    ``hess`` is over the collision mesh's dofs (the surface's first, then an obstacle's, whose
    ``free`` is 0). The entries go into a matrix of their own (one CSR build) that is added to
    ``H``: inserting them into ``H`` one by one, where they are new nonzeros, makes PETSc
    reallocate ``H`` for each (seconds at 1e4 surface vertices); the addition merges the two
    patterns once. ``zeros``: every entry of ``hess``'s pattern, as a zero (a reservation).
    """
    import scipy.sparse

    rows = (3 * surface.owned[0][:, None] + np.arange(3)).ravel()
    rows = rows[free[rows] > 0]
    sub = hess[rows].tocoo()
    keep = (free[sub.col] > 0) & ((sub.data != 0.0) | zeros)
    start, end = H.getOwnershipRange()
    local = scipy.sparse.csr_matrix(
        (0.0 * sub.data[keep] if zeros else sub.data[keep],
         (surface.global_dofs[rows[sub.row[keep]]] - start, surface.global_dofs[sub.col[keep]])),
        shape=(end - start, H.getSize()[1]))
    local.sort_indices()
    C = PETSc.Mat().createAIJ(size=H.getSizes(), comm=H.getComm(), csr=(
        local.indptr.astype(PETSc.IntType), local.indices.astype(PETSc.IntType), local.data))
    C.assemble()
    H.axpy(1.0, C, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    C.destroy()
