"""Physics-free time-stepping formulas.

An *implicit* integrator turns the state and a step ``h`` into one minimisation

    u_{n+1} = argmin_u  w(h)/2 ||u - y||_M^2 + Pi_s(u),

by giving the predictor ``y``, the inertia weight ``w``, the load factor ``s`` and the velocity
update afterwards. An *explicit* integrator advances ``(u, v)`` from an acceleration
``a(u) = M^{-1} (f - dPsi(u))`` evaluated by the caller with the lumped mass. Neither knows
meshes, materials or solvers: they only combine PETSc vectors.

Integrators (``[time] integrator``):

* ``implicit-euler``: ``y = u_n + h v_n``, ``w = 1/h^2``, ``v_{n+1} = (u_{n+1} - u_n)/h``;
* ``bdf2``: ``y = (4 u_n - u_{n-1})/3 + 2h/9 (4 v_n - v_{n-1})``, ``w = 9/(4 h^2)``,
  ``v_{n+1} = (3 u_{n+1} - 4 u_n + u_{n-1})/(2h)`` (second order; a step whose predecessor had
  another size, or none, is an implicit-Euler step);
* ``quasi-static``: no inertia, loads ramped by ``s = t / t_end``, ``v = 0``;
* ``explicit-euler``: ``u_{n+1} = u_n + h v_n``, ``v_{n+1} = v_n + h a(u_n)``;
* ``symplectic-euler``: ``v_{n+1} = v_n + h a(u_n)``, ``u_{n+1} = u_n + h v_{n+1}``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

if TYPE_CHECKING:
    from petsc4py import PETSc

__all__ = [
    "BDF2",
    "EXPLICIT_INTEGRATORS",
    "INTEGRATORS",
    "ExplicitEuler",
    "ExplicitScheme",
    "ImplicitEuler",
    "ImplicitScheme",
    "QuasiStatic",
    "State",
    "SymplecticEuler",
    "make_integrator",
    "update_velocity",
]


@dataclass
class State:
    """The time-stepping state: ``(u_n, v_n)`` and, for multistep formulas, the step before."""

    u: PETSc.Vec
    v: PETSc.Vec
    u_prev: PETSc.Vec
    v_prev: PETSc.Vec
    h_prev: float = 0.0
    """The size of the step that led to ``(u, v)``; 0 at the start (no history)."""

    def advance(self, u_new: PETSc.Vec, v_new: PETSc.Vec, h: float) -> None:
        """Shift the history and make ``(u_new, v_new)`` the current state."""
        self.u.copy(self.u_prev)
        self.v.copy(self.v_prev)
        u_new.copy(self.u)
        v_new.copy(self.v)
        self.h_prev = h


@runtime_checkable
class ImplicitScheme(Protocol):
    """A step as one minimisation: predictor ``y``, inertia weight ``w``, load factor ``s``.

    ``u_{n+1} = argmin_u w/2 ||u - y||_M^2 + Pi_s(u)``, then the velocity update.
    """

    name: str

    def predictor(self, state: State, h: float, y: PETSc.Vec) -> None:
        """Set the predictor ``y`` of a step of size ``h``."""
        ...

    def inertia_weight(self, state: State, h: float) -> float:
        """Return ``w``."""
        ...

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return ``s`` for the step that ends at ``t_new``."""
        ...

    def velocity_map(self, state: State, h: float, base: PETSc.Vec) -> float:
        """Return ``c`` and set ``base`` so that ``v_{n+1} = c/h (u_{n+1} - base)``.

        The velocity as an affine function of the unknown: :func:`update_velocity` applies
        it, and a dissipation potential (Rayleigh damping) is written with it.
        """
        ...


def update_velocity(scheme: ImplicitScheme, state: State, h: float, u_new: PETSc.Vec,
                    v_new: PETSc.Vec) -> None:
    """Set ``v_{n+1} = c/h (u_{n+1} - base)`` from the scheme's :meth:`velocity_map`."""
    c = scheme.velocity_map(state, h, v_new)
    v_new.aypx(-1.0, u_new)
    v_new.scale(c / h)


Acceleration = Callable[["PETSc.Vec", "PETSc.Vec"], None]
"""``acceleration(u, a)`` writes ``a = M^{-1} (f - dPsi(u))``, zero on constrained dofs."""


