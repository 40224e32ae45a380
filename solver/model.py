"""The model shell: what both discretisations share, over the sum of their terms.

:class:`TermModel` is the part of the time loop's :class:`solver.timeloop.Model` and of the
recorder's needs that depends only on the terms ``g = sum_k g_k`` (:class:`Terms`): whether
``g`` is finite at a state, a first guess reached by a free path, the repair of an iterate,
the solve with its lagging refreshes, the ``steps.csv`` columns and ``summary.json`` parts of
the terms and the reactions, the energy columns. A discretisation subclasses it and adds only
its own: its vectors and prescribed values, one solve, the explicit acceleration, probes and
fields (:class:`solver.fem.FemModel`, :class:`solver.mass_spring.MassSpringModel`).

The time loop's vectors are PETSc Vecs; the terms work in the model's space ``X``.
``view(vec)`` is the one map between them: the Vec itself for the FEM, its local array for the
spring network.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Generic, TypeVar

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from solver.contact.rigid import ContactPoints
from solver.io.recorder import FieldWriter
from solver.nonlinear.solve_result import SolveResult, SolverStats
from solver.physics.diagnostics import Diagnostics, all_finite
from solver.physics.integrators import Step
from solver.physics.reactions import Reactions
from solver.physics.terms import GuessOps, Report, Terms, free_first_guess, solve_lagged

__all__ = ["TermModel"]

X = TypeVar("X")
H = TypeVar("H")


class TermModel(Generic[X, H]):
    """The time loop's model over the sum of terms ``parts`` in the space ``X``.

    Args:
        parts: the terms of ``g``.
        view: the terms' view of a time-loop vector.
        reactions: the reaction columns of the Dirichlet groups.
        diagnostics: the energy, momentum and centre-of-mass columns.
        lagging: refreshes of lagged terms per step and their tolerance
            (:func:`solver.physics.terms.solve_lagged`).
        contact: the obstacles' contact points (their time, for the summary), if any.
    """

    dofs: int
    """The number of unknowns (global)."""
    cells: int
    """The number of cells of the mesh (global)."""
    constrained_dofs: np.ndarray
    """Local indices of the dofs with prescribed values."""
    bodies: list[tuple[np.ndarray, object]]
    """The owned dof nodes of each ``[[body]]`` and its spec (its initial motion); each
    discretisation sets these four in its constructor."""

    def __init__(self, parts: Terms[X, H], view: Callable[[PETSc.Vec], X], reactions: Reactions,
                 diagnostics: Diagnostics, lagging: tuple[int, float],
                 contact: ContactPoints | None = None):
        self.parts, self.view, self.reactions = parts, view, reactions
        self.diagnostics, self.lagging, self.contact = diagnostics, lagging, contact
        self.comm: MPI.Comm = diagnostics.comm

    # -- what a discretisation adds -------------------------------------------------------------

    def new_vector(self) -> PETSc.Vec:
        """A zero vector of the unknowns."""
        raise NotImplementedError

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """Set up ``g`` (its terms' hooks) for the step that ends at ``step.t``."""
        raise NotImplementedError

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Overwrite the constrained entries of ``x`` with the step's prescribed values."""
        raise NotImplementedError

    def acceleration(self, u: PETSc.Vec, a: PETSc.Vec) -> None:
        """``a = M^{-1} (s f - dPsi(u))`` (the explicit schemes)."""
        raise NotImplementedError

    def probe_values(self, u: PETSc.Vec) -> np.ndarray:
        """The displacement at the probes, ``(n, 3)``."""
        raise NotImplementedError

    def field_writer(self, path: Path, degree: int, enabled: bool, append: bool,
                     fields: Sequence[str] = ("displacement", "velocity")) -> FieldWriter:
        """The writer of the field file (XDMF) of ``fields``."""
        raise NotImplementedError

    def solve_once(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from ``x`` (overwritten), the lagged quantities fixed."""
        raise NotImplementedError

    def guess_ops(self) -> GuessOps[X]:
        """The vector operations of a free first guess, in the terms' space."""
        raise NotImplementedError

    def more_columns(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """Columns beyond the terms', reactions' and diagnostics' (each ``[[body]]``'s)."""
        return {}

    def more_column_names(self) -> list[str]:
        """The names of :meth:`more_columns`."""
        return []

    def more_summary(self) -> Report:
        """``summary.json`` parts beyond the terms' (the ``[[body]]`` list)."""
        return {}

    def model_summary(self, preset: str, reasons: dict[str, int],
                      failed_its: int) -> Report:
        """The ``summary.json`` keys of this kind of model (its solver's, its size's)."""
        return {}

    def solver_stats(self) -> SolverStats | None:
        """The step solver's counters and times (``None``: no PETSc solver)."""
        return None

    def result_field(self, u: PETSc.Vec, v: PETSc.Vec) -> object | None:
        """The final displacement as the model's own field, for ``RunResult`` (``None``)."""
        return None

    def close(self) -> None:
        """Free what the model holds beyond Python's reach (nothing)."""

    # -- the time loop's Model ----------------------------------------------------------------

    def finite_energy(self, x: PETSc.Vec) -> bool:
        """False where ``g(x)`` is not finite (checked where some term can be infinite)."""
        if not self.parts.can_be_infinite:
            return True
        return math.isfinite(sum(self.parts.values(self.view(x)).values()))

    def safe_start(self, u: PETSc.Vec, x: PETSc.Vec) -> bool:
        """``x`` on a free path from ``u``: :func:`solver.physics.terms.free_first_guess`."""
        if not self.parts.limits_steps:
            return True
        return free_first_guess(self.parts, self.view(u), self.view(x), self.guess_ops())

    def repair(self, x: PETSc.Vec) -> None:
        """Move ``x`` to where every term is defined (contact points out of obstacles)."""
        self.parts.repair(self.view(x))

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """:meth:`solve_once`, again after each lagging refresh (:func:`solve_lagged`)."""
        return solve_lagged(lambda: self.solve_once(x), self.parts, self.view(x), *self.lagging)

    def all_finite(self, vecs: list[PETSc.Vec]) -> bool:
        """True if every entry is finite on every rank."""
        return all_finite(vecs, self.comm)

    # -- the recorder's ---------------------------------------------------------------------------

    def term_columns(self, u: PETSc.Vec) -> dict[str, float]:
        """The terms' ``steps.csv`` columns of ``u``, then the reactions'."""
        x = self.view(u)
        nodal = np.asarray(u.getArray(readonly=True)).reshape(-1, 3)
        return {**self.parts.columns(x), **self.reactions.columns(x, nodal)}

    def column_names(self) -> list[str]:
        """The terms' ``steps.csv`` column names, the reactions', then :meth:`more_columns`'."""
        return (self.parts.column_names() + self.reactions.column_names()
                + self.more_column_names())

    def term_summary(self) -> Report:
        """The terms' parts of ``summary.json``, then :meth:`more_summary`."""
        return {**self.parts.summary(), **self.more_summary()}

    def energies(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """The energy, momentum and centre-of-mass columns of ``(u, v)``, then the others."""
        return {**self.diagnostics.record(u, v), **self.more_columns(u, v)}

    def reference_energy(self, first: dict[str, float]) -> float:
        """``E_ref = K_0 + |Psi_0| + ||f||_1 * diameter``."""
        return self.diagnostics.reference_energy(first)
