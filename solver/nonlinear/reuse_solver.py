"""Preconditioner reuse around a :class:`solver.nonlinear.snes.NonlinearSolver`.

The decisions are :class:`solver.nonlinear.reuse.RefreshRule`'s (pure Python); this wrapper applies
them to the SNES through ``SNESSetLag*``:

* Newton presets keep the preconditioner: before each Jacobian the rule is given the Krylov
  count of the last linear solve and says whether the preconditioner is rebuilt on it;
* L-BFGS presets keep the whole Jacobian (their initial Hessian): the rule judges per solve;
* a failed solve that ran on a kept preconditioner is tried once more from the same start with
  the preconditioner rebuilt at every Newton iteration (before the caller cuts back).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from mpi4py import MPI
from petsc4py import PETSc

from solver._compat import set_lag
from solver.nonlinear.reuse import RefreshRule
from solver.nonlinear.snes import NonlinearSolver
from solver.nonlinear.solve_result import SolveResult
from solver.profiling import LinearLog

__all__ = ["ReuseSolver"]


class ReuseSolver:
    """A solver with its preconditioner (or Jacobian) kept by ``rule``.

    Args:
        build: ``build(on_jacobian=..., on_fresh=...)``, the inner
            :class:`solver.nonlinear.snes.NonlinearSolver` with this object's hooks.
        rule: when to rebuild.
    """

    def __init__(self, build: Callable[..., NonlinearSolver], rule: RefreshRule):
        self.rule = rule
        self._mark = LinearLog.now()
        self._active = True
        self.inner = inner = build(on_jacobian=self._before_next, on_fresh=self._fresh)
        self.preset, self.prefix, self.merit = inner.preset, inner.prefix, inner.merit
        self.stats = inner.stats

    def _before_next(self) -> None:
        """After a Jacobian: whether SNES rebuilds the preconditioner on it."""
        if not self._active or self.inner.keeps_jacobian:
            return
        self._record_linear()
        set_lag(self.inner.snes, "Preconditioner", -2 if self.rule.rebuild_now() else -1)

    def _fresh(self) -> None:
        if self._active:
            self.rule.invalidate("polish")
            self.rule.rebuild_now()

    def _record_linear(self) -> None:
        """Give the refresh rule the Krylov count of the last linear solve, once."""
        now, mark = LinearLog.now(), self._mark
        if not self._active or self.inner.keeps_jacobian or now.solves == mark.solves:
            return
        self._mark = now
        # the rule decides collectively: every rank gets the slowest rank's times
        rebuilt, solved = self._slowest(
            now.pc_setup - mark.pc_setup,
            (now.seconds - now.pc_setup) - (mark.seconds - mark.pc_setup))
        if rebuilt > 0:
            self.rule.rebuild_s = rebuilt
        ksp = self.inner.snes.getKSP()
        self.rule.linear_solve(int(ksp.getIterationNumber()), ksp.getConvergedReason() > 0,
                               solved)

    def _slowest(self, *seconds: float) -> list[float]:
        """The largest of every rank's ``seconds`` (so every rank's rule decides alike)."""
        comm = self.inner.snes.getComm().tompi4py()
        return [float(comm.allreduce(s, op=MPI.MAX)) for s in seconds]

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins (a new size rebuilds the kept preconditioner)."""
        self.rule.step_size(h)

    def _solve(self, x: PETSc.Vec) -> SolveResult:
        result = self.inner.solve(x)
        self._record_linear()
        return result

    def _judge_kept_jacobian(self, result: SolveResult, rebuilds: int, before: LinearLog) -> None:
        """L-BFGS: the rule judges the solve as a whole (its iterations are the 'Krylov' count)."""
        rebuilt, wall = self._slowest(LinearLog.now().pc_setup - before.pc_setup, result.wall_s)
        if self.rule.rebuilds > rebuilds:
            self.rule.rebuild_s = rebuilt
        self.rule.linear_solve(result.newton_its, result.converged, max(0.0, wall - rebuilt))

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x``; a failed solve on a kept preconditioner is tried again."""
        rule, keeps, snes = self.rule, self.inner.keeps_jacobian, self.inner.snes
        start, rebuilds = x.copy(), rule.rebuilds
        hessians = self.stats.evaluations["hessian"]
        granted = keeps and rule.rebuild_now()
        if keeps:
            set_lag(snes, "Jacobian", -2 if granted else -1)
        before = LinearLog.now()
        result = self._solve(x)
        if granted and self.stats.evaluations["hessian"] == hessians:
            rule.not_built()  # nothing was assembled: the next solve builds it
        elif keeps:
            self._judge_kept_jacobian(result, rebuilds, before)
        if result.converged or result.interrupted:
            return result
        built = rule.rebuilds - rebuilds
        reused = built == 0 if keeps else built < result.newton_its
        rule.invalidate("failure")
        if not reused:
            return result
        rule.fallbacks += 1
        set_lag(snes, "Jacobian" if keeps else "Preconditioner", -2 if keeps else 1)
        with self._fresh_every_time():
            start.copy(x)
            again = self._solve(x)
        return result.then(again)

    @contextlib.contextmanager
    def _fresh_every_time(self) -> Iterator[None]:
        """SNES rebuilds at every Jacobian; the rule neither decides nor counts meanwhile."""
        self._active = False
        try:
            yield
        finally:
            self._active = True
            self.rule.invalidate("failure")

    def summary(self) -> dict[str, object]:
        """:meth:`solver.nonlinear.snes.NonlinearSolver.summary` with the rule's counts."""
        return {**self.inner.summary(), "reuse": self.rule.to_dict()}

    @property
    def snes(self) -> PETSc.SNES:
        """The SNES solving now (for studies that read its KSP)."""
        return self.inner.snes

    def destroy(self) -> None:
        """Free the SNES."""
        self.inner.destroy()
