"""The energy, momentum and centre-of-mass columns of a state, for any discretisation.

With the mass ``M`` (consistent, lumped or nodal), the reference positions ``X`` and the state
``(u, v)``:

* kinetic energy ``K = 1/2 v^T M v``; elastic ``Psi(u)``; load potential ``-s f . u``;
* momentum ``p_c = sum_i (M v)_i`` over the dofs of component ``c``;
* centre of mass ``sum_i (M (X + u))_i / m`` per component, ``m`` the total mass.
"""

from __future__ import annotations

from collections.abc import Callable

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

__all__ = ["ENERGY_COLUMNS", "Diagnostics", "all_finite", "bounding_box"]


ENERGY_COLUMNS = ("kinetic", "elastic", "potential", "total_energy", "momentum_x", "momentum_y",
                  "momentum_z", "com_x", "com_y", "com_z")
"""The model-wide ``steps.csv`` columns :meth:`Diagnostics.record` gives, in order (a column
added here reaches the file: :data:`solver.io.output.STEP_COLUMNS` includes them)."""


class Diagnostics:
    """The columns of ``steps.csv`` that describe a state.

    Args:
        comm: the communicator of the vectors.
        X: the reference coordinates of the dof nodes (a Vec laid out like ``u``).
        mass_mult: ``mass_mult(x, y)`` sets ``y = M x``.
        elastic: ``Psi(u)``.
        potential: the load potential of ``u``.
        load_norm1: ``||f||_1`` of the external load (0 without loads).
    """

    def __init__(self, comm: MPI.Comm, X: PETSc.Vec, mass_mult: Callable[[PETSc.Vec, PETSc.Vec],
                 None], elastic: Callable[[PETSc.Vec], float],
                 potential: Callable[[PETSc.Vec], float], load_norm1: float):
        self.comm, self.X, self.mass_mult = comm, X, mass_mult
        self.elastic, self.potential, self.load_norm1 = elastic, potential, load_norm1
        self._work, self._Mw = X.duplicate(), X.duplicate()
        ones = X.duplicate()
        ones.set(1.0)
        self.total_mass = float(self._component_sums(ones)[0])

    def _component_sums(self, w: PETSc.Vec) -> np.ndarray:
        """Return ``sum_i (M w)_i`` per component: ``int rho w dx`` for each direction."""
        self.mass_mult(w, self._Mw)
        local = self._Mw.getArray(readonly=True).reshape(-1, 3).sum(axis=0)
        return np.asarray(self.comm.allreduce(local, op=MPI.SUM))

    def record(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """Return the energies, momentum and centre of mass of ``(u, v)``."""
        self.mass_mult(v, self._Mw)
        kinetic = 0.5 * v.dot(self._Mw)
        momentum = self._component_sums(v)
        self._work.waxpy(1.0, self.X, u)
        com = self._component_sums(self._work) / self.total_mass
        elastic, potential = self.elastic(u), self.potential(u)
        values = (kinetic, elastic, potential, kinetic + elastic + potential, *momentum, *com)
        return dict(zip(ENERGY_COLUMNS, map(float, values), strict=True))

    def diameter(self) -> float:
        """The diagonal of the bounding box of ``X``."""
        lo, hi = bounding_box(self.X.getArray(readonly=True).reshape(-1, 3), self.comm)
        return float(np.linalg.norm(hi - lo))

    def reference_energy(self, first: dict[str, float]) -> float:
        """``E_ref = K_0 + |Psi_0| + ||f||_1 * diameter``, the scale of bounded motions."""
        return max(first["kinetic"] + abs(first["elastic"]) + self.load_norm1 * self.diameter(),
                   1e-300)


def bounding_box(points: np.ndarray, comm: MPI.Comm) -> np.ndarray:
    """The corners ``[lo, hi]`` of the box around the points of every rank."""
    lo, hi = np.empty(3), np.empty(3)
    comm.Allreduce(points.min(axis=0) if len(points) else np.full(3, np.inf), lo, op=MPI.MIN)
    comm.Allreduce(points.max(axis=0) if len(points) else np.full(3, -np.inf), hi, op=MPI.MAX)
    return np.array([lo, hi])


def all_finite(vecs: list[PETSc.Vec], comm: MPI.Comm) -> bool:
    """True if every entry of every vector is finite, on every rank."""
    local = all(bool(np.isfinite(v.getArray(readonly=True)).all()) for v in vecs)
    return bool(comm.allreduce(local, op=MPI.LAND))
