"""Lagged Coulomb friction between the surface contact's pairs (``[contact] self_friction``)."""

from __future__ import annotations

from typing import Any, TypeVar

import numpy as np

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
        self._forces = np.zeros(0)
        self._potential: Any = None

    def begin_step(self, step: Step[X]) -> None:
        """Lag at the start ``step.u_start``; the smoothing's slip is ``eps_v h``."""
        self._potential = self.c.ipc.FrictionPotential(self.eps_v * step.h)
        if step.u_start is not None:
            self._start = self.c.positions(step.u_start, step.t - step.h)
            self._lag(self._start)

    def _lag(self, V: np.ndarray) -> None:
        ipc, c = self.c.ipc, self.c
        pairs = ipc.TangentialCollisions()
        pairs.build(c.mesh, V, c.collisions(V), c.barrier, self.mu)
        self._pairs = pairs
        self._forces = np.array([p.normal_force_magnitude for p in _every(pairs)])

    def update_lagging(self, x: X) -> float:
        """Normal forces and tangents at ``x``; the largest change relative to the largest."""
        before = self._forces
        self._lag(self.c.positions(x))
        change = 1.0
        if len(before) == len(self._forces):
            scale = float(np.abs(self._forces).max(initial=0.0))
            change = float(np.abs(self._forces - before).max(initial=0.0)) / scale if scale else 0.0
        return float(self.c.s.comm.bcast(change, root=0))

    def _slip(self, x: X) -> np.ndarray:
        return np.asfortranarray(self.c.positions(x) - self._start)

    def terms(self, x: X) -> dict[str, float]:
        """``{"self_friction": D(x)}`` (``obstacle_<k>_friction`` for an obstacle)."""
        name = self.c.name.replace("contact", "friction")
        if self._pairs is None or self._pairs.empty():
            return {name: 0.0}
        value = float(self._potential(self._pairs, self.c.mesh, self._slip(x)))
        return {name: self.c.s.comm.bcast(value, root=0)}

    def add_gradient(self, x: X, g: X) -> None:
        """``g += dD/dx`` at the owned surface vertices."""
        if self._pairs is not None and not self._pairs.empty():
            grad = self._potential.gradient(self._pairs, self.c.mesh, self._slip(x))
            self.c.add_rows(np.asarray(grad), g)

    def columns(self, x: X) -> dict[str, float]:
        """An obstacle's friction force on the body (added to its normal force)."""
        if self.c.obstacle is None or self._pairs is None or self._pairs.empty():
            return dict.fromkeys(self.column_names(), 0.0)
        grad = np.asarray(self._potential.gradient(self._pairs, self.c.mesh, self._slip(x)))
        return dict(zip(FORCE_COLUMNS, map(float, self.c.force(x, grad)), strict=True))

    def column_names(self) -> list[str]:
        """The force columns, for an obstacle's friction."""
        return [] if self.c.obstacle is None else list(FORCE_COLUMNS)

    def add_hessian(self, x: X, H: H) -> None:
        """``H += d2D/dx2`` (projected to be positive semi-definite), assembled."""
        if self._pairs is not None and not self._pairs.empty():
            hess = self._potential.hessian(self._pairs, self.c.mesh, self._slip(x),
                                           self.c.ipc.PSDProjectionMethod.CLAMP)
            self.c.insert(hess.tocsr(), H)
        self.c.s.finish(H)


def _every(pairs: Any) -> list[Any]:
    """The pairs of a collision set, of every kind."""
    return [*pairs.vv_collisions, *pairs.ev_collisions, *pairs.ee_collisions,
            *pairs.fv_collisions]
