"""The contact parts (:mod:`solver.contact.rigid`) carried to a model's unknowns at its nodes.

:class:`NodeContact` is the one adapter between the points' positions and a model's dofs:
``Term[Array, Array]`` parts in, one ``Term[X, H]`` out. The FEM's subclass works on its
PETSc vectors (:class:`solver.contact.dof_terms.PointTerms`), the mass-spring model's on NumPy
arrays (:class:`solver.physics.spring_terms.NodalPoints`); each says how its vector's entries
are read and written and how blocks enter its matrix, nothing else.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import TypeVar

import numpy as np

from solver.contact.rigid import ContactPoints, PointTerm
from solver.physics.terms import EnergyTerm, Report, Step, Terms

__all__ = ["NodeContact"]

X = TypeVar("X")
H = TypeVar("H")


class NodeContact(EnergyTerm[X, H]):
    """The contact parts at nodes of a model's unknowns, as one term (both models' adapter).

    A displacement ``x`` (the model's vector ``X``) holds three entries per node; the
    contact points are the nodes ``nodes`` (their reference positions ``points.X``), so their
    positions are ``X + x[nodes]``. Gradients and Hessian blocks of the parts act on the free
    components only (``free``: per point, 1 for a free component, 0 for a constrained one).
    A model's subclass reads and writes its vectors (:meth:`entries`, :meth:`write`) and adds
    the blocks to its matrix ``H`` (:meth:`add_blocks`).
    """

    def __init__(self, points: ContactPoints, parts: Sequence[PointTerm], nodes: np.ndarray,
                 free: np.ndarray, info: Report | None = None):
        self.points = points
        self.parts: Terms[np.ndarray, np.ndarray] = Terms(parts)
        self.nodes, self.free = nodes, free
        self.can_be_infinite = self.parts.can_be_infinite
        self.limits_steps = self.parts.limits_steps
        self.info: Report = dict(info or {})
        """The contact's settings as ``summary.json`` reports them (:func:`.rigid.settings_for`)."""

    def entries(self, x: X, writable: bool = False) -> np.ndarray:
        """The local entries of the model's vector ``x``, as a flat NumPy array (a view)."""
        raise NotImplementedError

    def write(self, x: X, flat: np.ndarray) -> None:
        """Set the local entries of ``x`` to ``flat``."""
        raise NotImplementedError

    def add_blocks(self, blocks: np.ndarray, H: H) -> None:
        """Add the 3x3 ``blocks`` of the contact nodes to the model's matrix ``H``."""
        raise NotImplementedError

    def positions(self, x: X) -> np.ndarray:
        """The current positions ``X + u`` of the contact points of the displacement ``x``."""
        return self.points.X + self.entries(x).reshape(-1, 3)[self.nodes]

    def begin_step(self, step: Step[X]) -> None:
        """The parts' hook, with the start as positions."""
        if step.u_start is not None:
            self.parts.begin_step(Step(step.t, step.h, u_start=self.positions(step.u_start)))

    def update_lagging(self, x: X) -> float:
        """The parts' lagged quantities at the positions of ``x``."""
        return self.parts.update_lagging(self.positions(x))

    def terms(self, x: X) -> dict[str, float]:
        """The parts' values (``contact``, ``friction``)."""
        t0 = time.perf_counter()
        out = self.parts.values(self.positions(x))
        self.points.seconds += time.perf_counter() - t0
        return out

    def add_gradient(self, x: X, g: X) -> None:
        """Add the parts' gradient to the free components of the contact nodes of ``g``."""
        t0 = time.perf_counter()
        local = np.zeros((len(self.nodes), 3))
        self.parts.add_gradient(self.positions(x), local)
        self.entries(g, writable=True).reshape(-1, 3)[self.nodes] += local * self.free
        self.points.seconds += time.perf_counter() - t0

    def add_hessian(self, x: X, H: H) -> None:
        """Add the parts' 3x3 blocks (free components only) to ``H`` (:meth:`add_blocks`)."""
        t0 = time.perf_counter()
        blocks = np.zeros((len(self.nodes), 3, 3))
        self.parts.add_hessian(self.positions(x), blocks)
        blocks *= self.free[:, :, None] * self.free[:, None, :]
        self.add_blocks(blocks, H)
        self.points.seconds += time.perf_counter() - t0

    def max_step(self, x: X, dx: X) -> float:
        """The parts' largest fraction of the direction ``dx``."""
        return self.parts.max_step(self.positions(x),
                                   self.entries(dx).reshape(-1, 3)[self.nodes])

    def repair(self, x: X) -> int:
        """Move the free components of the points the parts move; return how many moved."""
        old = self.positions(x)
        new = old.copy()
        moved = self.parts.repair(new)
        if moved:
            flat = self.entries(x).copy()
            flat.reshape(-1, 3)[self.nodes] += (new - old) * self.free
            self.write(x, flat)
        return moved

    def columns(self, x: X) -> dict[str, float]:
        """The parts' ``steps.csv`` columns of the displacement ``x``."""
        return self.parts.columns(self.positions(x))

    def column_names(self) -> list[str]:
        """The parts' column names."""
        return self.parts.column_names()

    def summary(self) -> Report | None:
        """``{"contact": info}``: the settings used (:func:`solver.contact.rigid.settings_for`)."""
        return {"contact": {**self.info, "points": self.points.points}}
