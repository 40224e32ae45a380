"""When to rebuild a reused preconditioner (pure Python, no PETSc).

A Krylov-accelerated Newton keeps its preconditioner (the MUMPS factorisation, the GAMG
hierarchy) across Newton iterations and steps, because the step's Hessian ``w M + K(u)`` barely
changes between them at small ``dt``. :class:`RefreshRule` decides, before each Jacobian, whether
the preconditioner is rebuilt on it:

* the first Jacobian of a run;
* after a change of the step size (a cutback, its regrowth, the end of a run): ``w = 1/h^2``
  moves the Hessian by a factor;
* after a failed solve (the step is retried with fresh preconditioners before any cutback);
* again after a granted rebuild that never happened: a solve that needed no iteration
  assembles no Jacobian, and a kept preconditioner must never come from a matrix that was
  never assembled;
* when the time the aged preconditioner has cost, the iterations above the first solve's
  count since the last rebuild times the measured time per iteration, exceeds the measured
  time of the last rebuild (``cost``: a rebuild pays for itself from then on);
* as a cap, when the last linear solve took more than ``max_krylov`` iterations, or more than
  ``max(growth * first, floor)`` with ``first`` the count of the first solve after the last
  rebuild (``floor`` keeps a fresh factorisation, whose first solve takes one iteration, from
  being rebuilt at the second).

The counts are reported in ``summary.json`` (``solver.nonlinear.reuse``) and by the benchmark.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

__all__ = ["RefreshRule"]


@dataclass
class RefreshRule:
    """The rebuild decisions of one solver.

    Args:
        max_krylov: rebuild when a linear solve needs more iterations than this.
        growth: rebuild when a linear solve needs ``growth`` times the iterations of the first
            solve after the last rebuild ...
        floor: ... and more than ``floor``.
    """

    max_krylov: int = 40
    growth: float = 3.0
    floor: int = 0
    rebuilds: int = 0
    reasons: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    solves: int = 0
    krylov: int = 0
    fallbacks: int = 0
    rebuild_s: float | None = None
    """The measured time of the last rebuild (``None``: not measured, no cost rule)."""
    _pending: str | None = "first"
    _baseline: int | None = None
    _excess_s: float = 0.0
    _h: float | None = None
    _last: str | None = None
    """The reason of the last rebuild granted (until :meth:`not_built` or the next one)."""

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins: a new size asks for a rebuild."""
        if self._h is not None and h != self._h:
            self.invalidate("dt")
        self._h = h

    def invalidate(self, reason: str) -> None:
        """Rebuild at the next Jacobian (``reason``: ``dt``, ``failure``, ...)."""
        self._pending = self._pending or reason

    def linear_solve(self, iterations: int, converged: bool, seconds: float = 0.0) -> None:
        """Record a linear solve of ``iterations`` iterations that took ``seconds``."""
        self.solves += 1
        self.krylov += iterations
        if self._baseline is None:
            self._baseline = iterations
        if iterations > 0:
            self._excess_s += max(0, iterations - self._baseline) * seconds / iterations
        if not converged:
            self.invalidate("diverged")
        elif iterations > self.max_krylov:
            self.invalidate("iterations")
        elif iterations > max(self.growth * self._baseline, self.floor):
            self.invalidate("growth")
        elif self.rebuild_s is not None and self._excess_s > self.rebuild_s:
            self.invalidate("cost")

    def rebuild_now(self) -> bool:
        """Whether the next Jacobian rebuilds the preconditioner (then it counts as rebuilt)."""
        if self._pending is None:
            return False
        self.reasons[self._pending] += 1
        self.rebuilds += 1
        self._last = self._pending
        self._pending, self._baseline, self._excess_s = None, None, 0.0
        return True

    def not_built(self) -> None:
        """The rebuild :meth:`rebuild_now` granted did not happen; ask for it again.

        No Jacobian was assembled (a solve that needed no iteration); it is not counted.
        """
        if self._last is None:
            return
        self.reasons[self._last] -= 1
        if not self.reasons[self._last]:
            del self.reasons[self._last]
        self.rebuilds -= 1
        self._pending, self._last = self._last, None

    def to_dict(self) -> dict[str, Any]:
        """The counts for ``summary.json``."""
        return {"rebuilds": self.rebuilds, "reasons": dict(self.reasons),
                "linear_solves": self.solves, "krylov_its": self.krylov,
                "fallbacks": self.fallbacks, "max_krylov": self.max_krylov,
                "growth": self.growth, "floor": self.floor}
