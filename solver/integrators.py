"""Physics-free time-stepping formulas.

An integrator turns the state ``(u_n, v_n)`` and a step ``h`` into one minimisation

    u_{n+1} = argmin_u  w(h)/2 ||u - y||_M^2 + Pi_s(u),

by giving the predictor ``y``, the inertia weight ``w(h)``, the load factor ``s`` of the
potential at the new time, and the velocity update afterwards. It knows nothing of meshes,
materials or solvers; it only combines PETSc vectors.
"""

from __future__ import annotations

from typing import ClassVar, Protocol

from petsc4py import PETSc


class Integrator(Protocol):
    """The formulas of one time integrator."""

    name: ClassVar[str]

    def predictor(self, u: PETSc.Vec, v: PETSc.Vec, h: float, y: PETSc.Vec) -> None:
        """Write the predictor ``y`` (also the Newton initial guess)."""
        ...

    def inertia_weight(self, h: float) -> float:
        """Return ``w(h)``, the weight of ``1/2 ||u - y||_M^2`` (0: no inertia term)."""
        ...

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return the factor ``s`` that scales loads and prescribed values at ``t_new``."""
        ...

    def velocity(self, u_new: PETSc.Vec, u: PETSc.Vec, h: float, v: PETSc.Vec) -> None:
        """Overwrite ``v`` with the velocity at the new time."""
        ...


class ImplicitEuler:
    """Backward Euler: ``y = u_n + h v_n``, ``w = 1/h^2``, ``v_{n+1} = (u_{n+1} - u_n)/h``."""

    name: ClassVar[str] = "implicit-euler"

    def predictor(self, u: PETSc.Vec, v: PETSc.Vec, h: float, y: PETSc.Vec) -> None:
        """Set ``y = u_n + h v_n``."""
        y.waxpy(h, v, u)

    def inertia_weight(self, h: float) -> float:
        """Return ``1/h^2``."""
        return 1.0 / (h * h)

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return 1: loads act at full strength from the start."""
        return 1.0

    def velocity(self, u_new: PETSc.Vec, u: PETSc.Vec, h: float, v: PETSc.Vec) -> None:
        """Set ``v = (u_{n+1} - u_n) / h``."""
        v.waxpy(-1.0, u, u_new)
        v.scale(1.0 / h)


class QuasiStatic:
    """The limit ``h -> inf``: no inertia, loads ramped linearly, ``s = t / t_end``.

    Each step is the minimisation of ``Pi_s(u)`` started from the previous equilibrium; the
    velocity is reported as zero.
    """

    name: ClassVar[str] = "quasi-static"

    def predictor(self, u: PETSc.Vec, v: PETSc.Vec, h: float, y: PETSc.Vec) -> None:
        """Set ``y = u_n`` (the previous equilibrium)."""
        u.copy(y)

    def inertia_weight(self, h: float) -> float:
        """Return 0: no inertia term."""
        return 0.0

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return ``t_new / t_end``."""
        return min(1.0, t_new / t_end)

    def velocity(self, u_new: PETSc.Vec, u: PETSc.Vec, h: float, v: PETSc.Vec) -> None:
        """Set ``v = 0``."""
        v.set(0.0)


INTEGRATORS: dict[str, type] = {cls.name: cls for cls in (ImplicitEuler, QuasiStatic)}
"""Integrator classes by their scene name."""


def make_integrator(name: str) -> Integrator:
    """Return the integrator called ``name`` (names as in ``[time] integrator``)."""
    try:
        return INTEGRATORS[name]()  # type: ignore[no-any-return]
    except KeyError:
        raise ValueError(
            f"unknown integrator {name!r}; known: {', '.join(INTEGRATORS)}"
        ) from None
