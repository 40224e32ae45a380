"""The time loop: the step-size policy, and the loop driving a model through its protocol."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from fractions import Fraction

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from solver.parallel import on_rank0
from solver.physics.integrators import BDF2, ImplicitEuler
from solver.stepsize import HOLD_STEPS, ErrorControl, StepControl
from solver.timeloop import RunStats, Stepper, run_steps


def test_step_control_halves_then_regrows_to_dt():
    control = StepControl(dt=1.0, max_cutbacks=3)
    assert control.first_try(Fraction(0), Fraction(10)) == 1
    assert control.first_try(Fraction(0), Fraction(1, 4)) == Fraction(1, 4)
    assert control.may_retry(2) and not control.may_retry(3)
    control.rejected(0.5)
    control.accepted(0.25, tries=2)
    assert control.h == 0.25, "the step that worked is kept"
    for _ in range(HOLD_STEPS - 1):
        control.accepted(0.25, tries=0)
    assert control.h == 0.25, f"0.5 failed: not tried again within {HOLD_STEPS} steps"
    control.accepted(0.25, tries=0)
    assert control.h == 0.5, "then it doubles"
    for _ in range(3):
        control.accepted(control.h, tries=0)
    assert control.h == 1.0, "never beyond dt"
    assert StepControl(1.0, 0).exhausted("diverged:X") == "diverged:X"
    assert StepControl(1.0, 2).exhausted("diverged:X") == "cutback-limit"


@dataclass
class _Result:
    converged: bool
    newton_its: int = 1
    ksp_its: int = 1
    reason_name: str = "OK"
    wall_s: float = 0.0
    interrupted: bool = False


class FreeParticle:
    """One particle without forces: ``g = w/2 |x - y|^2``, solved exactly.

    Every step longer than ``limit`` fails, as a Newton solve that does not converge would.
    """

    constrained_dofs = np.zeros(0, dtype=np.int32)

    def __init__(self, limit):
        self.limit, self.h = limit, 0.0

    def new_vector(self):
        return PETSc.Vec().createWithArray(np.zeros(3), comm=PETSc.COMM_SELF)

    def begin_step(self, step):
        self.h, self.y = step.h, step.predictor

    def apply_dirichlet(self, x):
        pass

    def finite_energy(self, x):
        return True

    def repair(self, x):
        pass

    def safe_start(self, u, x):
        return True

    def solve(self, x):
        self.y.copy(x)
        return _Result(self.h <= self.limit)

    def all_finite(self, vecs):
        return True


class Rows:
    def __init__(self):
        self.rows = []

    def record(self, row, u, v, energies=None):
        self.rows.append({**row, "x": u.getArray(readonly=True)[0]})


def test_the_loop_cuts_back_failed_steps_regrows_and_ends_on_time():
    model = FreeParticle(limit=0.6)
    stepper = Stepper(model, ImplicitEuler(), t_end=2.0)
    stepper.state.v.array[:] = [1.0, 0.0, 0.0]
    control, stats, rows = StepControl(dt=1.0, max_cutbacks=4), RunStats(), Rows()
    assert run_steps(stepper, control, stats, rows) == "ok"
    assert [r["dt"] for r in rows.rows] == [0.5, 0.5, 0.5, 0.5], "1 -> 0.5, held at 0.5"
    assert [r["cutbacks"] for r in rows.rows] == [1, 0, 0, 0]
    assert stats.cutbacks == 1 and stepper.t == pytest.approx(2.0) and stepper.n == 4
    assert rows.rows[-1]["x"] == pytest.approx(2.0), "x = v t: the failed attempts left no trace"


def test_the_loop_gives_up_with_the_cutback_limit():
    stepper = Stepper(FreeParticle(limit=0.01), ImplicitEuler(), t_end=1.0)
    status = run_steps(stepper, StepControl(dt=1.0, max_cutbacks=3), RunStats(), Rows())
    assert status == "cutback-limit" and stepper.n == 0
    stepper = Stepper(FreeParticle(limit=0.01), ImplicitEuler(), t_end=1.0)
    status = run_steps(stepper, StepControl(dt=1.0, max_cutbacks=0), RunStats(), Rows())
    assert status == "diverged:OK", "without cutbacks the solver's reason is the status"


def test_an_error_on_rank_0_is_raised_on_every_rank():
    comm = MPI.COMM_WORLD

    def fail():
        raise ValueError("cannot write the file")

    with pytest.raises(ValueError, match="cannot write the file"):
        on_rank0(comm, fail)
    assert on_rank0(comm, lambda: comm.rank + 41) == 41, "rank 0's result on every rank"


@pytest.mark.parametrize(("steps", "dt"), [(384, 1 / 60), (255, 0.01), (1000, 0.1)])
def test_n_steps_take_exactly_n_steps_at_n_dt(steps, dt):
    """Accumulating t += dt drifts (384 steps of 1/60 s once took a 385th of 1.8e-14 s)."""
    stepper = Stepper(FreeParticle(limit=1.0), ImplicitEuler(), t_end=steps * dt)
    rows = Rows()
    assert run_steps(stepper, StepControl(dt=dt, max_cutbacks=0), RunStats(), rows) == "ok"
    assert len(rows.rows) == steps
    assert all(r["t"] == (k + 1) * dt for k, r in enumerate(rows.rows)), "t = n dt exactly"


def test_cutbacks_end_exactly_on_time():
    stepper = Stepper(FreeParticle(limit=0.3 / 60), ImplicitEuler(), t_end=10 / 60)
    rows, stats = Rows(), RunStats()
    run_steps(stepper, StepControl(dt=1 / 60, max_cutbacks=8), stats, rows)
    assert stats.cutbacks > 0 and rows.rows[-1]["t"] == 10 * (1 / 60)
    assert min(r["dt"] for r in rows.rows) == (1 / 60) / 4, "only whole halvings"


class Shrinking(FreeParticle):
    """Every accepted step halves the step size that works: one more cutback per step."""

    def solve(self, x):
        result = super().solve(x)
        if result.converged:
            self.limit /= 2
        return result


def test_halvings_accumulated_over_a_run_end_it_cleanly():
    """More than 40 halvings in a run (never 40 in a row) used to reach a step of 0 s."""
    stepper = Stepper(Shrinking(limit=1.0), ImplicitEuler(), t_end=2.0)
    stats = RunStats()
    status = run_steps(stepper, StepControl(dt=1.0, max_cutbacks=8), stats, Rows())
    assert status == "cutback-limit"
    assert stats.cutbacks >= 40 and 1.0 < stepper.t < 2.0


class HardStretch(FreeParticle):
    """Steps longer than ``limit`` fail while they start in ``[t0, t1)``.

    Every attempt is logged as ``(start, h, converged)``.
    """

    def __init__(self, limit, t0, t1):
        super().__init__(limit)
        self.t0, self.t1, self.tries = t0, t1, []

    def begin_step(self, step):
        super().begin_step(step)
        self.start = step.t - step.h

    def solve(self, x):
        self.y.copy(x)
        ok = not (self.t0 <= self.start + 1e-12 < self.t1) or self.h <= self.limit
        self.tries.append((self.start, self.h, ok))
        return _Result(ok)


def _refailures(tries, steps):
    """The sizes that failed again fewer than ``steps`` accepted steps after failing."""
    failed_at, accepted, found = {}, 0, []
    for _, h, ok in tries:
        if ok:
            accepted += 1
            continue
        if h in failed_at and accepted - failed_at[h] < steps:
            found.append(h)
        failed_at[h] = accepted
    return found


def test_after_cutbacks_the_step_grows_back_twofold_at_most_without_failing_again_at_once():
    """A hard stretch: steps over 0.3 fail for 2 <= t < 7.

    No sawtooth of failures at one size, never more than twice the step before, back to
    ``dt`` after it, and every output time hit.
    """
    model = HardStretch(limit=0.3, t0=2.0, t1=7.0)
    stepper, rows = Stepper(model, ImplicitEuler(), t_end=14.0), Rows()
    control = StepControl(dt=1.0, max_cutbacks=4, every=1)
    assert run_steps(stepper, control, RunStats(), rows) == "ok"
    dts = [r["dt"] for r in rows.rows]
    assert all(b <= 2 * a for a, b in itertools.pairwise(dts)), dts
    assert _refailures(model.tries, HOLD_STEPS) == [], model.tries
    assert dts[-3:] == [1.0, 1.0, 1.0], "dt again after the stretch"
    assert {float(k) for k in range(1, 15)} <= {r["t"] for r in rows.rows}, "every t = n dt hit"
    assert all(r["output"] == (r["t"] == int(r["t"])) for r in rows.rows)
    failures = sum(not ok for _, _, ok in model.tries)
    assert failures <= 5, f"{failures} failed attempts for a 5 s stretch"


def test_steps_land_on_output_times_every_few_steps():
    """``every = 3``: the state is written at t = 3, 6, 9 and the end (10), not at step counts."""
    model = HardStretch(limit=0.3, t0=1.0, t1=2.0)
    stepper, rows = Stepper(model, ImplicitEuler(), t_end=10.0), Rows()
    assert run_steps(stepper, StepControl(dt=1.0, max_cutbacks=4, every=3), RunStats(),
                     rows) == "ok"
    assert len(rows.rows) > 10, "cutbacks took more steps than the scene's"
    assert [r["t"] for r in rows.rows if r["output"]] == [3.0, 6.0, 9.0, 10.0]


OMEGA = 2 * math.pi
"""The oscillators' angular frequency (period 1 s)."""


