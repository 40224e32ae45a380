"""The time loop: the step-size policy, and the loop driving a model through its protocol."""

from __future__ import annotations

from dataclasses import dataclass

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

from solver.parallel import on_rank0
from solver.physics.integrators import ImplicitEuler
from solver.timeloop import GROW_AFTER, RunStats, StepControl, Stepper, run_steps


def test_step_control_halves_then_regrows_to_dt():
    control = StepControl(dt=1.0, max_cutbacks=3)
    assert control.first_try(10.0) == 1.0 and control.first_try(0.25) == 0.25
    assert control.may_retry(2) and not control.may_retry(3)
    control.accepted(0.25, tries=2)
    assert control.h == 0.25, "the step that worked is kept"
    for _ in range(GROW_AFTER):
        control.accepted(0.25, tries=0)
    assert control.h == 0.5, f"doubles after {GROW_AFTER} good steps"
    for _ in range(3 * GROW_AFTER):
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

    def begin_step(self, t, h, load_factor, state, weight=0.0, predictor=None, velocity=None):
        self.h, self.y = h, predictor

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
    assert [r["dt"] for r in rows.rows] == [0.5, 0.5, 0.5, 0.5], "1 -> 0.5; back to 1 at t=1.5"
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
