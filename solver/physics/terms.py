"""Energy terms of the step's potential: one protocol, one sum (PolyFEM's forms are the model).

A time step minimises ``g(x) = sum_k g_k(x)``: inertia, elasticity (or springs), loads, and the
terms a scene declares (barrier, friction, damping, dashpots). Each term is a part with

* ``terms(x)``: its values by name (``{"contact": B, "friction": D}``: the energies
  ``steps.csv`` and the line search see);
* ``add_gradient(x, g)``, ``add_hessian(x, H)``: its first and second derivative, added to
  the model's vector and matrix (PETSc for the FEM, NumPy/SciPy for the mass-spring model);
* ``begin_step(step)``: the per-step hook (the step's :class:`Step`: ``t``, ``h``, the state
  it starts from, the scheme's velocity map);
* ``reserve(H)``: after ``begin_step``, before the step's solve: add to ``H``, as zeros, the
  entries the step's Hessians may need (the surface contact's pairs within reach), so that
  its pattern stays fixed while the solver works;
* ``update_lagging(x)``: refresh lagged quantities (friction's normal forces) at ``x``;
* ``max_step(x, dx)``: the largest fraction of ``dx`` every trial point may take (the step
  filter; ``limits_steps`` says whether the term ever limits); ``start_fraction(u, dx)``:
  how far along the path from the step's start to its first guess the term allows;
* ``can_be_infinite`` and ``repair(x)``: whether ``g_k`` is undefined somewhere, and how a
  first iterate is moved to where it is defined (contact points pushed out of obstacles);
* ``columns(x)`` and ``summary()``: what it adds to ``steps.csv`` and ``summary.json``.

:class:`EnergyTerm` gives the defaults, so a term writes only what it has. :class:`Terms` is the
one place where a model sums its terms; no model or loop names a term. Pure Python.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Generic, Protocol, TypeVar

from solver.physics.integrators import Step

__all__ = ["EnergyTerm", "GuessOps", "Report", "Step", "Term", "Terms", "free_first_guess",
           "solve_lagged"]

Report = dict[str, object]
"""A term's part of ``summary.json``: JSON values by key."""

X = TypeVar("X")
"""The space a term lives on: a model's state (its PETSc Vec, its flat NumPy array of dofs, or
the positions ``(n, 3)`` of contact points)."""
H = TypeVar("H")
"""What the term's Hessian is added to in that space (a PETSc Mat, a
:class:`solver.physics.spring_terms.SparseSum`, the ``(n, 3, 3)`` blocks of points)."""
X_in = TypeVar("X_in", contravariant=True)
H_in = TypeVar("H_in", contravariant=True)


class Term(Protocol[X_in, H_in]):
    """One energy term ``g_k`` of the step's potential, on the state space ``X_in``.

    ``Term[PETSc.Vec, PETSc.Mat]`` is a FEM term, ``Term[Array, SparseSum]`` a spring
    network's, ``Term[Array, Array]`` a contact part on points' positions; a term of one space
    is a type error in another (``mypy``).
    """

    can_be_infinite: bool
    limits_steps: bool

    def begin_step(self, step: Step[X_in]) -> None:
        """Fix the term for ``step``."""
        ...

    def reserve(self, H: H_in) -> None:
        """Add to ``H``, as zeros, the entries this step's Hessians may need."""
        ...

    def update_lagging(self, x: X_in) -> float:
        """Refresh the lagged quantities at ``x``; return their largest relative change."""
        ...

    def terms(self, x: X_in) -> dict[str, float]:
        """The term's values by name."""
        ...

    def add_gradient(self, x: X_in, g: X_in) -> None:
        """Add ``dg_k/dx`` to ``g``."""
        ...

    def add_hessian(self, x: X_in, H: H_in) -> None:
        """Add ``d2g_k/dx2`` to ``H``."""
        ...

    def max_step(self, x: X_in, dx: X_in) -> float:
        """The largest step fraction ``a <= 1`` along ``dx`` that keeps ``g_k`` defined."""
        ...

    def start_fraction(self, u: X_in, dx: X_in) -> float:
        """The fraction ``a <= 1`` of the path from the step's start ``u`` to ``u + dx``.

        The path to the step's first guess must stay admissible (continuous collision
        detection); the first guess is pulled back to ``u + a dx``.
        """
        ...

    def repair(self, x: X_in) -> int:
        """Move ``x`` to where ``g_k`` is defined; return how many entries moved."""
        ...

    def columns(self, x: X_in) -> dict[str, float]:
        """The ``steps.csv`` columns of the state ``x``."""
        ...

    def column_names(self) -> list[str]:
        """The names :meth:`columns` gives, in order."""
        ...

    def summary(self) -> Report | None:
        """The term's part of ``summary.json`` (``None``: nothing)."""
        ...