class Oscillator(FreeParticle):
    """``x'' = -omega^2 x`` (unit mass): ``g = w/2 |x - y|^2 + omega^2/2 |x|^2``, solved exactly."""

    def begin_step(self, step):
        self.w, self.y = step.weight, step.predictor

    def solve(self, x):
        x.array[:] = self.w * self.y.array / (self.w + OMEGA**2)
        return _Result(True)


def _oscillate(scheme, control, t_end=2.0):
    """Steps taken and the largest error against ``cos(omega t)`` from ``x = 1`` at rest."""
    stepper, rows = Stepper(Oscillator(1.0), scheme, t_end=t_end), Rows()
    stepper.state.u.array[:] = [1.0, 0.0, 0.0]
    assert run_steps(stepper, control, RunStats(), rows) == "ok"
    return len(rows.rows), max(abs(r["x"] - math.cos(OMEGA * r["t"])) for r in rows.rows)


@pytest.mark.parametrize("scheme", [ImplicitEuler(), BDF2()], ids=lambda s: s.name)
def test_steps_chosen_by_a_tolerance_follow_the_order_of_the_estimate(scheme):
    """A local error ``C h^(p+1)`` held at ``tol``: steps grow as ``tol^(-1/(p+1))``.

    The error control with implicit Euler's (p = 1) and BDF2's (p = 2) estimates, 1e-3 and
    1e-5, on the oscillator; the global error falls with the tolerance too.
    """
    runs = {tol: _oscillate(scheme, StepControl(0.1, 8, 1, ErrorControl(tol, scheme.order, 1.0)))
            for tol in (1e-3, 1e-5)}
    (n1, e1), (n2, e2) = runs[1e-3], runs[1e-5]
    observed = math.log(n2 / n1) / math.log(100)
    assert observed == pytest.approx(1 / (scheme.order + 1), rel=0.25), (runs, observed)
    assert e2 < e1 / 5, runs


def test_variable_step_bdf2_is_second_order():
    """Steps alternating h and h/2 (ratios 1/2 and 2): halving both quarters the error."""
    errors = []
    for h in (0.02, 0.01, 0.005):
        stepper = Stepper(Oscillator(1.0), BDF2(), t_end=1.0)
        stepper.state.u.array[:] = [1.0, 0.0, 0.0]
        k = 0
        while stepper.t < 1.0 - 1e-12:
            size = min(h if k % 2 == 0 else h / 2, 1.0 - stepper.t)
            assert stepper.attempt(size).failure is None
            stepper.accept(size)
            k += 1
        errors.append(abs(stepper.state.u.array[0] - math.cos(OMEGA * stepper.t)))
    orders = [math.log2(a / b) for a, b in itertools.pairwise(errors)]
    assert all(o == pytest.approx(2.0, abs=0.15) for o in orders), (errors, orders)
