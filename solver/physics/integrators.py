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
  ``v_{n+1} = (3 u_{n+1} - 4 u_n + u_{n-1})/(2h)`` for equal steps (second order; the
  variable-step formula after a change of step, an implicit-Euler step without history);
* ``quasi-static``: no inertia, loads ramped by ``s = t / t_end``, ``v = 0``;
* ``explicit-euler``: ``u_{n+1} = u_n + h v_n``, ``v_{n+1} = v_n + h a(u_n)``;
* ``symplectic-euler``: ``v_{n+1} = v_n + h a(u_n)``, ``u_{n+1} = u_n + h v_{n+1}``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, Protocol, TypeVar, runtime_checkable

if TYPE_CHECKING:
    from petsc4py import PETSc

__all__ = [
    "BDF2",
    "BDF2_MAX_RATIO",
    "ERROR_ESTIMATES",
    "EXPLICIT_INTEGRATORS",
    "INTEGRATORS",
    "ExplicitEuler",
    "ExplicitScheme",
    "ImplicitEuler",
    "ImplicitScheme",
    "QuasiStatic",
    "State",
    "Step",
    "SymplecticEuler",
    "make_integrator",
    "update_velocity",
]


BDF2_MAX_RATIO = 2.0
"""The longest BDF2 step, over the one before, taken as a BDF2 step (stable below 2.414)."""


V = TypeVar("V", covariant=True)
"""The space of a step's vectors: the time loop's PETSc Vecs, a model's arrays, positions."""
W = TypeVar("W")