class EnergyTerm(Generic[X, H]):
    """The defaults of :class:`Term`: defined everywhere, no limit, no lag, no outputs."""

    can_be_infinite = False
    limits_steps = False

    def begin_step(self, step: Step[X]) -> None:
        """Nothing to fix."""

    def reserve(self, H: H) -> None:
        """Its entries are the model's own (the mesh's pattern)."""

    def update_lagging(self, x: X) -> float:
        """Nothing lagged."""
        return 0.0

    def add_hessian(self, x: X, H: H) -> None:
        """Linear terms have none."""

    def max_step(self, x: X, dx: X) -> float:
        """No limit."""
        return 1.0

    def start_fraction(self, u: X, dx: X) -> float:
        """Any first guess."""
        return 1.0

    def repair(self, x: X) -> int:
        """Defined everywhere."""
        return 0

    def columns(self, x: X) -> dict[str, float]:
        """No columns."""
        return {}

    def column_names(self) -> list[str]:
        """No columns."""
        return []

    def summary(self) -> Report | None:
        """Nothing to report."""
        return None


S = TypeVar("S", bound="Solved")


class Solved(Protocol):
    """A solve's outcome that another can follow.

    The solvers' :class:`solver.nonlinear.solve_result.SolveResult` is one.
    """

    @property
    def converged(self) -> bool:
        """True if the solve converged."""
        ...

    def then(self: S, again: S) -> S:
        """This outcome followed by ``again`` (counts added)."""
        ...


def solve_lagged(solve: Callable[[], S], terms: Terms[X, H], x: X, refreshes: int,
                 tolerance: float) -> S:
    """``solve()``, then refresh the lagged quantities at the solution and solve again.

    At most ``refreshes`` times, while the lagged quantities at the solution ``x`` change by
    more than ``tolerance`` (relative) from those the solve used. Friction lagged at the step's
    start has no normal force in the step a contact begins; refreshing it at the solution gives
    that step its friction (PolyFEM's friction iterations).
    """
    result = solve()
    for _ in range(refreshes):
        if not result.converged or terms.update_lagging(x) <= tolerance:
            break
        result = result.then(solve())
    return result


V = TypeVar("V")


class GuessOps(Protocol[V]):
    """The vector operations :func:`free_first_guess` needs, on a model's own vectors."""

    def minus(self, a: V, b: V) -> V:
        """A new vector ``a - b``."""
        ...

    def prescribed(self, u: V) -> V:
        """A new copy of ``u`` with the step's prescribed values."""
        ...

    def blend(self, x: V, base: V, a: float) -> None:
        """``x = base + a (x - base)``, in place."""
        ...


def free_first_guess(terms: Terms[V, H], u: V, x: V, ops: GuessOps[V]) -> bool:
    """Move the first guess ``x`` to a point reached from the step's start ``u`` by a free path.

    The straight path ``u -> x`` free of contact (:meth:`Terms.start_fraction`): ``x`` is
    kept. Otherwise the path goes in two legs. First the prescribed values move alone, the
    rest of the body at rest, to ``x_D`` (the obstacles along their own motion); where that
    leg is not free the step cannot start (``False``: a moving obstacle or a prescribed motion
    crosses the body whatever it does). Then the free dofs move from ``x_D`` towards ``x``, as
    far as :meth:`Terms.max_step` allows: ``x = x_D + a (x - x_D)``. Pulling the whole path
    back and then re-applying the prescribed values would move those values again by a step
    no check has seen, to within round-off of another surface.
    """
    if terms.start_fraction(u, ops.minus(x, u)) >= 1.0:
        return True
    x_d = ops.prescribed(u)
    if terms.start_fraction(u, ops.minus(x_d, u)) < 1.0:
        return False
    ops.blend(x, x_d, terms.max_step(x_d, ops.minus(x, x_d)))
    return True


