"""The ``steps.csv`` columns of each ``[[body]]``: momentum, centre of mass, contact forces.

With the mass ``M`` of the run (consistent or lumped), the reference positions ``X`` and the
dof nodes ``i`` of body ``k`` (a node two bodies share counts for the first):

    p_k = sum_i (M v)_i,   com_k = sum_i (M (X + u))_i / m_k,   m_k = sum_i (M 1)_i,
    F_k = - sum_i dC/dx_i,

``C`` the contact terms between surfaces (``<body>_contact_force_*``: barrier and friction of
``[contact] self``; a body's contact with itself adds nothing net) or with obstacles
(``<body>_obstacle_force_*``: planes, spheres, meshed obstacles), at the free dofs. The
bodies' momenta add up to the run's, their obstacle forces to ``contact_force_*``; their
contact forces add up to zero.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from solver.physics.terms import Report, Terms

__all__ = ["BodyColumns", "BodySet"]

_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class BodySet:
    """The ``[[body]]`` of a FEM run: what the model needs for their columns and summary.

    Attributes:
        names: the bodies' names (their volume groups).
        blocks: the owned dof nodes (blocks) of each body.
        specs: their :class:`solver.scene.records.BodySpec` (material, initial motion).
        table: each body's name, cells, volume, mass and material
            (:func:`solver.mesh.distribute.body_table`).
        between: the contact terms between surfaces (``None``: no such columns).
        obstacles: the contact terms with obstacles (``None``: no such columns).
    """

    names: tuple[str, ...]
    blocks: tuple[np.ndarray, ...]
    specs: tuple[Any, ...]
    table: tuple[dict[str, Any], ...]
    between: Terms[PETSc.Vec, PETSc.Mat] | None = None
    obstacles: Terms[PETSc.Vec, PETSc.Mat] | None = None

    def summary(self) -> Report:
        """``{"bodies": table}`` (``summary.json``)."""
        return {"bodies": list(self.table)}


class BodyColumns:
    """Per-body columns of a state.

    Args:
        comm: the communicator of the vectors.
        bodies: the bodies, their dof nodes and contact terms.
        X: the reference coordinates of the dof nodes (a Vec laid out like ``u``).
        mass_mult: ``mass_mult(x, y)`` sets ``y = M x``.
    """

    def __init__(self, comm: MPI.Comm, bodies: BodySet, X: PETSc.Vec,
                 mass_mult: Callable[[PETSc.Vec, PETSc.Vec], None]):
        self.comm, self.names, self.X, self.mass_mult = comm, list(bodies.names), X, mass_mult
        self.between, self.obstacles = bodies.between, bodies.obstacles
        taken = np.zeros(X.getLocalSize() // 3, dtype=bool)
        self._blocks = []
        for b in bodies.blocks:
            mine = np.asarray(b, dtype=np.int64)
            mine = mine[~taken[mine]]
            taken[mine] = True
            self._blocks.append(mine)
        self._w, self._Mw = X.duplicate(), X.duplicate()
        ones = X.duplicate()
        ones.set(1.0)
        self.masses = self._sums(ones)[:, 0]

    def _sums(self, w: PETSc.Vec, multiply: bool = True) -> np.ndarray:
        """``sum_i (M w)_i`` (or ``sum_i w_i``) per body and component, ``(bodies, 3)``."""
        if multiply:
            self.mass_mult(w, self._Mw)
            w = self._Mw
        a = w.getArray(readonly=True).reshape(-1, 3)
        local = np.array([a[b].sum(axis=0) for b in self._blocks]).reshape(-1, 3)
        return np.asarray(self.comm.allreduce(local, op=MPI.SUM))

    def _force(self, terms: Terms[PETSc.Vec, PETSc.Mat], u: PETSc.Vec) -> np.ndarray:
        """``- sum_i dC/dx_i`` of ``terms`` at ``u`` per body, ``(bodies, 3)``."""
        g = self._w
        with g.localForm() as local:
            local.set(0.0)
        terms.add_gradient(u, g)
        g.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        return -self._sums(g, multiply=False)

    def column_names(self) -> list[str]:
        """``<body>_momentum_*``, ``<body>_com_*`` and the force columns the scene has."""
        kinds = ["momentum", "com"]
        kinds += ["contact_force"] if self.between is not None else []
        kinds += ["obstacle_force"] if self.obstacles is not None else []
        return [f"{n}_{k}_{a}" for n in self.names for k in kinds for a in _AXES]

    def record(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """The columns of the state ``(u, v)``."""
        values = {"momentum": self._sums(v)}
        self._w.waxpy(1.0, self.X, u)
        values["com"] = self._sums(self._w) / self.masses[:, None]
        if self.between is not None:
            values["contact_force"] = self._force(self.between, u)
        if self.obstacles is not None:
            values["obstacle_force"] = self._force(self.obstacles, u)
        return {f"{n}_{kind}_{a}": float(array[k, c]) for kind, array in values.items()
                for k, n in enumerate(self.names) for c, a in enumerate(_AXES)}

    def destroy(self) -> None:
        """Free the work vectors."""
        self._w.destroy()
        self._Mw.destroy()