@dataclass(frozen=True)
class Step(Generic[V]):
    """What a model and its terms may need to know of the step they are part of.

    The time loop's steps are ``Step[PETSc.Vec]``; a model hands its terms the step in their
    own space (:meth:`map`: the spring network's arrays, the contact points' positions).

    Attributes:
        t: the time at the end of the step; ``h`` its size.
        load_factor: ``s``, scaling loads and prescribed displacements.
        weight: the inertia weight ``w`` (0: no inertia).
        u_start: the displacement the step starts from (``u_n``).
        predictor: ``y`` (``None`` for explicit schemes).
        velocity: ``(c, base)``: the scheme's ``v_{n+1} = c/h (u_{n+1} - base)`` (``None`` for
            explicit schemes).
        v_start: the velocity the step starts from (``v_n``).
    """

    t: float
    h: float
    load_factor: float = 1.0
    weight: float = 0.0
    u_start: V | None = None
    predictor: V | None = None
    velocity: tuple[float, V] | None = None
    v_start: V | None = None

    def map(self, f: Callable[[V], W]) -> Step[W]:
        """The same step with ``f`` applied to each of its vectors (``None`` stays ``None``)."""
        def g(v: V | None) -> W | None:
            return None if v is None else f(v)

        velocity = None if self.velocity is None else (self.velocity[0], f(self.velocity[1]))
        return Step(self.t, self.h, self.load_factor, self.weight, g(self.u_start),
                    g(self.predictor), velocity, g(self.v_start))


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
    order: int
    """The order of the method whose local error :meth:`local_error` estimates (0: none)."""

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

    def local_error(self, state: State, h: float, u_new: PETSc.Vec, v_new: PETSc.Vec,
                    out: PETSc.Vec) -> bool:
        """Set ``out`` to an estimate of the step's local error in ``u`` (m).

        ``False``: the scheme has none (``out`` untouched).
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
    order = 1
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

    def local_error(self, state: State, h: float, u_new: PETSc.Vec, v_new: PETSc.Vec,
                    out: PETSc.Vec) -> bool:
        """``out = h/2 (v_{n+1} - v_n)``: the distance to the second-order trapezoidal step.

        That is ``u_{n+1} - u^T`` with ``u^T = u_n + h/2 (v_n + v_{n+1})`` from the same
        step's states (``u_{n+1} = u_n + h v_{n+1}``).
        """
        out.waxpy(-1.0, state.v, v_new)
        out.scale(0.5 * h)
        return True


class BDF2:
    """Second-order backward differentiation (variable steps), as an incremental potential.

    With ``r = h / h_n`` (this step over the one before), ``a = (1 + 2r)/(1 + r)`` and
    ``B(z) = (1 + r) z_n - r^2/(1 + r) z_{n-1}``, the formula applied to ``u' = v`` and
    ``M v' = f(u)`` reads ``a u_{n+1} - B(u) = h v_{n+1}`` and
    ``a v_{n+1} - B(v) = h M^{-1} f(u_{n+1})``; so ``u_{n+1} = y + h^2/a^2 M^{-1} f(u_{n+1})``,
    the minimiser of ``a^2/(2 h^2) ||u - y||_M^2 + Pi(u)`` with ``y = B(u)/a + h B(v)/a^2``.
    At ``r = 1``: ``y = (4 u_n - u_{n-1})/3 + 2h/9 (4 v_n - v_{n-1})``, ``w = 9/(4 h^2)``. It
    is zero-stable for ``r < 1 + sqrt 2``; a step without a predecessor, or more than
    :data:`BDF2_MAX_RATIO` times longer than it, is an implicit-Euler step.
    """

    name = "bdf2"
    order = 2
    load_factor = staticmethod(_full_load)
    _first = ImplicitEuler()

    @staticmethod
    def _ratio(state: State, h: float) -> float | None:
        """``r = h / h_n``, or ``None`` where the step is an implicit-Euler one."""
        if state.h_prev <= 0.0 or h > BDF2_MAX_RATIO * state.h_prev * (1 + 1e-12):
            return None
        return h / state.h_prev

    @staticmethod
    def _add_history(z: PETSc.Vec, z_prev: PETSc.Vec, r: float, out: PETSc.Vec,
                     scale: float) -> None:
        """``out += scale B(z)``, ``B(z) = (1 + r) z_n - r^2/(1 + r) z_{n-1}``."""
        out.axpy(scale * (1.0 + r), z)
        out.axpy(-scale * r * r / (1.0 + r), z_prev)

    def predictor(self, state: State, h: float, y: PETSc.Vec) -> None:
        """Set ``y = B(u)/a + h B(v)/a^2`` (BDF1 without history)."""
        r = self._ratio(state, h)
        if r is None:
            self._first.predictor(state, h, y)
            return
        a = (1.0 + 2.0 * r) / (1.0 + r)
        y.set(0.0)
        self._add_history(state.u, state.u_prev, r, y, 1.0 / a)
        self._add_history(state.v, state.v_prev, r, y, h / (a * a))

    def inertia_weight(self, state: State, h: float) -> float:
        """Return ``a^2 / h^2`` (``9/(4 h^2)`` at ``r = 1``; ``1/h^2`` without history)."""
        r = self._ratio(state, h)
        if r is None:
            return self._first.inertia_weight(state, h)
        return ((1.0 + 2.0 * r) / (1.0 + r) / h) ** 2

    def velocity_map(self, state: State, h: float, base: PETSc.Vec) -> float:
        """``v_{n+1} = (a u_{n+1} - B(u)) / h``: ``c = a``, ``base = B(u)/a``."""
        r = self._ratio(state, h)
        if r is None:
            return self._first.velocity_map(state, h, base)
        a = (1.0 + 2.0 * r) / (1.0 + r)
        base.set(0.0)
        self._add_history(state.u, state.u_prev, r, base, 1.0 / a)
        return a

    def local_error(self, state: State, h: float, u_new: PETSc.Vec, v_new: PETSc.Vec,
                    out: PETSc.Vec) -> bool:
        """``out = 2/9 h^3 u^(3)``, ``u^(3)`` from the velocities of the last two steps.

        ``u^(3) ~ 2 ((v_{n+1} - v_n)/h - (v_n - v_{n-1})/h_n) / (h + h_n)``; the
        implicit-Euler estimate for an implicit-Euler step.
        """
        if self._ratio(state, h) is None:
            return self._first.local_error(state, h, u_new, v_new, out)
        hp = state.h_prev
        c = 4.0 / 9.0 * h**3 / (h + hp)
        out.set(0.0)
        out.axpy(c / h, v_new)
        out.axpy(-c * (1.0 / h + 1.0 / hp), state.v)
        out.axpy(c / hp, state.v_prev)
        return True


class QuasiStatic:
    """The limit ``h -> inf``: no inertia, loads and prescribed values ramped by ``t/t_end``.

    Each step minimises ``Pi_s(u)`` from the previous equilibrium; the velocity is zero.
    """

    name = "quasi-static"
    order = 0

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

    def local_error(self, state: State, h: float, u_new: PETSc.Vec, v_new: PETSc.Vec,
                    out: PETSc.Vec) -> bool:
        """``False``: a sequence of equilibria has no time-stepping error."""
        return False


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


ERROR_ESTIMATES = tuple(name for name, cls in INTEGRATORS.items()
                        if getattr(cls, "order", 0) > 0)
"""The integrators with a local error estimate (``[time] tolerance``)."""


def make_integrator(name: str) -> Scheme:
    """Return the integrator called ``name`` (names as in ``[time] integrator``)."""
    try:
        return INTEGRATORS[name]()  # type: ignore[no-any-return]
    except KeyError:
        raise ValueError(
            f"unknown integrator {name!r}; known: {', '.join(INTEGRATORS)}"
        ) from None
