"""The step potential ``g`` of a problem as SNES callbacks: counted, timed, and ``g`` cached.

SNES asks for ``g`` at the same iterate twice (the line-search pre-check, then ``bt``); the
terms of ``g(x)`` are kept for the iterate ``x`` until it changes or a new solve starts. Every
evaluation is counted in :attr:`solver.nonlinear.solve_result.SolverStats.evaluations` and timed by
the run's phase timer (``objective``, ``residual``, ``jacobian``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from petsc4py import PETSc

from solver.nonlinear.solve_result import SolverStats
from solver.profiling import timed

__all__ = ["Evaluations"]

Timer = Callable[[str, float], None]


class Evaluations:
    """Counted, timed callbacks of ``problem``: ``terms``, ``objective``, gradient, Hessian.

    Args:
        problem: an object with ``terms(x)``, ``objective(snes, x)``, ``residual(snes, x, b)``
            and ``jacobian(snes, x, J, P)``.
        stats: the counters to add to.
        timer: ``timer(phase, seconds)``.
        on_jacobian: called after every Jacobian (preconditioner reuse decides there).
    """

    def __init__(self, problem: Any, stats: SolverStats, timer: Timer | None = None,
                 on_jacobian: Callable[[], None] | None = None):
        self.problem, self.stats = problem, stats
        timer = timer or (lambda phase, s: None)
        self.timer = timer
        self.residual = timed(timer, "residual", self._counted("gradient", problem.residual))
        self.jacobian = timed(timer, "jacobian", self._counted("hessian", self._hessian))
        self.objective = timed(timer, "objective", self._objective)
        self.on_jacobian = on_jacobian
        self._key: tuple[int, int, int] | None = None
        self._terms: dict[str, float] = {}
        self._nonzeros: float | None = None  # the Jacobian's, at the last look

    def _counted(self, kind: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any) -> Any:
            self.stats.evaluations[kind] += 1
            return fn(*args)

        return wrapper

    def _hessian(self, snes: Any, x: PETSc.Vec, J: PETSc.Mat, P: PETSc.Mat) -> None:
        self.problem.jacobian(snes, x, J, P)
        if snes is not None:
            self.keep_pattern(snes.getKSP(), J, P, "in_solve")
        if self.on_jacobian is not None:
            self.on_jacobian()

    def keep_pattern(self, ksp: PETSc.KSP, J: PETSc.Mat, P: PETSc.Mat, where: str) -> None:
        """A new preconditioner where ``J`` has more nonzeros than at the last look.

        A term added entries beyond the pattern: the surface contact's pairs, reserved before
        a step's solve (:mod:`solver.contact.pattern`), or met within it (the first look only
        notes the count). Called after every Jacobian (``where``: ``in_solve``) and before
        every solve (``before_solve``), counted in :attr:`SolverStats.pattern_growths`.
        """
        if not J.assembled:  # no Jacobian yet
            return
        now = _nonzeros(J)
        if self._nonzeros is not None and now != self._nonzeros:
            _fresh_preconditioner(ksp, J, P)
            self.stats.pattern_growths[where] += 1
        self._nonzeros = now

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """The terms of ``g(x)``, remembered for the current iterate (pre-check and ``bt``)."""
        key = (x.handle, x.stateGet(), self.stats.solves)
        if key != self._key:
            self.stats.evaluations["objective"] += 1
            self._terms, self._key = self.problem.terms(x), key
        return self._terms

    def _objective(self, snes: Any, x: PETSc.Vec) -> float:
        return float(sum(self.terms(x).values()))

    def finite_at(self, x: PETSc.Vec) -> bool:
        """Whether ``g(x)`` is finite (an evaluation of its own, not cached)."""
        self.stats.evaluations["objective"] += 1
        return math.isfinite(self.problem.objective(None, x))


def _nonzeros(J: PETSc.Mat) -> float:
    """The nonzeros of ``J``, over every rank."""
    return float(J.getInfo(PETSc.Mat.InfoType.GLOBAL_SUM)["nz_allocated"])


def _fresh_preconditioner(ksp: PETSc.KSP, J: PETSc.Mat, P: PETSc.Mat) -> None:
    """Drop the preconditioner built on the old pattern; give the KSP its operators again.

    ``PCReset`` frees the factors (on PETSc 3.22, MUMPS failed in its solve with those of the
    old pattern) but not GAMG's level smoothers, which PETSc 3.18 then refuses for the new
    coarse sizes ("Cannot change local size of Amat after use"): GAMG is made anew from its
    options (kept in the database for it). The operators go back at once: SNES qn applies
    its initial Hessian without a new Jacobian ("number of local rows -1").
    """
    pc = ksp.getPC()
    if pc.getType() == PETSc.PC.Type.GAMG:
        pc.setType(PETSc.PC.Type.NONE)
        pc.setType(PETSc.PC.Type.GAMG)
        pc.setFromOptions()
    else:
        pc.reset()
    ksp.setOperators(J, P)
