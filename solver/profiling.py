"""Wall-clock accounting of a run: named phases, and the linear solver's share from PETSc's log.

:class:`Timers` sums seconds per phase (``mesh``, ``compile``, ``objective``, ``residual``,
``jacobian``, ``solve``, ``output``); :class:`LinearLog` reads ``KSPSolve`` and ``PCSetUp`` from
PETSc's event log, which is how the factorisation and the AMG set-up are measured.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from petsc4py import PETSc

__all__ = ["ASSEMBLY_PHASES", "LinearLog", "Timers", "timed"]

ASSEMBLY_PHASES = ("objective", "residual", "jacobian")
"""Timed evaluations of ``g``, its gradient and Hessian (summed as ``wall_s.assemble``)."""


class Timers:
    """Seconds per phase: ``add(phase, s)`` or ``with timers.phase(name): ...``."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)

    def add(self, phase: str, seconds: float) -> None:
        """Add ``seconds`` to ``phase``."""
        self.totals[phase] += seconds

    def phase(self, name: str) -> _Phase:
        """Return a context manager that times its body into ``name``."""
        return _Phase(self, name)


class _Phase:
    def __init__(self, timers: Timers, name: str):
        self.timers, self.name = timers, name

    def __enter__(self) -> None:
        self.t0 = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.timers.add(self.name, time.perf_counter() - self.t0)


def timed(timer: Callable[[str, float], None], phase: str,
          fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap ``fn`` so that each call's duration is reported as ``timer(phase, seconds)``."""

    def wrapper(*args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            timer(phase, time.perf_counter() - t0)

    return wrapper


_LOG_STARTED = False


@dataclass(frozen=True)
class LinearLog:
    """This rank's linear-solver totals so far, from PETSc's event log (started on first use).

    ``seconds`` is ``KSPSolve`` plus ``PCSetUp``: PETSc logs the preconditioner set-up
    (factorisation, AMG hierarchy) before and outside ``KSPSolve``; nested set-ups (AMG levels)
    count once. ``solves`` counts ``KSPSolve`` calls.
    """

    solves: int
    seconds: float
    pc_setup: float

    @staticmethod
    def now() -> LinearLog:
        """Return the totals at this moment."""
        global _LOG_STARTED
        if not _LOG_STARTED:
            PETSc.Log.begin()
            _LOG_STARTED = True
        ksp = PETSc.Log.Event("KSPSolve").getPerfInfo()
        pc = float(PETSc.Log.Event("PCSetUp").getPerfInfo()["time"])
        return LinearLog(int(ksp["count"]), float(ksp["time"]) + pc, pc)