@runtime_checkable
class ExplicitScheme(Protocol):
    """A step without a solve: ``(u, v)`` advanced from the acceleration (lumped mass)."""

    name: str

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return ``s`` for the step that ends at ``t_new``."""
        ...

    def step(self, state: State, h: float, acceleration: Acceleration, work: PETSc.Vec,
             u_new: PETSc.Vec, v_new: PETSc.Vec) -> None:
        """Set ``(u_new, v_new)`` from ``state``; ``work`` is scratch space."""
        ...


def _full_load(t_new: float, t_end: float) -> float:
    return 1.0


class ImplicitEuler:
    """Backward Euler: first order, dissipative, stable for every ``h``."""

    name = "implicit-euler"
    load_factor = staticmethod(_full_load)

    def predictor(self, state: State, h: float, y: PETSc.Vec) -> None:
        """Set ``y = u_n + h v_n``."""
        y.waxpy(h, state.v, state.u)

    def inertia_weight(self, state: State, h: float) -> float:
        """Return ``1/h^2``."""
        return 1.0 / (h * h)

    def velocity_map(self, state: State, h: float, base: PETSc.Vec) -> float:
        """``v_{n+1} = (u_{n+1} - u_n) / h``: ``c = 1``, ``base = u_n``."""
        state.u.copy(base)
        return 1.0


class BDF2:
    """Second-order backward differentiation, written as an incremental potential.

    From ``(3 u_{n+1} - 4 u_n + u_{n-1}) / (2h) = v_{n+1}`` and
    ``(3 v_{n+1} - 4 v_n + v_{n-1}) / (2h) = M^{-1} f(u_{n+1})`` follows
    ``u_{n+1} = y + 4/9 h^2 M^{-1} f(u_{n+1})``, the minimiser of
    ``9/(8 h^2) ||u - y||_M^2 + Pi(u)``. A step without a predecessor of the same size is an
    implicit-Euler step.
    """

    name = "bdf2"
    load_factor = staticmethod(_full_load)
    _first = ImplicitEuler()

    @staticmethod
    def _has_history(state: State, h: float) -> bool:
        return state.h_prev > 0.0 and abs(state.h_prev - h) <= 1e-12 * h

    def predictor(self, state: State, h: float, y: PETSc.Vec) -> None:
        """Set ``y = (4 u_n - u_{n-1})/3 + 2h/9 (4 v_n - v_{n-1})`` (BDF1 without history)."""
        if not self._has_history(state, h):
            self._first.predictor(state, h, y)
            return
        y.set(0.0)
        y.axpy(4.0 / 3.0, state.u)
        y.axpy(-1.0 / 3.0, state.u_prev)
        y.axpy(8.0 * h / 9.0, state.v)
        y.axpy(-2.0 * h / 9.0, state.v_prev)

    def inertia_weight(self, state: State, h: float) -> float:
        """Return ``9/(4 h^2)`` (``1/h^2`` without history)."""
        if not self._has_history(state, h):
            return self._first.inertia_weight(state, h)
        return 9.0 / (4.0 * h * h)

    def velocity_map(self, state: State, h: float, base: PETSc.Vec) -> float:
        """``v_{n+1} = (3 u_{n+1} - 4 u_n + u_{n-1}) / (2h)``.

        That is ``c = 3/2`` and ``base = (4 u_n - u_{n-1}) / 3`` (BDF1 without history).
        """
        if not self._has_history(state, h):
            return self._first.velocity_map(state, h, base)
        base.set(0.0)
        base.axpy(4.0 / 3.0, state.u)
        base.axpy(-1.0 / 3.0, state.u_prev)
        return 1.5


class QuasiStatic:
    """The limit ``h -> inf``: no inertia, loads and prescribed values ramped by ``t/t_end``.

    Each step minimises ``Pi_s(u)`` from the previous equilibrium; the velocity is zero.
    """

    name = "quasi-static"

    def predictor(self, state: State, h: float, y: PETSc.Vec) -> None:
        """Set ``y = u_n`` (the previous equilibrium)."""
        state.u.copy(y)

    def inertia_weight(self, state: State, h: float) -> float:
        """Return 0: no inertia term."""
        return 0.0

    def load_factor(self, t_new: float, t_end: float) -> float:
        """Return ``t_new / t_end``."""
        return min(1.0, t_new / t_end)

    def velocity_map(self, state: State, h: float, base: PETSc.Vec) -> float:
        """``v = 0``: ``c = 0`` (``base = u_n``)."""
        state.u.copy(base)
        return 0.0


class ExplicitEuler:
    """Forward Euler with the lumped mass: no solve; stable only for small ``h``."""

    name = "explicit-euler"
    load_factor = staticmethod(_full_load)

    def step(self, state: State, h: float, acceleration: Acceleration, work: PETSc.Vec,
             u_new: PETSc.Vec, v_new: PETSc.Vec) -> None:
        """Set ``u_{n+1} = u_n + h v_n`` and ``v_{n+1} = v_n + h a(u_n)``."""
        acceleration(state.u, work)
        u_new.waxpy(h, state.v, state.u)
        v_new.waxpy(h, work, state.v)


class SymplecticEuler:
    """Semi-implicit (symplectic) Euler: velocity first, then position with the new velocity."""

    name = "symplectic-euler"
    load_factor = staticmethod(_full_load)

    def step(self, state: State, h: float, acceleration: Acceleration, work: PETSc.Vec,
             u_new: PETSc.Vec, v_new: PETSc.Vec) -> None:
        """Set ``v_{n+1} = v_n + h a(u_n)`` and ``u_{n+1} = u_n + h v_{n+1}``."""
        acceleration(state.u, work)
        v_new.waxpy(h, work, state.v)
        u_new.waxpy(h, v_new, state.u)


Scheme = ImplicitScheme | ExplicitScheme

INTEGRATORS: dict[str, type] = {
    cls.name: cls for cls in (ImplicitEuler, BDF2, QuasiStatic, ExplicitEuler, SymplecticEuler)
}
"""Integrator classes by their scene name (the one list)."""

EXPLICIT_INTEGRATORS = tuple(name for name, cls in INTEGRATORS.items()
                             if not isinstance(cls(), ImplicitScheme))
"""The integrators without a nonlinear solve; they need the lumped mass."""


def make_integrator(name: str) -> Scheme:
    """Return the integrator called ``name`` (names as in ``[time] integrator``)."""
    try:
        return INTEGRATORS[name]()  # type: ignore[no-any-return]
    except KeyError:
        raise ValueError(
            f"unknown integrator {name!r}; known: {', '.join(INTEGRATORS)}"
        ) from None
