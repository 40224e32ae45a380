"""The steps a solve takes after PETSc's SNES has returned, with SNES's Jacobian and KSP.

:func:`solver.nonlinear.linesearch.ending` decides how a solve ends; this module carries it out on
the PETSc objects of a :class:`solver.nonlinear.snes.NonlinearSolver`:

* the round-off stop takes the direction offered there in full if it lowers ``||F||``
  (:func:`solver.nonlinear.linesearch.accept_last_step`), and finishes an L-BFGS solve to the SNES
  tolerance (:func:`solver.nonlinear.linesearch.finish_kept`);
* the residual switch takes full Newton steps while ``||F||`` decreases
  (:func:`solver.nonlinear.linesearch.polish`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from petsc4py import PETSc

from solver.nonlinear import linesearch
from solver.nonlinear.evaluations import Evaluations
from solver.nonlinear.solve_result import CONVERGED_ROUNDOFF, INTERRUPTED

__all__ = ["NEWTON_KSP_RTOL", "Finisher", "SolverParts"]

NEWTON_KSP_RTOL = 1e-6
"""Krylov tolerance of the Newton steps that finish an L-BFGS solve (the iterative Newton
presets' own ``ksp_rtol``; ``lbfgs-gamg-reuse`` applies its initial Hessian to 0.1 only)."""


@dataclass(frozen=True)
class SolverParts:
    """What the finishing steps use of one :class:`solver.nonlinear.snes.NonlinearSolver`.

    Attributes:
        snes: its SNES (tolerances, KSP).
        J: the Jacobian matrix.
        calls: its counted callbacks (residual, Jacobian).
        x: the iterate, overwritten by the finishing steps.
        b: the residual's vector.
        du, trial: work vectors.
        offered: the direction the round-off stop offered.
        filter: ``filter(x, y, sign)``, the step filter (scales ``y``).
        keeps_jacobian: L-BFGS keeps its whole Jacobian between solves.
        on_fresh: called before finishing steps that rebuild the Jacobian (or ``None``).
    """

    snes: PETSc.SNES
    J: PETSc.Mat
    calls: Evaluations
    x: PETSc.Vec
    b: PETSc.Vec
    du: PETSc.Vec
    trial: PETSc.Vec
    offered: PETSc.Vec
    filter: Callable[[PETSc.Vec, PETSc.Vec, float], float]
    keeps_jacobian: bool
    on_fresh: Callable[[], None] | None


class Finisher:
    """The finishing steps of one solver, on its parts."""

    def __init__(self, parts: SolverParts):
        self.s = parts
        self._f0 = 0.0

    def finish(self, reason: int, stop: str | None, switch: bool, f0: float) -> tuple[int, int]:
        """The reported reason and the extra steps after SNES ended with ``reason``.

        ``stop``: the pre-check's stop of the solve; ``switch``: the energy policy lets a
        failed line search switch to the residual; ``f0``: ``||F||`` at the solve's start.
        """
        s, self._f0 = self.s, f0
        failed_search = reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
        how = linesearch.ending(stop, failed_search, switch)
        if how == "last-step":
            self.last_step()
            return CONVERGED_ROUNDOFF, self.finish_kept() if s.keeps_jacobian else 0
        if how == "linear":
            return int(PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE), 0
        if how == "interrupted":
            return INTERRUPTED, 0
        if how == "polish":
            done, extra = self.polish()
            lost = int(PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH)
            return (CONVERGED_ROUNDOFF if done else lost), extra
        return reason, 0

    def _target(self) -> float:
        rtol, atol, _, _ = self.s.snes.getTolerances()
        return max(atol, rtol * self._f0)

    def _residual_norm(self, x: PETSc.Vec) -> float:
        self.s.calls.residual(None, x, self.s.b)
        return float(self.s.b.norm())

    def polish(self, chord: bool = False) -> tuple[bool, int]:
        """:func:`solver.nonlinear.linesearch.polish` with SNES's Jacobian and KSP.

        ``chord``: the steps solve with the kept Jacobian and factorisation (no assembly, no
        factorisation: a residual and a back-substitution each).
        """
        s = self.s
        F, du, trial, J, ksp = s.b, s.du, s.trial, s.J, s.snes.getKSP()
        if not chord:
            ksp.setOperators(J)  # SNES qn without Jacobian scaling never sets them

        def newton_step() -> tuple[float, float]:
            if not chord:
                s.calls.jacobian(None, s.x, J, J)
            ksp.solve(F, du)
            s.filter(s.x, du, -1.0)
            trial.waxpy(-1.0, du, s.x)
            return self._residual_norm(trial), du.norm()

        return linesearch.polish(self._residual_norm(s.x), self._target(), newton_step,
                                 lambda: trial.copy(s.x), s.x.norm)

    def last_step(self) -> None:
        """At the round-off stop: the direction offered there, in full if it lowers ``||F||``.

        Its Jacobian and linear solve were paid for (and counted) already; taking it costs a
        residual, and after Newton's quadratic convergence it removes the error the energy
        could no longer see.
        """
        s = self.s
        norm = self._residual_norm(s.x)
        s.filter(s.x, s.offered, -1.0)
        s.trial.waxpy(-1.0, s.offered, s.x)
        if linesearch.accept_last_step(norm, self._residual_norm(s.trial)):
            s.trial.copy(s.x)
        else:
            self._residual_norm(s.x)

    def finish_kept(self) -> int:
        """Chord steps, then Newton steps if they stall (:func:`.linesearch.finish_kept`).

        The Newton steps rebuild the Jacobian (``on_fresh`` counts it as a ``polish`` rebuild
        with reuse) and solve to :data:`NEWTON_KSP_RTOL` (an inexact initial Hessian's KSP is
        looser).
        """
        s = self.s

        def newton() -> int:
            if s.on_fresh is not None:
                s.on_fresh()
            ksp = s.snes.getKSP()
            loose = ksp.getTolerances()
            ksp.setTolerances(rtol=min(loose[0], NEWTON_KSP_RTOL))
            try:
                return self.polish()[1]
            finally:
                ksp.setTolerances(*loose)

        return linesearch.finish_kept(lambda: self.polish(chord=True)[1],
                                      lambda: self._residual_norm(s.x), self._target(), newton)
