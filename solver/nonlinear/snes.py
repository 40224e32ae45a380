"""PETSc SNES for the step minimisation: set up, solve, check the converged reason.

The SNES is Newton (``newtonls``, or a preset's other method) with the backtracking line search
``bt`` whose merit function is the incremental potential ``g`` itself (``SNESSetObjective``),
so each accepted step satisfies ``g(x + a dx) <= g(x) + c a dg.dx``. Options are read with an
options prefix (:data:`solver.nonlinear.presets.DEFAULT_PREFIX`), so command-line options such as
``-elasto_snes_rtol 1e-10`` reach it; a preset's options are only defaults under them.

The decisions around PETSc's line search are :mod:`solver.nonlinear.linesearch`'s, applied in the
line-search pre-check (trial points are ``x - a y``, so the decrement is ``F . y``): an ascent
direction is reversed; a decrement at the round-off of ``g`` stops the solve as converged
(:data:`CONVERGED_ROUNDOFF`); a stalled search near it, or ``bt`` failing there, ends with
residual-decreasing Newton steps (:mod:`solver.nonlinear.finishing`); a term defined only on part of
the space (contact) scales the direction by the largest fraction it allows (the step filter,
``problem.max_step``); for materials undefined at ``J <= 0`` the direction is halved until
``g`` is finite at the full step. Preconditioner reuse (:mod:`solver.nonlinear.reuse_solver`) and
``auto``'s switch (:mod:`solver.nonlinear.auto`) wrap this solver; they are not part of it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

from petsc4py import PETSc

from solver import interrupt
from solver._compat import KSP_PC_FAILED
from solver.nonlinear import linesearch
from solver.nonlinear.evaluations import Evaluations, Timer
from solver.nonlinear.finishing import Finisher, SolverParts
from solver.nonlinear.petsc_options import apply_options
from solver.nonlinear.presets import DEFAULT_PREFIX, PRESETS
from solver.nonlinear.solve_result import CONVERGED_ROUNDOFF, SolveResult, SolverStats, reason_name
from solver.profiling import LinearLog, timed

__all__ = ["CONVERGED_ROUNDOFF", "NonlinearSolver", "SolveResult", "reason_name"]


class NonlinearSolver:
    """A SNES for the minimisation of ``g`` given by ``problem``.

    Args:
        problem: an object with ``objective(snes, x)``, ``residual(snes, x, b)``,
            ``jacobian(snes, x, J, P)``, ``terms(x)``, ``max_step(x, dx)``, ``new_vector()``,
            a matrix ``J``, ``nearnullspace`` and ``limits_steps`` (a term filters steps).
        preset: a key of :data:`solver.nonlinear.presets.PRESETS` (``auto`` is resolved by
            the caller, :func:`solver.nonlinear.auto.make_solver`).
        options: PETSc options (name without prefix -> value) that override the preset.
        prefix: the options prefix.
        merit: ``"energy"`` (``g`` is the SNES objective) or ``"residual"`` (no objective:
            ``bt`` backtracks on ``||F||^2``; kept for comparisons).
        safeguard: shorten directions until ``g`` is finite at the trial point.
        timer: ``timer(phase, seconds)`` for the evaluations of ``g`` (``objective``, pre-check
            included), its gradient (``residual``) and Hessian (``jacobian``).
        stats: the counters to add to (shared by the solvers of one run).
        max_it: a cap on the preset's ``snes_max_it``.
        on_jacobian: called after every Jacobian (preconditioner reuse decides there).
        on_fresh: called before finishing steps that rebuild the Jacobian (reuse counts a
            rebuild).
    """

    def __init__(self, problem: Any, preset: str = "newton-lu",
                 options: dict[str, str] | None = None, prefix: str = DEFAULT_PREFIX,
                 merit: str = "energy", safeguard: bool = False, timer: Timer | None = None,
                 stats: SolverStats | None = None, max_it: int | None = None,
                 on_jacobian: Callable[[], None] | None = None,
                 on_fresh: Callable[[], None] | None = None):
        if preset not in PRESETS:
            raise ValueError(f"unknown solver preset {preset!r}; known presets: "
                             f"{', '.join(PRESETS)}")
        if merit not in ("energy", "residual"):
            raise ValueError(f"merit must be 'energy' or 'residual', got {merit!r}")
        self.problem, self.preset, self.prefix = problem, preset, prefix
        self.merit, self.safeguard = merit, safeguard
        self.stats = stats if stats is not None else SolverStats()
        self.calls = Evaluations(problem, self.stats, timer, on_jacobian)
        self.b, self.x = problem.new_vector(), problem.new_vector()  # ghosted
        self._comm = problem.J.getComm().tompi4py()
        self.trial, self.du, self._dx, self.offered = (self.x.duplicate() for _ in range(4))
        self._filters = bool(getattr(problem, "limits_steps", False))
        problem.J.setNearNullSpace(problem.nearnullspace)
        self.stop: str | None = None
        """The pre-check's stop of the current solve (``roundoff``, ``switch``, ``linear``)."""
        self.f0 = 0.0
        """``||F||`` at the start of the current solve."""
        self.snes = self._create(options or {}, max_it)
        self.keeps_jacobian = self.snes.getType() == "qn"
        """L-BFGS keeps the whole Jacobian (its initial Hessian) between solves."""
        # the finishing steps are Newton steps: for the methods that assemble the Jacobian
        # anyway (Newton, quasi-Newton); nonlinear CG is measured as it is
        can_polish = self.snes.getType() in ("newtonls", "qn") and merit == "energy"
        self.policy = linesearch.EnergyPolicy(can_switch=can_polish)
        self.finisher = Finisher(SolverParts(
            self.snes, problem.J, self.calls, self.x, self.b, self.du, self.trial, self.offered,
            self.filter, self.keeps_jacobian, on_fresh))

    def _create(self, options: dict[str, str], max_it: int | None) -> PETSc.SNES:
        snes = PETSc.SNES().create(self.problem.J.getComm())
        snes.setOptionsPrefix(self.prefix)
        if self.merit == "energy":
            snes.setObjective(self.calls.objective)
            snes.setLineSearchPreCheck(timed(self.calls.timer, "objective", self._precheck))
        snes.setFunction(self.calls.residual, self.b)
        snes.setConvergenceTest(self._converged)
        snes.setJacobian(self.calls.jacobian, self.problem.J)
        self.options, self.unread_options, self._kept = apply_options(
            snes, self.prefix, self.preset, options)
        if max_it is not None:
            snes.setTolerances(max_it=min(snes.getTolerances()[3], max_it))
        return snes

    def _precheck(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Line-search pre-check on the direction ``y`` (trial points are ``x - a y``)."""
        terms = self.calls.terms(x)
        g, scale = sum(terms.values()), sum(abs(v) for v in terms.values())
        decrement, flip = linesearch.oriented(self.b.dot(y))  # SNES keeps F(x) in self.b
        if flip:
            y.scale(-1.0)
            self.stats.reversed += 1
        ksp = self.snes.getKSP().getConvergedReason()
        stop = linesearch.linear_stop(self.policy.examine(g, scale, decrement), ksp >= 0,
                                      ksp == KSP_PC_FAILED)
        if stop is not None:
            self.stop = stop
            y.copy(self.offered)  # the round-off stop still takes it, if it lowers ||F||
            y.set(0.0)  # stay at x; the convergence test ends the solve
            return
        if self._filters and not self._contact_fraction(x, y, g, decrement):
            self.stop = "switch"  # the energy cannot see the step: the residual decides
            y.set(0.0)
            return
        if self.safeguard:
            self.stats.shortened += linesearch.shorten(lambda: self._finite_at(x, y),
                                                       lambda: y.scale(0.5))

    def _contact_fraction(self, x: PETSc.Vec, y: PETSc.Vec, g: float, decrement: float) -> bool:
        """``y`` filtered and scaled by :func:`.linesearch.contact_step`; False if blind."""
        fraction = self.filter(x, y, -1.0)
        a = linesearch.contact_step(g, fraction * decrement, fraction < 1.0,
                                    lambda a: self._value_at(x, y, a), self.policy.can_switch)
        if a is None:
            return False
        y.scale(a)
        return True

    def filter(self, x: PETSc.Vec, y: PETSc.Vec, sign: float) -> float:
        """Scale ``y`` by the step filter's fraction for the direction ``sign * y``; return it."""
        if not self._filters:
            return 1.0
        t0 = time.perf_counter()
        self._dx.set(0.0)
        self._dx.axpy(sign, y)
        fraction = self.problem.max_step(x, self._dx)
        if fraction < 1.0:
            y.scale(fraction)
            self.stats.filtered += 1
        self.stats.filter_s += time.perf_counter() - t0
        return fraction

    def _value_at(self, x: PETSc.Vec, y: PETSc.Vec, a: float) -> float:
        """``g(x - a y)`` (an evaluation of its own)."""
        self.trial.waxpy(-a, y, x)
        self.stats.evaluations["objective"] += 1
        return float(self.problem.objective(None, self.trial))

    def _finite_at(self, x: PETSc.Vec, y: PETSc.Vec) -> bool:
        self.trial.waxpy(-1.0, y, x)
        return self.calls.finite_at(self.trial)

    def _converged(self, snes: Any, its: int, norms: tuple[float, float, float]) -> int:
        """PETSc's default tests (atol, rtol, stol, max_it, NaN), and the pre-check's stop."""
        xnorm, ynorm, fnorm = norms
        reasons = PETSc.SNES.ConvergedReason
        rtol, atol, stol, max_it = snes.getTolerances()
        self.f0 = fnorm if its == 0 else self.f0
        if interrupt.stop_requested(self._comm):  # collective: every rank ends here alike
            self.stop = "interrupted"
        checks = (
            (self.stop is not None, reasons.CONVERGED_ITS),
            (not math.isfinite(fnorm), reasons.DIVERGED_FNORM_NAN),
            (fnorm < atol, reasons.CONVERGED_FNORM_ABS),
            (its > 0 and fnorm <= rtol * self.f0, reasons.CONVERGED_FNORM_RELATIVE),
            (its > 0 and ynorm < stol * xnorm, reasons.CONVERGED_SNORM_RELATIVE),
            (its >= max_it, reasons.DIVERGED_MAX_IT),
        )
        return int(next((r for hit, r in checks if hit), reasons.CONVERGED_ITERATING))

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins (nothing to do without reuse)."""

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from the initial guess ``x`` (overwritten with the solution)."""
        t0 = time.perf_counter()
        x.copy(self.x)
        self.stop = None
        self.stats.solves += 1
        self.policy.begin()
        before = LinearLog.now()
        J = self.problem.J  # its pattern may have grown since the last solve (a reservation)
        self.calls.keep_pattern(self.snes.getKSP(), J, J, "before_solve")
        self.snes.solve(None, self.x)
        its = int(self.snes.getIterationNumber())
        ksp_its = int(self.snes.getLinearSolveIterations())
        if ksp_its == 0 and self.keeps_jacobian:
            # SNES qn applies its KSP (the initial Hessian) without counting it
            ksp_its = LinearLog.now().solves - before.solves
        reason, extra = self.finisher.finish(int(self.snes.getConvergedReason()), self.stop,
                                             self.policy.switch_after_failure(), self.f0)
        after = LinearLog.now()
        self.stats.linear_solve_s += after.seconds - before.seconds
        self.stats.pc_setup_s += after.pc_setup - before.pc_setup
        self.x.copy(x)
        return SolveResult(reason, its + extra, ksp_its + extra, time.perf_counter() - t0)

    def summary(self) -> dict[str, object]:
        """The solver's part of ``summary.json`` (``solver``)."""
        return {"resolved_preset": self.preset, "options": self.options,
                "unread_options": self.unread_options, "reuse": None, "switched": None}

    def destroy(self) -> None:
        """Free the SNES, and the factorisation options kept for it."""
        self.snes.destroy()
        for full in self._kept:
            PETSc.Options().delValue(full)
