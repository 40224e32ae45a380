"""PETSc SNES for the step minimisation, and the check of every solve.

The SNES is Newton (``newtonls``, or a preset's other method) with the backtracking line search
``bt`` whose merit function is the incremental potential ``g`` itself (``SNESSetObjective``),
so each accepted step satisfies ``g(x + a dx) <= g(x) + c a dg.dx``. Options are read with an
options prefix (:data:`solver.presets.DEFAULT_PREFIX`), so command-line options such as
``-elasto_snes_rtol 1e-10`` reach it; a preset's options are only defaults under them.

The decisions around PETSc's line search are :mod:`solver.linesearch`'s, applied in the
line-search pre-check (trial points are ``x - a y``, so the decrement is ``F . y``): an ascent
direction is reversed; a decrement at the round-off of ``g`` stops the solve as converged
(:data:`CONVERGED_ROUNDOFF`); a stalled search near it, or ``bt`` failing there, switches to
residual-decreasing Newton steps (the polish); a term defined only on part of the space
(contact: points must stay outside the obstacles) scales the direction by the largest fraction
it allows (:meth:`solver.problem.Problem.max_step`, the step filter); for materials undefined at
``J <= 0`` the direction is halved until ``g`` is finite at the full step. Any other
line-search failure is a failed step.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

from solver import linesearch, presets
from solver.presets import DEFAULT_PREFIX, PRESETS, REUSE, apply_options, set_lag
from solver.problem import StepFilter
from solver.profiling import LinearLog, timed
from solver.reuse import RefreshRule

NEWTON_KSP_RTOL = 1e-6
"""Krylov tolerance of the Newton steps that finish an L-BFGS solve (the iterative Newton
presets' own ``ksp_rtol``; ``lbfgs-gamg-reuse`` applies its initial Hessian to 0.1 only)."""

CONVERGED_ROUNDOFF = 100
"""Reason code reported for a solve accepted at the round-off floor of ``g``."""


def reason_name(reason: int) -> str:
    """Return PETSc's name of a SNES converged reason, e.g. ``DIVERGED_LINE_SEARCH``."""
    if reason == CONVERGED_ROUNDOFF:
        return "CONVERGED_ROUNDOFF"
    for name in dir(PETSc.SNES.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.SNES.ConvergedReason, name) == reason:
            return str(name)
    return str(reason)


@dataclass
class SolveResult:
    """The outcome of one step solve."""

    reason: int
    newton_its: int
    ksp_its: int
    wall_s: float

    @property
    def converged(self) -> bool:
        """True for a positive reason (including :data:`CONVERGED_ROUNDOFF`)."""
        return self.reason > 0

    @property
    def reason_name(self) -> str:
        """PETSc's name of the reason."""
        return reason_name(self.reason)

    def then(self, again: SolveResult) -> SolveResult:
        """This failed attempt followed by ``again``: its reason, both attempts' counts."""
        return SolveResult(again.reason, self.newton_its + again.newton_its,
                           self.ksp_its + again.ksp_its, self.wall_s + again.wall_s)


class NonlinearSolver:
    """A SNES for the minimisation of ``g`` given by ``problem``.

    Args:
        problem: an object with ``objective(snes, x)``, ``residual(snes, x, b)``,
            ``jacobian(snes, x, J, P)``, ``terms(x)``, ``new_vector()``, a matrix ``J`` and
            ``nearnullspace``.
        preset: a key of :data:`solver.presets.PRESETS` (``auto`` is resolved by the caller,
            :func:`solver.presets.resolve_plan`).
        options: PETSc options (name without prefix -> value) that override the preset.
        prefix: the options prefix.
        merit: ``"energy"`` (``g`` is the SNES objective) or ``"residual"`` (no objective:
            ``bt`` backtracks on ``||F||^2``; kept for comparisons).
        safeguard: shorten directions until ``g`` is finite at the trial point.
        timer: ``timer(phase, seconds)`` for the evaluations of ``g`` (``objective``, pre-check
            included), its gradient (``residual``) and Hessian (``jacobian``).
        switch_to: the preset to continue with, for the rest of the run, once a solve fails or
            takes more than :data:`solver.presets.AUTO_SWITCH_ITS` iterations (the first
            preset's solves stop there; a failed solve is retried with ``switch_to``):
            ``auto``'s rule, :func:`solver.presets.auto_plan`.
    """

    def __init__(self, problem: Any, preset: str = "newton-lu",
                 options: dict[str, str] | None = None, prefix: str = DEFAULT_PREFIX,
                 merit: str = "energy", safeguard: bool = False,
                 timer: Callable[[str, float], None] | None = None,
                 switch_to: str | None = None):
        if preset not in PRESETS:
            raise ValueError(f"unknown solver preset {preset!r}; known presets: "
                             f"{', '.join(PRESETS)}")
        if merit not in ("energy", "residual"):
            raise ValueError(f"merit must be 'energy' or 'residual', got {merit!r}")
        self.problem, self.prefix = problem, prefix
        self.merit, self.safeguard = merit, safeguard
        self.shortened = self.reversed = self.filtered = 0
        self.filter_s = 0.0
        self.evaluations = {"objective": 0, "gradient": 0, "hessian": 0}
        self.linear_solve_s = self.pc_setup_s = 0.0
        self._stop: str | None = None
        self._f0, self._solves = 0.0, 0
        self._cache_key: tuple[int, int, int] | None = None
        self._cache_terms: dict[str, float] = {}
        timer = timer or (lambda phase, s: None)
        self.b, self.x = problem.new_vector(), problem.new_vector()  # ghosted
        self._trial, self._du, self._dx, self._y = (self.x.duplicate() for _ in range(4))
        self._residual = timed(timer, "residual", self._counted("gradient", problem.residual))
        self._filters = any(isinstance(t, StepFilter) for t in getattr(problem, "added", ()))
        """Some term of ``g`` limits the steps (the contact filter)."""
        self._jacobian = timed(timer, "jacobian", self._counted("hessian", self._hessian))
        self._objective_t = timed(timer, "objective", self._objective)
        self._precheck_t = timed(timer, "objective", self._precheck)
        problem.J.setNearNullSpace(problem.nearnullspace)
        self._user = options or {}
        self._h: float | None = None
        self.switch_to = switch_to
        self.switched: dict[str, Any] | None = None
        """Once ``switch_to`` was taken: ``from``, ``to``, ``reason`` (``iterations`` or
        ``failure``), ``solve`` (its number) and ``reuse_before`` (the first rule's counts)."""
        self.snes: PETSc.SNES = None
        self._configure(preset)

    def _configure(self, preset: str) -> None:
        """(Re)build the SNES for ``preset``: options, callbacks, reuse rule, line-search policy."""
        if self.snes is not None:
            self.snes.destroy()
        self.preset = preset
        self.snes = PETSc.SNES().create(self.problem.J.getComm())
        self.snes.setOptionsPrefix(self.prefix)
        if self.merit == "energy":
            self.snes.setObjective(self._objective_t)
            self.snes.setLineSearchPreCheck(self._precheck_t)
        self.reuse = RefreshRule(**REUSE[preset]) if preset in REUSE else None  # type: ignore[arg-type]
        self._mark = LinearLog.now()
        self.snes.setFunction(self._residual, self.b)
        self.snes.setConvergenceTest(self._converged)
        self.snes.setJacobian(self._jacobian, self.problem.J)
        self.options, self.unread_options = apply_options(self.snes, self.prefix, preset,
                                                          self._user)
        if self.switch_to is not None:  # auto: a long L-BFGS solve stops to switch
            max_it = self.snes.getTolerances()[3]
            self.snes.setTolerances(max_it=min(max_it, presets.AUTO_SWITCH_ITS))
        # the residual switch finishes with Newton steps: for the methods that assemble the
        # Jacobian anyway (Newton, quasi-Newton); nonlinear CG is measured as it is
        can_polish = self.snes.getType() in ("newtonls", "qn") and self.merit == "energy"
        self._keeps_jacobian = self.snes.getType() == "qn"
        """Reuse keeps the whole Jacobian (L-BFGS's initial Hessian), judged per solve."""
        self.policy = linesearch.EnergyPolicy(can_switch=can_polish)

    def _hessian(self, snes: Any, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        """The problem's Jacobian; with reuse, whether SNES rebuilds the preconditioner on it."""
        self.problem.jacobian(snes, x, J, P)
        if self.reuse is None or self._keeps_jacobian:
            return
        self._record_linear()
        set_lag(self.snes, "Preconditioner", -2 if self.reuse.rebuild_now() else -1)

    def _record_linear(self) -> None:
        """Give the refresh rule the Krylov count of the last linear solve, once."""
        now, mark = LinearLog.now(), self._mark
        if self.reuse is None or self._keeps_jacobian or now.solves == mark.solves:
            return
        self._mark = now
        # the rule decides collectively: every rank gets the slowest rank's times
        rebuilt, solved = self._slowest(
            now.pc_setup - mark.pc_setup,
            (now.seconds - now.pc_setup) - (mark.seconds - mark.pc_setup))
        if rebuilt > 0:
            self.reuse.rebuild_s = rebuilt
        ksp = self.snes.getKSP()
        self.reuse.linear_solve(int(ksp.getIterationNumber()), ksp.getConvergedReason() > 0,
                                solved)

    def _slowest(self, *seconds: float) -> list[float]:
        """The largest of every rank's ``seconds`` (so every rank's rule decides alike)."""
        comm = self.snes.getComm().tompi4py()
        return [float(comm.allreduce(s, op=MPI.MAX)) for s in seconds]

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins (a new size rebuilds a reused preconditioner)."""
        self._h = h
        if self.reuse is not None:
            self.reuse.step_size(h)

    def _counted(self, kind: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any) -> Any:
            self.evaluations[kind] += 1
            return fn(*args)

        return wrapper

    def _terms(self, x: PETSc.Vec) -> dict[str, float]:
        """The terms of ``g(x)``, remembered for the current iterate (pre-check and ``bt``)."""
        key = (x.handle, x.stateGet(), self._solves)
        if key != self._cache_key:
            self.evaluations["objective"] += 1
            self._cache_terms, self._cache_key = self.problem.terms(x), key
        return self._cache_terms

    def _objective(self, snes: Any, x: PETSc.Vec) -> float:
        return float(sum(self._terms(x).values()))

    def _precheck(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Line-search pre-check on the direction ``y`` (trial points are ``x - a y``)."""
        terms = self._terms(x)
        g, scale = sum(terms.values()), sum(abs(v) for v in terms.values())
        decrement, flip = linesearch.oriented(self.b.dot(y))  # SNES keeps F(x) in self.b
        if flip:
            y.scale(-1.0)
            self.reversed += 1
        stop = self.policy.examine(g, scale, decrement)
        if stop == "roundoff" and self.snes.getKSP().getConvergedReason() < 0:
            stop = "linear"  # a truncated Krylov solve that stopped at once: not converged
        if stop is not None:
            self._stop = stop
            y.copy(self._y)  # the round-off stop still takes it, if it lowers ||F||
            y.set(0.0)  # stay at x; the convergence test ends the solve, solve() reads _stop
            return
        self._filter(x, y, -1.0)
        if self.safeguard:
            self.shortened += linesearch.shorten(lambda: self._finite_at(x, y),
                                                 lambda: y.scale(0.5))

    def _filter(self, x: PETSc.Vec, y: PETSc.Vec, sign: float) -> None:
        """Scale ``y`` by the step filter's fraction for the direction ``sign * y``."""
        if not self._filters:
            return
        t0 = time.perf_counter()
        self._dx.set(0.0)
        self._dx.axpy(sign, y)
        fraction = self.problem.max_step(x, self._dx)
        if fraction < 1.0:
            y.scale(fraction)
            self.filtered += 1
        self.filter_s += time.perf_counter() - t0

    def _finite_at(self, x: PETSc.Vec, y: PETSc.Vec) -> bool:
        self._trial.waxpy(-1.0, y, x)
        self.evaluations["objective"] += 1
        return math.isfinite(self.problem.objective(self.snes, self._trial))

    def _converged(self, snes: Any, its: int, norms: tuple[float, float, float]) -> int:
        """PETSc's default tests (atol, rtol, stol, max_it, NaN), and the pre-check's stop."""
        xnorm, ynorm, fnorm = norms
        reasons = PETSc.SNES.ConvergedReason
        rtol, atol, stol, max_it = snes.getTolerances()
        self._f0 = fnorm if its == 0 else self._f0
        checks = (
            (self._stop is not None, reasons.CONVERGED_ITS),
            (not math.isfinite(fnorm), reasons.DIVERGED_FNORM_NAN),
            (fnorm < atol, reasons.CONVERGED_FNORM_ABS),
            (its > 0 and fnorm <= rtol * self._f0, reasons.CONVERGED_FNORM_RELATIVE),
            (its > 0 and ynorm < stol * xnorm, reasons.CONVERGED_SNORM_RELATIVE),
            (its >= max_it, reasons.DIVERGED_MAX_IT),
        )
        return int(next((r for hit, r in checks if hit), reasons.CONVERGED_ITERATING))

    def _polish(self, chord: bool = False) -> tuple[bool, int]:
        """:func:`solver.linesearch.polish` with SNES's Jacobian and KSP.

        ``chord``: the steps solve with the kept Jacobian and factorisation (no assembly, no
        factorisation: a residual and a back-substitution each).
        """
        rtol, atol, _, _ = self.snes.getTolerances()
        F, du, trial, J, ksp = self.b, self._du, self._trial, self.problem.J, self.snes.getKSP()
        if not chord:
            ksp.setOperators(J)  # SNES qn without Jacobian scaling never sets them

        def newton_step() -> tuple[float, float]:
            if not chord:
                self._jacobian(None, self.x, J, J)
            ksp.solve(F, du)
            self._filter(self.x, du, -1.0)
            trial.waxpy(-1.0, du, self.x)
            self._residual(None, trial, F)
            return F.norm(), du.norm()

        self._residual(None, self.x, F)
        return linesearch.polish(F.norm(), max(atol, rtol * self._f0), newton_step,
                                 lambda: trial.copy(self.x), self.x.norm)

    def _last_step(self) -> None:
        """At the round-off stop: the direction offered there, in full if it lowers ``||F||``.

        Its Jacobian and linear solve were paid for (and counted) already; taking it costs a
        residual, and after Newton's quadratic convergence it removes the error the energy
        could no longer see.
        """
        F, y, trial = self.b, self._y, self._trial
        self._residual(None, self.x, F)
        norm = F.norm()
        self._filter(self.x, y, -1.0)
        trial.waxpy(-1.0, y, self.x)
        self._residual(None, trial, F)
        if linesearch.accept_last_step(norm, F.norm()):
            trial.copy(self.x)
        else:
            self._residual(None, self.x, F)

    def _finish_kept(self) -> int:
        """Residual steps after L-BFGS's round-off stop, to the SNES tolerance as Newton gets.

        L-BFGS converges slowly where ``g`` cannot judge a step any more. First chord steps on
        the kept Jacobian and factorisation; where they stall above the tolerance (an aged
        factorisation after large steps), Newton steps, which rebuild it (counted as a
        ``polish`` rebuild with reuse). Returns the steps taken.
        """
        _, steps = self._polish(chord=True)
        rtol, atol, _, _ = self.snes.getTolerances()
        self._residual(None, self.x, self.b)
        if self.b.norm() <= max(atol, rtol * self._f0):
            return steps
        if self.reuse is not None:
            self.reuse.invalidate("polish")
            self.reuse.rebuild_now()
        ksp = self.snes.getKSP()
        loose = ksp.getTolerances()
        ksp.setTolerances(rtol=min(loose[0], NEWTON_KSP_RTOL))  # an inexact initial Hessian
        try:
            return steps + self._polish()[1]
        finally:
            ksp.setTolerances(*loose)

    def _reason(self, reason: int) -> tuple[int, int]:
        """The reported reason after the pre-check's stop or a polish, and the extra steps."""
        failed_search = reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
        if self._stop == "roundoff":
            self._last_step()
            return CONVERGED_ROUNDOFF, self._finish_kept() if self._keeps_jacobian else 0
        if self._stop == "linear":
            return int(PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE), 0
        if self._stop == "switch" or (failed_search and self.policy.switch_after_failure()):
            done, extra = self._polish()
            lost = int(PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH)
            return (CONVERGED_ROUNDOFF if done else lost), extra
        return reason, 0

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from the initial guess ``x`` (overwritten with the solution).

        With a reused preconditioner, a failed solve is tried once more from ``x`` with the
        preconditioner rebuilt at every Newton iteration (before the caller cuts back). With
        ``switch_to``, a solve that still fails is tried again from ``x`` with that preset,
        which a solve of more than ``AUTO_SWITCH_ITS`` iterations also switches to.
        """
        if self.switch_to is None:
            return self._solve_reused(x)
        start = x.copy()
        result = self._solve_reused(x)
        if result.converged and result.newton_its <= presets.AUTO_SWITCH_ITS:
            return result
        out_of_its = result.converged or \
            result.reason == PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        self._switch("iterations" if out_of_its else "failure")
        if result.converged:
            return result
        start.copy(x)
        return result.then(self._solve_reused(x))

    def _switch(self, reason: str) -> None:
        """Continue with ``switch_to`` (for the rest of the run)."""
        assert self.switch_to is not None
        self.switched = {"from": self.preset, "to": self.switch_to, "reason": reason,
                         "solve": self._solves,
                         "reuse_before": None if self.reuse is None else self.reuse.to_dict()}
        preset, self.switch_to = self.switch_to, None
        self._configure(preset)
        if self._h is not None:
            self.step_size(self._h)

    def _solve_reused(self, x: PETSc.Vec) -> SolveResult:
        """:meth:`solve` without the preset switch."""
        if self.reuse is None:
            return self._solve(x)
        start, rebuilds = x.copy(), self.reuse.rebuilds
        if self._keeps_jacobian:
            set_lag(self.snes, "Jacobian", -2 if self.reuse.rebuild_now() else -1)
        before = LinearLog.now()
        result = self._solve(x)
        if self._keeps_jacobian:
            rebuilt, wall = self._slowest(LinearLog.now().pc_setup - before.pc_setup,
                                          result.wall_s)
            if self.reuse.rebuilds > rebuilds:
                self.reuse.rebuild_s = rebuilt
            self.reuse.linear_solve(result.newton_its, result.converged, max(0.0, wall - rebuilt))
        if result.converged:
            return result
        built = self.reuse.rebuilds - rebuilds
        reused = built == 0 if self._keeps_jacobian else built < result.newton_its
        self.reuse.invalidate("failure")
        if not reused:
            return result
        self.reuse.fallbacks += 1
        set_lag(self.snes, "Jacobian" if self._keeps_jacobian else "Preconditioner",
                -2 if self._keeps_jacobian else 1)
        saved, self.reuse = self.reuse, None  # SNES rebuilds at every Jacobian
        try:
            start.copy(x)
            again = self._solve(x)
        finally:
            self.reuse = saved
            saved.invalidate("failure")
        return result.then(again)

    def _solve(self, x: PETSc.Vec) -> SolveResult:
        t0 = time.perf_counter()
        x.copy(self.x)
        self._stop, self._solves = None, self._solves + 1
        self.policy.begin()
        before = LinearLog.now()
        self.snes.solve(None, self.x)
        its = int(self.snes.getIterationNumber())
        ksp_its = int(self.snes.getLinearSolveIterations())
        if ksp_its == 0 and self.snes.getType() == "qn":
            # SNES qn applies its KSP (the initial Hessian) without counting it
            ksp_its = LinearLog.now().solves - before.solves
        reason, extra = self._reason(int(self.snes.getConvergedReason()))
        after = LinearLog.now()
        self.linear_solve_s += after.seconds - before.seconds
        self.pc_setup_s += after.pc_setup - before.pc_setup
        self._record_linear()
        self.x.copy(x)
        return SolveResult(reason, its + extra, ksp_its + extra, time.perf_counter() - t0)
