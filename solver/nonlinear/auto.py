"""The step solver a scene's ``[solver] preset`` names, and ``auto``: two solvers, one switch.

:func:`make_solver` is where a preset name becomes solver objects: a
:class:`solver.nonlinear.snes.NonlinearSolver`, wrapped in a
:class:`solver.nonlinear.reuse_solver.ReuseSolver` for the presets that keep their preconditioner,
and for ``auto`` an :class:`AutoSolver` holding the two presets
:func:`solver.nonlinear.presets.auto_plan` picks by the problem's size. The first preset's solves
stop at :data:`solver.nonlinear.presets.AUTO_SWITCH_ITS` iterations; a longer or failed solve
switches the rest of the run to the second, and a failed one is retried with it before any cutback.
Every plan is wrapped in a :class:`LinearFallback`: a step whose linear solve failed is solved again
with :data:`solver.nonlinear.presets.LINEAR_FALLBACK`'s preset before the time loop cuts it back.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from petsc4py import PETSc

from solver.nonlinear import presets
from solver.nonlinear.evaluations import Timer
from solver.nonlinear.presets import LINEAR_FALLBACK, REUSE, resolve_plan
from solver.nonlinear.reuse import RefreshRule
from solver.nonlinear.reuse_solver import ReuseSolver
from solver.nonlinear.snes import NonlinearSolver
from solver.nonlinear.solve_result import SolveResult, SolverStats

__all__ = ["AutoSolver", "LinearFallback", "StepSolver", "make_solver"]


class StepSolver(Protocol):
    """What the FEM model asks of its step solver (every class of this module's plan)."""

    @property
    def preset(self) -> str:
        """The preset solving now."""
        ...

    prefix: str
    merit: str
    stats: SolverStats

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins."""
        ...

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x`` (overwritten)."""
        ...

    def summary(self) -> dict[str, object]:
        """The solver's part of ``summary.json``."""
        ...

    @property
    def snes(self) -> PETSc.SNES:
        """The SNES solving now (for studies that read its KSP)."""
        ...

    def destroy(self) -> None:
        """Free the PETSc objects."""
        ...


class AutoSolver:
    """``first`` until a solve fails or takes more than ``AUTO_SWITCH_ITS``, then ``second()``."""

    def __init__(self, first: StepSolver, second: Callable[[], StepSolver]):
        self.current, self._second = first, second
        self.prefix, self.merit, self.stats = first.prefix, first.merit, first.stats
        self.switched: dict[str, Any] | None = None
        """Once switched: ``from``, ``to``, ``reason`` (``iterations`` or ``failure``),
        ``solve`` (its number) and ``reuse_before`` (the first rule's counts)."""
        self._h: float | None = None

    @property
    def preset(self) -> str:
        """The preset solving now."""
        return self.current.preset

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins."""
        self._h = h
        self.current.step_size(h)

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x``, switching (and retrying a failure) as the rule says."""
        if self.switched is not None:
            return self.current.solve(x)
        start = x.copy()
        result = self.current.solve(x)
        if result.interrupted or (result.converged and
                                  result.newton_its <= presets.AUTO_SWITCH_ITS):
            return result
        out_of_its = result.converged or \
            result.reason == PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        self._switch("iterations" if out_of_its else "failure")
        if result.converged:
            return result
        start.copy(x)
        return result.then(self.current.solve(x))

    def _switch(self, reason: str) -> None:
        """Continue with the second solver (for the rest of the run)."""
        first = self.current
        solve, reuse_before = self.stats.solves, first.summary()["reuse"]
        first.destroy()
        self.current = self._second()
        self.switched = {"from": first.preset, "to": self.current.preset, "reason": reason,
                         "solve": solve, "reuse_before": reuse_before}
        if self._h is not None:
            self.current.step_size(self._h)

    def summary(self) -> dict[str, object]:
        """The current solver's summary, and the switch."""
        return {**self.current.summary(), "switched": self.switched}

    @property
    def snes(self) -> PETSc.SNES:
        """The SNES solving now."""
        return self.current.snes

    def destroy(self) -> None:
        """Free the current SNES."""
        self.current.destroy()


class LinearFallback:
    """``plan``, and a step whose linear solve failed solved again by ``fallback()``.

    The fallback solver is built at the first such step and kept; the plan solves the next
    step again. ``summary.json`` counts the retries (``solver.linear_fallbacks``).
    """

    def __init__(self, plan: StepSolver, fallback: Callable[[], StepSolver] | None,
                 name: str | None):
        self.plan, self._make = plan, fallback
        self._fallback: StepSolver | None = None
        self.prefix, self.merit, self.stats = plan.prefix, plan.merit, plan.stats
        self.name, self.steps, self.recovered = name, 0, 0
        self._h: float | None = None

    @property
    def preset(self) -> str:
        """The plan's preset."""
        return self.plan.preset

    def step_size(self, h: float) -> None:
        """A step of size ``h`` begins."""
        self._h = h
        self.plan.step_size(h)

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x``; after a failed linear solve, again with the fallback."""
        start = x.copy()
        result = self.plan.solve(x)
        if result.reason != PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE or \
                self._make is None:
            return result
        if self._fallback is None:
            self._fallback = self._make()
        fallback = self._fallback
        if self._h is not None:
            fallback.step_size(self._h)
        self.steps += 1
        start.copy(x)
        again = fallback.solve(x)
        self.recovered += int(again.converged)
        return result.then(again)

    def summary(self) -> dict[str, object]:
        """The plan's summary, and the fallbacks."""
        return {**self.plan.summary(), "linear_fallbacks": {
            "to": self.name, "steps": self.steps, "recovered": self.recovered}}

    @property
    def snes(self) -> PETSc.SNES:
        """The plan's SNES."""
        return self.plan.snes

    def destroy(self) -> None:
        """Free the SNES objects."""
        self.plan.destroy()
        if self._fallback is not None:
            self._fallback.destroy()


def make_solver(problem: Any, preset: str, dofs: int, options: dict[str, str] | None = None,
                merit: str = "energy", safeguard: bool = False,
                timer: Timer | None = None) -> StepSolver:
    """The step solver of the preset name ``preset`` (``auto`` resolved at ``dofs`` dofs).

    Raises:
        ValueError: for an unknown preset (naming the known ones) or options PETSc refuses.
    """
    first, second = resolve_plan(preset, dofs, bool(getattr(problem, "limits_steps", False)))
    stats = SolverStats()

    def build(name: str, max_it: int | None = None) -> StepSolver:
        def solver(**hooks: Any) -> NonlinearSolver:
            return NonlinearSolver(problem, name, options, merit=merit, safeguard=safeguard,
                                   timer=timer, stats=stats, max_it=max_it, **hooks)

        if name in REUSE:
            return ReuseSolver(solver, RefreshRule(**REUSE[name]))  # type: ignore[arg-type]
        return solver()

    plan = build(first) if second is None else AutoSolver(build(first, presets.AUTO_SWITCH_ITS),
                                                          lambda: build(second))
    name = LINEAR_FALLBACK.get(second or first)
    return LinearFallback(plan, (lambda: build(name)) if name else None, name)
