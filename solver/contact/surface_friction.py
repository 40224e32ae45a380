"""Lagged Coulomb friction between the surface contact's pairs (``[contact] self_friction``)."""

from __future__ import annotations

from typing import Any, TypeVar

from mpi4py import MPI

import numpy as np
import scipy.sparse

from solver.contact.band import Band, every_pair
from solver.contact.surface import FORCE_COLUMNS, SurfaceContact
from solver.physics.terms import EnergyTerm, Step

__all__ = ["SurfaceFriction"]

X = TypeVar("X")
H = TypeVar("H")


class SurfaceFriction(EnergyTerm[X, H]):
    """Lagged Coulomb friction between the surface's primitives (``[contact] self_friction``).

    ``D(x) = sum_k mu lambda_k f0(|T_k^T (u - u_n)|)`` over the pairs of the lagged set, with
    the normal forces ``lambda_k`` and tangent bases ``T_k`` of the barrier taken at the
    step's start (or at ``x`` by :meth:`update_lagging`) and IPC's smoothed ``f0`` at the slip
    ``eps_v h`` (``ipctk.FrictionPotential`` of the slips): the obstacles' scheme.
    """

    def __init__(self, contact: SurfaceContact[X, H], mu: float, friction_velocity: float):
        self.c, self.mu, self.eps_v = contact, mu, friction_velocity
        self._start = np.asfortranarray(contact.mesh.rest_positions)
        self._pairs: Any = None
        self._band: Band | None = None
        """The band the lagged pairs were found on (their indices are its own)."""
        self._forces = np.zeros(0)
        self._potential: Any = None

    def begin_step(self, step: Step[X]) -> None:
        """Lag at the start ``step.u_start``; the smoothing's slip is ``eps_v h``."""
        self._potential = self.c.ipc.FrictionPotential(self.eps_v * step.h)
        if step.u_start is not None:
            self._start = self.c.positions(step.u_start, step.t - step.h)
            self._lag(self._start)

    def _lag(self, V: np.ndarray) -> None:
        band, collisions = self.c.collisions(V)
        pairs = self.c.ipc.TangentialCollisions()
        pairs.build(band.mesh, band.at(V), collisions, self.c.barrier, self.mu)
        self._pairs, self._band = pairs, band
        self._forces = np.array([p.normal_force_magnitude for p in every_pair(pairs)])

    def update_lagging(self, x: X) -> float:
        """Normal forces and tangents at ``x``; the largest change relative to the largest.

        (On every rank its own pairs; the largest change and force over the ranks.)
        """
        before = self._forces
        self._lag(self.c.positions(x))
        comm = self.c.s.comm
        if not comm.allreduce(len(before) == len(self._forces), op=MPI.LAND):
            return 1.0
        change = float(np.abs(self._forces - before).max(initial=0.0))
        scale = float(np.abs(self._forces).max(initial=0.0))
        change, scale = comm.allreduce(change, op=MPI.MAX), comm.allreduce(scale, op=MPI.MAX)
        return float(comm.bcast(change / scale if scale else 0.0, root=0))

    def _here(self) -> bool:
        """Whether this rank holds lagged pairs."""
        return self._lagged() is not None

    def _lagged(self) -> tuple[Any, Band] | None:
        """This rank's lagged pairs and their band, if it holds any."""
        if self._pairs is None or self._pairs.empty() or self._band is None:
            return None
        return self._pairs, self._band

    def _on_band(self, x: X, what: str) -> Any:
        """The potential's ``what`` (``__call__``, ``gradient``, ``hessian``) on this rank's pairs.

        ``None`` where it has none. Collective: every rank calls it where any holds pairs.
        """
        V = self.c.positions(x)  # (collective: on every rank, pairs here or not)
        lagged = self._lagged()
        if lagged is None:
            return None
        pairs, band = lagged
        slip = band.at(V - self._start)
        if what == "hessian":
            return band.matrix(self._potential.hessian(pairs, band.mesh, slip,
                                                       self.c.ipc.PSDProjectionMethod.CLAMP))
        return getattr(self._potential, what)(pairs, band.mesh, slip)

    def terms(self, x: X) -> dict[str, float]:
        """``{"self_friction": D(x)}`` (``obstacle_<k>_friction`` for an obstacle)."""
        name = self.c.name.replace("contact", "friction")
        if not self.c.shares.anywhere(self._here()):
            return {name: 0.0}
        value = self._on_band(x, "__call__")
        return {name: self.c.shares.total(0.0 if value is None else float(value))}

    def gradient(self, x: X) -> np.ndarray:
        """``dD/dV`` over the whole collision mesh, the ranks' shares summed."""
        grad = self._on_band(x, "gradient")
        return self.c.shares.rows(self._band, None if grad is None else np.asarray(grad))

    def add_gradient(self, x: X, g: X) -> None:
        """``g += dD/dx`` at the owned surface vertices."""
        if self.c.shares.anywhere(self._here()):
            self.c.add_rows(self.gradient(x), g)

    def columns(self, x: X) -> dict[str, float]:
        """An obstacle's friction force on the body (added to its normal force)."""
        if self.c.obstacle is None or not self.c.shares.anywhere(self._here()):
            return dict.fromkeys(self.column_names(), 0.0)
        return dict(zip(FORCE_COLUMNS, map(float, self.c.force(x, self.gradient(x))),
                        strict=True))

    def column_names(self) -> list[str]:
        """The force columns, for an obstacle's friction."""
        return [] if self.c.obstacle is None else list(FORCE_COLUMNS)

    def add_hessian(self, x: X, H: H) -> None:
        """``H += d2D/dx2`` (projected to be positive semi-definite), assembled."""
        if self.c.shares.anywhere(self._here()):
            hess = self._on_band(x, "hessian")
            n = 3 * self.c.bands.n
            self.c.insert(scipy.sparse.csr_matrix((n, n)) if hess is None else hess, H)
        self.c.s.finish(H)
