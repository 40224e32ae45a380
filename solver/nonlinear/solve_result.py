"""What a step solve reports, and the counters every solver of a run adds to (no dolfinx).

A :class:`SolveResult` is the outcome of one minimisation of the step's potential ``g``: a SNES
converged reason (PETSc's numbers, plus :data:`CONVERGED_ROUNDOFF`), the Newton and Krylov
iterations and the wall time. :class:`SolverStats` are the counts ``summary.json`` reports under
``solver``; the solvers of one run (``auto``'s two) share one.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from petsc4py import PETSc

__all__ = ["CONVERGED_ROUNDOFF", "INTERRUPTED", "SolveResult", "SolverStats", "reason_name"]

CONVERGED_ROUNDOFF = 100
"""Reason code reported for a solve accepted at the round-off floor of ``g``."""

INTERRUPTED = -100
"""Reason code of a solve ended by a stop request (SIGINT, SIGTERM) at a Newton iteration."""


def reason_name(reason: int) -> str:
    """Return PETSc's name of a SNES converged reason, e.g. ``DIVERGED_LINE_SEARCH``."""
    if reason == CONVERGED_ROUNDOFF:
        return "CONVERGED_ROUNDOFF"
    if reason == INTERRUPTED:
        return "INTERRUPTED"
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
    def interrupted(self) -> bool:
        """True when a stop request ended the solve (no retry, no cutback)."""
        return self.reason == INTERRUPTED

    @property
    def reason_name(self) -> str:
        """PETSc's name of the reason."""
        return reason_name(self.reason)

    def then(self, again: SolveResult) -> SolveResult:
        """This failed attempt followed by ``again``: its reason, both attempts' counts."""
        return SolveResult(again.reason, self.newton_its + again.newton_its,
                           self.ksp_its + again.ksp_its, self.wall_s + again.wall_s)


@dataclass
class SolverStats:
    """The counts of a run's step solves (``summary.json``: ``solver``, ``wall_s``).

    Attributes:
        solves: SNES solves started (retries included).
        shortened: directions halved until ``g`` was finite at the full step.
        reversed: ascent directions reversed.
        filtered: directions scaled by a step filter; ``filter_s`` the time that took.
        evaluations: of ``g`` (``objective``), its gradient and its Hessian.
        linear_solve_s: time in linear solves; ``pc_setup_s`` of it in preconditioner set-ups.
        pattern_growths: how often the Jacobian's pattern had grown, found before a solve
            (reserved for the step) or within one (a pair beyond the reservation).
    """

    solves: int = 0
    shortened: int = 0
    reversed: int = 0
    filtered: int = 0
    filter_s: float = 0.0
    evaluations: dict[str, int] = field(
        default_factory=lambda: {"objective": 0, "gradient": 0, "hessian": 0})
    linear_solve_s: float = 0.0
    pc_setup_s: float = 0.0
    pattern_growths: dict[str, int] = field(
        default_factory=lambda: {"before_solve": 0, "in_solve": 0})