COMBINED: dict[str, Callable[[float, float], float]] = {
    "min_distance": min,
    **dict.fromkeys(("contact_energy", "contact_force_x", "contact_force_y", "contact_force_z"),
                    lambda a, b: a + b),
}
"""How a ``steps.csv`` column that several terms report is combined."""


class Terms(Generic[X, H]):
    """The sum ``g = sum_k g_k`` of a model's terms, in the order they were added."""

    def __init__(self, terms: Iterable[Term[X, H]] = ()):
        self.items: list[Term[X, H]] = list(terms)

    def add(self, term: Term[X, H]) -> None:
        """Add ``term`` to the sum."""
        self.items.append(term)

    def begin_step(self, step: Step[X]) -> None:
        """Every term's per-step hook."""
        for term in self.items:
            term.begin_step(step)

    def reserve(self, H: H) -> None:
        """Every term's entries of the step's Hessians, as zeros."""
        for term in self.items:
            term.reserve(H)

    def update_lagging(self, x: X) -> float:
        """Every term's lagged quantities at ``x``; the largest relative change."""
        return max((term.update_lagging(x) for term in self.items), default=0.0)

    def values(self, x: X) -> dict[str, float]:
        """Every term's values by name (``g(x)`` is their sum)."""
        out: dict[str, float] = {}
        for term in self.items:
            out.update(term.terms(x))
        return out

    def add_gradient(self, x: X, g: X) -> None:
        """Add every term's gradient to ``g``."""
        for term in self.items:
            term.add_gradient(x, g)

    def add_hessian(self, x: X, H: H) -> None:
        """Add every term's Hessian to ``H``."""
        for term in self.items:
            term.add_hessian(x, H)

    @property
    def limits_steps(self) -> bool:
        """Some term limits the line search's steps."""
        return any(term.limits_steps for term in self.items)

    @property
    def can_be_infinite(self) -> bool:
        """Some term is undefined somewhere (``ln J``, points inside obstacles)."""
        return any(term.can_be_infinite for term in self.items)

    def max_step(self, x: X, dx: X) -> float:
        """The largest step fraction along ``dx`` every term allows (1: no limit)."""
        return min((t.max_step(x, dx) for t in self.items if t.limits_steps), default=1.0)

    def start_fraction(self, u: X, dx: X) -> float:
        """The fraction of the path from ``u`` to the first guess ``u + dx`` every term allows."""
        return min((t.start_fraction(u, dx) for t in self.items), default=1.0)

    def repair(self, x: X) -> int:
        """Move ``x`` to where every term is defined; return how many entries moved."""
        return sum(term.repair(x) for term in self.items)

    def columns(self, x: X) -> dict[str, float]:
        """Every term's ``steps.csv`` columns of the state ``x``.

        A column that several terms report is combined by :data:`COMBINED` (the smallest gap
        of all, the sum of the contact energies).
        """
        out: dict[str, float] = {}
        for term in self.items:
            for name, value in term.columns(x).items():
                out[name] = COMBINED[name](out[name], value) if name in out else value
        return out

    def column_names(self) -> list[str]:
        """The names of :meth:`columns`, in order (each once)."""
        return list(dict.fromkeys(name for term in self.items for name in term.column_names()))

    def summary(self) -> Report:
        """The terms' parts of ``summary.json`` by key.

        Two terms that report the same key (the contact of several kinds of obstacle) share
        it: the first term's entries stand, lists (the obstacles) are joined.
        """
        out: Report = {}
        for term in self.items:
            for key, value in (term.summary() or {}).items():
                first = out.get(key)
                if isinstance(first, dict) and isinstance(value, dict):
                    value = _shared(first, value)
                out[key] = value
        return out


def _shared(first: dict[str, object], then: dict[str, object]) -> dict[str, object]:
    """Two terms' entries under one key: the first's stand, lists are joined."""
    out = {**then, **first}
    for k, v in then.items():
        before = first.get(k)
        if isinstance(v, list) and isinstance(before, list):
            out[k] = before + v
    return out
