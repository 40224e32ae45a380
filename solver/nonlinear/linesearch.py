"""The decisions of the energy line search, shared by every Newton of the package (no PETSc).

A Newton iteration at ``x`` with the direction ``d`` (trial points ``x + a d``) offers the
decrement ``delta = -dg(x) . d``. The policy here decides, from ``g(x)``, ``delta`` and the
magnitude ``scale = sum_k |g_k(x)|`` of the energy terms ``g = sum_k g_k``:

* **reversal**: ``delta < 0`` (negative curvature made ``d`` an ascent direction): search
  along ``-d`` instead (:func:`oriented`);
* **round-off stop**: ``delta <= ROUNDOFF_DECREMENT * scale``: no trial point can show an Armijo
  decrease above the round-off of ``g``; the iterate is converged (``"roundoff"``), after the
  direction offered there is taken in full if it lowers ``||dg||`` (:func:`accept_last_step`:
  after Newton's quadratic convergence that step removes the error ``g`` could not see);
* **residual switch**: ``delta <= GRADIENT_SWITCH * scale`` and the previous line search
  stalled (gained less than ``STALL`` of the decrement it was offered), or a backtracking
  search failed at such a decrement: finish with full Newton steps accepted while ``||dg||``
  decreases (``"switch"``, :func:`polish`), as PolyFEM does near convergence; also where a
  whole step fails the Armijo test and ``g``'s round-off, measured along the ray, is a tenth of
  ``delta`` or more (:func:`blind`: the energy cannot judge that step, the residual can);
* **polish acceptance**: the polish converges when ``||dg|| <= target``, or when ``||dg||``
  stops decreasing (its own round-off floor) while the Newton correction is below
  ``POLISH_STEP ||x||``;
* **step filters**: a term defined only on part of the space (contact) scales the direction
  by the largest fraction it allows (``Energy.max_step``); for energies undefined somewhere
  (``ln J`` at ``J <= 0``) the direction is halved until ``g`` is finite at the full trial
  step (:func:`shorten`), before any Armijo test sees a non-finite value.

:func:`backtrack` is the Armijo rule ``g(x + a d) <= g(x) - c a delta``, and :func:`newton` a
complete Newton minimiser over NumPy arrays (the mass-spring model's) built from these pieces;
the FEM solver applies the same policy inside PETSc's line-search pre-check
(:mod:`solver.nonlinear.snes`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

__all__ = [
    "ARMIJO",
    "GRADIENT_SWITCH",
    "MAX_HALVINGS",
    "MIN_STEP",
    "NOISE_PROBE",
    "POLISH_MAX_IT",
    "POLISH_STEP",
    "ROUNDOFF_DECREMENT",
    "STALL",
    "Energy",
    "EnergyPolicy",
    "NewtonOutcome",
    "accept_last_step",
    "backtrack",
    "best_fraction",
    "blind",
    "contact_step",
    "ending",
    "finish_kept",
    "linear_stop",
    "newton",
    "oriented",
    "polish",
    "shorten",
]

ROUNDOFF_DECREMENT = 1e-13
"""Relative Newton decrement at which an iterate is converged to the round-off of ``g``."""

GRADIENT_SWITCH = 1e-6
"""Relative decrement under which a stalled energy line search switches to the residual."""

STALL = 1e-3
"""A line search that gains less than this fraction of the offered decrement has stalled."""

POLISH_MAX_IT = 8
"""Residual-decreasing Newton steps allowed after the switch."""

POLISH_STEP = 1e-8
"""Relative Newton correction under which a residual at its floor counts as converged."""

RAY_HALVINGS = 30
"""Halvings :func:`best_fraction` tries along a filtered direction (``2^-30``)."""

MAX_HALVINGS = 60
"""Halvings of a direction allowed by :func:`shorten` (``2^-60``: below any useful step)."""

NOISE_PROBE = 1e-3
"""The step fraction at which :func:`blind` measures the round-off of ``g`` along a ray."""

ARMIJO = 1e-4
"""Sufficient-decrease constant ``c`` of :func:`backtrack` (PETSc's ``bt`` default too)."""

MIN_STEP = 1e-12
"""Smallest step fraction :func:`backtrack` tries before it gives up."""


def oriented(decrement: float) -> tuple[float, bool]:
    """Return ``(|delta|, reversed)``: a negative decrement means the direction must be reversed.

    Args:
        decrement: ``delta = -dg . d`` of the direction ``d``.
    """
    return (-decrement, True) if decrement < 0.0 else (decrement, False)


class EnergyPolicy:
    """The stop and switch decisions of one solve, from one Newton direction to the next.

    Args:
        can_switch: whether the solver can finish with residual (polish) steps.
    """

    def __init__(self, can_switch: bool = True):
        self.can_switch = can_switch
        self.begin()

    def begin(self) -> None:
        """Forget the previous iterations (call at the start of every solve)."""
        self.relative_decrement = math.inf
        self._g_previous = math.inf
        self._decrement_previous = math.inf

    def examine(self, g: float, scale: float, decrement: float) -> str | None:
        """Return ``"roundoff"``, ``"switch"`` or ``None`` (search on) for a new direction.

        Args:
            g: the energy at the iterate.
            scale: the sum of the magnitudes of the energy's terms there.
            decrement: the (oriented, non-negative) decrement of the direction.
        """
        self.relative_decrement = decrement / scale if scale > 0.0 else 0.0
        stalled = self._g_previous - g < STALL * self._decrement_previous
        self._g_previous, self._decrement_previous = g, decrement
        if decrement <= ROUNDOFF_DECREMENT * scale:
            return "roundoff"
        if self.can_switch and stalled and decrement <= GRADIENT_SWITCH * scale:
            return "switch"
        return None

    def switch_after_failure(self) -> bool:
        """True when a failed line search was offered a decrement at the switch level."""
        return self.can_switch and self.relative_decrement <= GRADIENT_SWITCH


def accept_last_step(norm: float, trial_norm: float) -> bool:
    """At the round-off stop: take the offered step if ``||dg||`` falls from ``norm``.

    ``trial_norm`` is ``||dg||`` at the full step; a non-finite one is refused.
    """
    return trial_norm < norm


def linear_stop(stop: str | None, linear_converged: bool,
                preconditioner_failed: bool = False) -> str | None:
    """The pre-check's stop once the linear solve is known.

    A round-off stop on a direction from a Krylov solve that failed is no convergence, and a
    preconditioner that broke down (a zero pivot) gives no direction at all: both stop the
    solve as a failed linear solve (``"linear"``), which the step solver retries with another
    linear solver (:class:`solver.nonlinear.auto.LinearFallback`).
    """
    if preconditioner_failed or (stop == "roundoff" and not linear_converged):
        return "linear"
    return stop


def ending(stop: str | None, failed_search: bool, switch_after_failure: bool) -> str:
    """How a solve ends once PETSc's SNES has returned.

    Args:
        stop: the pre-check's stop (``"roundoff"``, ``"switch"``, ``"linear"`` or ``None``).
        failed_search: SNES returned ``DIVERGED_LINE_SEARCH``.
        switch_after_failure: :meth:`EnergyPolicy.switch_after_failure`.

    Returns:
        ``"last-step"``: converged at the round-off of ``g``; the direction offered there is
        taken if it lowers ``||dg||`` (:func:`accept_last_step`), and a quasi-Newton solve is
        finished to the tolerance (:func:`finish_kept`); ``"linear"``: a failed linear solve;
        ``"polish"``: residual-decreasing Newton steps decide (:func:`polish`); ``"as-is"``:
        SNES's own reason stands.
    """
    if stop == "roundoff":
        return "last-step"
    if stop in ("linear", "interrupted"):
        return stop
    if stop == "switch" or (failed_search and switch_after_failure):
        return "polish"
    return "as-is"


def finish_kept(chord: Callable[[], int], residual_norm: Callable[[], float], target: float,
                newton: Callable[[], int]) -> int:
    """Finish a quasi-Newton solve stopped at the round-off of ``g``, to the SNES tolerance.

    L-BFGS converges slowly where ``g`` can no longer judge a step: first chord steps on the
    kept Jacobian and factorisation (``chord``, each a residual and a back-substitution); where
    they stall above ``target`` (an aged factorisation after large steps), Newton steps on a
    fresh Jacobian (``newton``). Each returns the steps it took; so does this function.
    """
    steps = chord()
    if residual_norm() <= target:
        return steps
    return steps + newton()


def shorten(finite_at_full_step: Callable[[], bool], halve: Callable[[], None]) -> int:
    """Halve the direction until the energy is finite at the full trial step.

    Args:
        finite_at_full_step: evaluates ``g(x + d)`` for the current ``d``; True if finite.
        halve: replaces ``d`` by ``d / 2``.

    Returns:
        The number of halvings (at most :data:`MAX_HALVINGS`).
    """
    for k in range(MAX_HALVINGS):
        if finite_at_full_step():
            return k
        halve()
    return MAX_HALVINGS


def backtrack(g: float, decrement: float, value_at: Callable[[float], float]) -> float | None:
    """Armijo backtracking: the first ``a = 1, 1/2, 1/4, ...`` with ``g(a) <= g - c a delta``.

    A non-finite trial value is rejected like an increase. Returns ``None`` once ``a`` falls
    below :data:`MIN_STEP`.
    """
    alpha = 1.0
    while True:
        new = value_at(alpha)
        if math.isfinite(new) and new <= g - ARMIJO * alpha * decrement:
            return alpha
        alpha *= 0.5
        if alpha < MIN_STEP:
            return None


def best_fraction(g: float, value_at: Callable[[float], float]) -> float:
    """The lowest of ``g(x + a d)`` over ``a = 1, 1/2, 1/4, ...`` for a filtered direction ``d``.

    A direction the step filter cut short was found from a Hessian blind to the barrier
    beyond ``d_hat``: its full step ends next to an obstacle, where the barrier makes
    ``g(1)`` so large that ``bt``'s quadratic fit takes the smallest step it may (``a = 0.1``)
    and the iterate creeps towards the barrier zone. Halving instead, and stopping at the
    first ``a`` below which ``g`` rises again once it is under ``g(x) = g``, lands near the
    minimum of ``g`` along the ray (``g`` is convex there) for two to four evaluations.
    """
    alpha, best = 1.0, value_at(1.0)
    for _ in range(RAY_HALVINGS):
        trial = value_at(0.5 * alpha)
        if best < g and not trial < best:
            return alpha
        alpha, best = 0.5 * alpha, trial
    return alpha


def contact_step(g: float, decrement: float, filtered: bool,
                 value_at: Callable[[float], float], residual: bool = True) -> float | None:
    """The fraction of a direction to offer the line search when a term filters steps.

    The full step stands when the filter left it whole and it passes the Armijo test
    (``decrement`` is the direction's as offered). A whole step that fails it where ``g``'s
    round-off hides the decrease (:func:`blind`) is ``None`` when the ``residual`` can decide
    instead (:func:`polish`): searching the round-off along the ray picked fractions of 1e-3
    to 1e-9 of a good Newton step, and ``||dg||`` stalled for up to ten iterations (a
    vibrating ball in free flight). Otherwise :func:`best_fraction`. Trial values are
    computed once each (``bt`` evaluates the point it is offered again).
    """
    values: dict[float, float] = {}

    def at(a: float) -> float:
        if a not in values:
            values[a] = value_at(a)
        return values[a]

    if not filtered and at(1.0) <= g - ARMIJO * decrement:
        return 1.0
    if not filtered and residual and blind(g, decrement, at):
        return None
    return best_fraction(g, at)


def blind(g: float, decrement: float, value_at: Callable[[float], float]) -> bool:
    """Whether ``g``'s round-off is as large as a tenth of the direction's ``decrement``.

    At ``a = NOISE_PROBE`` Newton's model ``g - decrement (a - a^2/2)`` is exact but for terms
    of order ``a^3`` and ``a^2/2`` times the gap between the true curvature along ``d`` and
    the Hessian's (``1e-3`` of ``decrement`` would take a gap of 2000 times it); what
    ``g(x + a d)`` differs from it by beyond that is round-off. (A neo-Hookean body near rest
    carries round-off of about ``eps E V``, far above ``eps |g|``.)
    """
    a = NOISE_PROBE
    return abs(value_at(a) - (g - decrement * (a - 0.5 * a * a))) >= 0.1 * decrement


def polish(norm: float, target: float, newton_step: Callable[[], tuple[float, float]],
           accept: Callable[[], None], x_norm: Callable[[], float]) -> tuple[bool, int]:
    """Full Newton steps accepted while the residual norm decreases.

    Args:
        norm: ``||dg(x)||`` now.
        target: the residual norm that counts as converged.
        newton_step: computes the Newton correction ``du`` at ``x`` and the trial ``x + du``;
            returns ``(||dg(x + du)||, ||du||)``.
        accept: makes the last trial the iterate.
        x_norm: ``||x||``.

    Returns:
        ``(converged, steps)``: converged when ``||dg|| <= target``, or when the residual
        stops decreasing (its round-off floor) while ``||du|| <= POLISH_STEP ||x||``.
    """
    for k in range(POLISH_MAX_IT):
        if norm <= target:
            return True, k
        new, step = newton_step()
        if not new < norm:
            return step <= POLISH_STEP * max(x_norm(), 1e-300), k + 1
        accept()
        norm = new
    return norm <= target, POLISH_MAX_IT


class Energy(Protocol):
    """What :func:`newton` needs of an energy over NumPy arrays (free dofs inside)."""

    @property
    def limits_steps(self) -> bool:
        """Whether a term filters steps (:func:`contact_step` then chooses the fraction)."""
        ...

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """Return the terms ``g_k(x)`` of ``g = sum_k g_k``."""
        ...

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Return ``dg/dx`` on the free dofs."""
        ...

    def direction(self, x: np.ndarray, gradient: np.ndarray) -> np.ndarray:
        """Return the Newton direction on the free dofs (descent not required)."""
        ...

    def moved(self, x: np.ndarray, step: np.ndarray) -> np.ndarray:
        """Return a copy of ``x`` with ``step`` added to its free dofs."""
        ...

    def max_step(self, x: np.ndarray, step: np.ndarray) -> float:
        """The largest fraction ``a <= 1`` of ``step`` every trial may take (step filter)."""
        ...


@dataclass
class NewtonOutcome:
    """The end of a :func:`newton` solve: ``stop`` says why it ended."""

    converged: bool
    iterations: int
    stop: str
    """``tolerance``, ``roundoff``, ``polished``, ``max_it`` or ``line_search``."""
    reversed: int = 0


def _polish_newton(energy: Energy, x: np.ndarray, target: float) -> tuple[bool, int]:
    trial: list[np.ndarray] = []

    def newton_step() -> tuple[float, float]:
        grad = energy.gradient(x)
        du = energy.direction(x, grad)
        du = du * energy.max_step(x, du)
        trial[:] = [energy.moved(x, du)]
        return float(np.linalg.norm(energy.gradient(trial[0]))), float(np.linalg.norm(du))

    def accept() -> None:
        x[:] = trial[0]

    norm = float(np.linalg.norm(energy.gradient(x)))
    return polish(norm, target, newton_step, accept, lambda: float(np.linalg.norm(x)))


def _finish(energy: Energy, x: np.ndarray, target: float, its: int,
            reversals: int) -> NewtonOutcome:
    done, extra = _polish_newton(energy, x, target)
    return NewtonOutcome(done, its + extra, "polished" if done else "line_search", reversals)


def _along(energy: Energy, x: np.ndarray, d: np.ndarray) -> Callable[[float], float]:
    """``a -> g(x + a d)``."""
    return lambda a: sum(energy.terms(energy.moved(x, a * d)).values())


class _Offer(NamedTuple):
    """The direction :func:`newton` offers its line search at an iterate."""

    du: np.ndarray
    decrement: float
    g: float
    scale: float
    flipped: bool
    blind: bool  # the energy cannot see the whole step (:func:`contact_step`)


def _offer(energy: Energy, x: np.ndarray, grad: np.ndarray) -> _Offer:
    """Newton's direction at ``x``: oriented downhill, filtered, scaled by :func:`contact_step`."""
    du = energy.direction(x, grad)
    decrement, flip = oriented(-float(grad @ du))
    du = -du if flip else du
    fraction = energy.max_step(x, du)
    terms = energy.terms(x)
    g, scale = sum(terms.values()), sum(abs(v) for v in terms.values())
    du, decrement = fraction * du, fraction * decrement
    a: float | None = 1.0
    if energy.limits_steps:
        a = contact_step(g, decrement, fraction < 1.0, _along(energy, x, du))
    if a is None:
        return _Offer(du, decrement, g, scale, flip, True)
    return _Offer(a * du, a * decrement, g, scale, flip, False)


def newton(energy: Energy, x: np.ndarray, rtol: float = 1e-9, max_it: int = 100) -> NewtonOutcome:
    """Minimise ``g`` from ``x`` (updated in place): Newton with the energy line search.

    Converged when ``||dg|| <= rtol ||dg_0||``, at the round-off floor of ``g``, or after the
    residual switch (also where the energy cannot see a whole step: :func:`contact_step`);
    a line search that fails above the switch level fails the solve.
    """
    policy, reversals, g0 = EnergyPolicy(), 0, None
    for it in range(max_it + 1):
        grad = energy.gradient(x)
        norm = float(np.linalg.norm(grad))
        g0 = norm if g0 is None else g0
        if norm <= rtol * g0 or norm == 0.0:
            return NewtonOutcome(True, it, "tolerance", reversals)
        if it == max_it:
            break
        offer = _offer(energy, x, grad)
        reversals += offer.flipped
        if offer.blind:
            return _finish(energy, x, rtol * g0, it + 1, reversals)
        du, decrement = offer.du, offer.decrement
        stop = policy.examine(offer.g, offer.scale, decrement)
        if stop == "roundoff":
            trial = energy.moved(x, du)
            if accept_last_step(norm, float(np.linalg.norm(energy.gradient(trial)))):
                x[:] = trial
            return NewtonOutcome(True, it, "roundoff", reversals)
        alpha = None if stop == "switch" else backtrack(offer.g, decrement,
                                                        _along(energy, x, du))
        if alpha is None:
            if stop == "switch" or policy.switch_after_failure():
                return _finish(energy, x, rtol * g0, it + 1, reversals)
            return NewtonOutcome(False, it + 1, "line_search", reversals)
        x[:] = energy.moved(x, alpha * du)
    return NewtonOutcome(False, max_it, "max_it", reversals)
