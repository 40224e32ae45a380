"""The energy line-search policy on one- and two-dimensional energies (no PETSc).

Each test puts the policy where its rule matters: the round-off floor of ``g = 1e5 + ...``, an
ascent direction of an indefinite quadratic, ``ln x`` undefined at ``x <= 0``, and a residual
with a floor of its own.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from solver.nonlinear import linesearch
from solver.nonlinear.linesearch import EnergyPolicy, backtrack, newton, oriented, polish, shorten


class Energy1D:
    """``g(x) = offset + f(x)`` on one free dof, with the exact Newton direction."""

    limits_steps = False

    def __init__(self, f, df, d2f, offset=0.0):
        self.f, self.df, self.d2f, self.offset = f, df, d2f, offset

    def terms(self, x):
        return {"offset": self.offset, "f": float(self.f(x[0]))}

    def gradient(self, x):
        return np.array([self.df(x[0])])

    def direction(self, x, grad):
        return -grad / self.d2f(x[0])

    def moved(self, x, step):
        return x + step

    def max_step(self, x, step):
        return 1.0


def quartic(offset):
    """``offset + (x - 1)^2 + (x - 1)^4``: minimiser 1, round-off floor at ``~1e-16 offset``."""
    return Energy1D(lambda x: (x - 1) ** 2 + (x - 1) ** 4,
                    lambda x: 2 * (x - 1) + 4 * (x - 1) ** 3,
                    lambda x: 2 + 12 * (x - 1) ** 2, offset)


def test_newton_stops_at_the_round_off_floor_of_g():
    x = np.array([0.0])
    out = newton(quartic(1e5), x, rtol=1e-14)
    assert out.converged and out.stop == "roundoff", out
    assert abs(x[0] - 1.0) < 1e-4, "stopped only once the decrement is at round-off"
    # there the decrease a direction offers is below one ulp of g: an Armijo test would be
    # decided by rounding, not by the energy (the floor is real, not a policy artefact)
    e, near = quartic(1e5), np.array([1.0 + 1e-7])
    d = e.direction(near, e.gradient(near))
    decrement = -float(e.gradient(near) @ d)
    g = sum(e.terms(near).values())
    assert decrement < np.spacing(g)
    assert EnergyPolicy().examine(g, g, decrement) == "roundoff"
    # without the offset the same point is far above the floor and the search succeeds
    e0 = quartic(0.0)
    g0 = sum(e0.terms(near).values())
    assert decrement > 1e6 * np.spacing(g0)
    assert backtrack(g0, decrement, lambda a: sum(e0.terms(near + a * d).values())) == 1.0
    assert EnergyPolicy().examine(g0, g0, decrement) is None


def test_without_an_offset_newton_reaches_the_gradient_tolerance():
    x = np.array([0.0])
    out = newton(quartic(0.0), x, rtol=1e-12)
    assert out.converged and out.stop == "tolerance", out
    assert abs(x[0] - 1.0) < 1e-12


def test_an_ascent_direction_of_an_indefinite_quadratic_is_reversed():
    # g = (x^2 - y^2) / 2 at (1, 2): the Newton direction -H^{-1} dg = (-1, -2) climbs
    def g(p):
        return 0.5 * (p[0] ** 2 - p[1] ** 2)

    p = np.array([1.0, 2.0])
    grad = np.array([p[0], -p[1]])
    d = -np.array([grad[0] / 1.0, grad[1] / -1.0])
    decrement, flip = oriented(-float(grad @ d))
    assert flip and decrement == pytest.approx(3.0)
    assert g(p + 1e-3 * d) > g(p), "the Newton direction is an ascent direction"
    assert g(p - 1e-3 * d) < g(p), "its reverse descends"


def test_newton_on_a_double_well_reverses_and_still_converges():
    # g = x^4/4 - x^2/2: at x = 0.2 the Hessian is negative, the Newton step points uphill
    well = Energy1D(lambda x: x**4 / 4 - x**2 / 2, lambda x: x**3 - x, lambda x: 3 * x**2 - 1)
    x = np.array([0.2])
    out = newton(well, x, rtol=1e-12)
    assert out.converged and out.reversed >= 1, out
    assert x[0] == pytest.approx(1.0, abs=1e-10), "descends into the well it faced"


def test_ln_x_safeguard_halves_until_the_energy_is_finite():
    # g = x - ln x from x = 10: the Newton step (to x = -80) leaves the domain of ln
    def g(x):
        return x - math.log(x) if x > 0 else math.nan

    x, d = 10.0, [-(1 - 1 / 10.0) / (1 / 10.0**2)]
    assert not math.isfinite(g(x + d[0]))

    def finite():
        return math.isfinite(g(x + d[0]))

    def halve():
        d[0] *= 0.5

    assert shorten(finite, halve) == 4, "90 / 2^4 = 5.6 < 10 is the first finite step"
    assert math.isfinite(g(x + d[0])) and x + d[0] > 0
    log = Energy1D(lambda x: x - math.log(x) if x > 0 else math.nan, lambda x: 1 - 1 / x,
                   lambda x: 1 / x**2)
    start = np.array([10.0])
    assert newton(log, start, rtol=1e-12).converged
    assert start[0] == pytest.approx(1.0, abs=1e-6), "to the round-off floor of g ~ 1"


def residual_with_a_floor(x):
    """``dg/dx`` of ``g = 1e5 + (x - 1)^2`` by central differences of ``g`` (round-off ~1e-8)."""
    delta = 1e-3
    return ((1e5 + (x + delta - 1) ** 2) - (1e5 + (x - delta - 1) ** 2)) / (2 * delta)


def test_polish_accepts_a_residual_at_its_floor_with_a_tiny_correction():
    x = [1.0 + 1e-3]
    trial = [0.0]

    def newton_step():
        du = -residual_with_a_floor(x[0]) / 2.0
        trial[0] = x[0] + du
        return abs(residual_with_a_floor(trial[0])), abs(du)

    def accept():
        x[0] = trial[0]

    done, steps = polish(abs(residual_with_a_floor(x[0])), 1e-14, newton_step, accept,
                         lambda: abs(x[0]))
    assert done and 1 <= steps <= linesearch.POLISH_MAX_IT
    assert abs(x[0] - 1.0) < 1e-7


def test_polish_refuses_a_stuck_residual_with_a_large_correction():
    done, steps = polish(1.0, 1e-10, lambda: (1.0, 0.5), lambda: None, lambda: 1.0)
    assert not done and steps == 1
    done, steps = polish(1.0, 1e-10, lambda: (1.0, 1e-12), lambda: None, lambda: 1.0)
    assert done and steps == 1, "a correction below POLISH_STEP ||x|| is converged"


def test_a_stalled_search_switches_to_the_residual_near_the_floor():
    policy = EnergyPolicy()
    assert policy.examine(g=1.0, scale=1.0, decrement=1e-7) is None, "first iterate: no stall"
    assert policy.examine(g=1.0, scale=1.0, decrement=1e-7) == "switch", "no gain: stalled"
    policy.begin()
    policy.examine(g=1.0, scale=1.0, decrement=1e-7)
    assert policy.examine(g=1.0 - 1e-7, scale=1.0, decrement=1e-8) is None, "it gained"
    assert EnergyPolicy(can_switch=False).examine(1.0, 1.0, 1e-7) is None


def test_how_a_solve_ends_after_snes_returns():
    assert linesearch.ending("roundoff", False, False) == "last-step"
    assert linesearch.ending("linear", True, True) == "linear"
    assert linesearch.ending("switch", False, False) == "polish"
    assert linesearch.ending(None, True, True) == "polish", "bt failed near convergence"
    assert linesearch.ending(None, True, False) == "as-is", "bt failed far from it: a failure"
    assert linesearch.ending(None, False, True) == "as-is"
    assert linesearch.linear_stop("roundoff", False) == "linear", "a failed Krylov solve"
    assert linesearch.linear_stop("roundoff", True) == "roundoff"
    assert linesearch.linear_stop("switch", False) == "switch"
    assert linesearch.linear_stop(None, False, True) == "linear", "a broken preconditioner"


def test_an_lbfgs_finish_takes_newton_steps_only_where_the_chord_steps_stall():
    calls = []

    def chord():
        calls.append("chord")
        return 3

    def newton():
        calls.append("newton")
        return 2

    assert linesearch.finish_kept(chord, lambda: 1e-13, 1e-12, newton) == 3
    assert calls == ["chord"], "the chord steps reached the tolerance: no Newton step"
    calls.clear()
    assert linesearch.finish_kept(chord, lambda: 1e-6, 1e-12, newton) == 5
    assert calls == ["chord", "newton"]


class FallingPoint(Energy1D):
    """A unit mass whose predictor ``y = -0.5`` lies inside a plane at 0, kept out by the barrier.

    ``g(x) = (x - y)^2 / 2 + kappa b(x)`` over the gap ``x``, with the step filter of the
    contact terms (no step closes more than 90% of the gap). From ``x = 1 = 100 d_hat`` the
    Newton model knows nothing of the barrier until the gap is below ``d_hat``.
    """

    limits_steps = True

    def __init__(self, d_hat=0.01, kappa=1e3):
        from solver.contact.rigid import barrier

        def b(x, k):
            return barrier(np.array([x]), d_hat)[k][0]

        super().__init__(lambda x: 0.5 * (x + 0.5) ** 2 + kappa * b(x, 0),
                         lambda x: (x + 0.5) + kappa * b(x, 1),
                         lambda x: 1.0 + kappa * b(x, 2))
        self.d_hat, self.kappa, self.b = d_hat, kappa, b

    def max_step(self, x, step):
        return 1.0 if step[0] >= 0 else min(1.0, 0.9 * x[0] / -step[0])


def test_a_point_entering_the_barrier_zone_converges_in_few_newton_iterations():
    from scipy.optimize import brentq

    point = FallingPoint()
    exact = brentq(lambda x: point.df(x), 1e-12, point.d_hat * (1 - 1e-12))
    x = np.array([1.0])
    out = newton(point, x, rtol=1e-10)
    assert out.converged, out
    assert x[0] == pytest.approx(exact, rel=1e-8)
    # two filtered steps take the gap from 1 to 0.01, then Newton inside the barrier zone
    assert out.iterations <= 8, out


def test_best_fraction_lands_within_a_halving_of_the_minimum_along_the_ray():
    # g(a) = (a - 0.3)^2 - 1e-3 ln(1 - a): the minimum near a = 0.3, g(1) = +inf
    def value_at(a):
        return (a - 0.3) ** 2 - 1e-3 * math.log(1 - a) if a < 1 else math.inf

    a = linesearch.best_fraction(value_at(0.0), value_at)
    assert 0.15 <= a <= 0.6 and a in (0.25, 0.5)
    assert value_at(a) <= min(value_at(0.5), value_at(0.25), value_at(0.125))


def test_a_whole_step_the_energy_cannot_see_is_left_to_the_residual():
    """g(a) = g0 - d (a - a^2 / 2) + e: near a minimum the round-off e of g hides the decrease.

    As measured on a ball in free flight: d = 1e-16, g(1) - g0 = +1.8e-16 (its round-off;
    g0 = 4.3e-7 J).
    """
    g0 = 4.28e-7

    def along(d, e):
        return lambda a: g0 - d * (a - a * a / 2) + (e if a else 0.0)

    # Armijo fails on round-off: a fraction chosen from g would be chosen by noise
    assert linesearch.contact_step(g0, 1e-16, False, along(1e-16, 1.8e-16)) is None
    # a decrease g resolves: the whole step, though g has the same round-off
    assert linesearch.contact_step(g0, 1e-10, False, along(1e-10, 1.8e-16)) == 1.0
    # a step that g sees rise (a barrier's) is searched along its ray, not given up
    def rising(a):
        return g0 - 1e-6 * a + 3e-6 * a * a

    a = linesearch.contact_step(g0, 1e-6, False, rising)
    assert a is not None and rising(a) < g0
    # without the residual to decide, the ray is searched as before
    assert linesearch.contact_step(g0, 1e-16, False, along(1e-16, 1.8e-16), False) is not None
    # a filtered direction is searched along its ray (the filter, not noise, cut it)
    a = linesearch.contact_step(g0, 1e-16, True, along(1e-16, 0.0))
    assert a is not None and 0.0 < a <= 1.0
