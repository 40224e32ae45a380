"""Reaction forces and moments of the Dirichlet groups, from the residual at their dofs.

At a converged state the gradient of the incremental potential vanishes at every free dof; at
a constrained dof ``i`` it is what the support must supply:

    R_i = dg/dx_i = w (M (x - y))_i + dPsi/dx_i - s f_i - (contact, friction, damping forces)_i,

the force the support exerts on the body (``M a + f_int - f_ext`` of the equation of motion at
that node). Per Dirichlet group the ``steps.csv`` columns are its sum
``reaction_<group>_x/_y/_z`` (N) and its moment
``reaction_moment_<group>_x/_y/_z = sum_i (X_i + u_i - c) x R_i`` (N m) about ``c``: the
rotation's ``center`` for a rotated group, else the area centroid of the group's facets in the
reference configuration. The sums run over the dofs the group prescribes (every component of a
rotation, the listed ``components`` otherwise); a dof that several groups prescribe counts in
the first of them (scene order).
The FEM builds its groups in :func:`solver.fem.reactions`, the mass-spring model in its own
module; this one loads neither dolfinx nor UFL.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI

import numpy as np

__all__ = ["ReactionGroup", "Reactions", "components", "disjoint", "group_names",
           "rotation_centre"]

_AXES = ("x", "y", "z")


def group_names(specs: Sequence[Any]) -> list[str]:
    """The Dirichlet groups of ``specs`` in scene order, each once."""
    return list(dict.fromkeys(d.group for d in specs))


def rotation_centre(specs: Sequence[Any], name: str) -> np.ndarray | None:
    """The ``center`` of a rotation prescribed on group ``name`` (``None``: none is)."""
    for d in specs:
        if d.group == name and d.rotation is not None:
            return np.asarray(d.rotation.center, dtype=float)
    return None


def components(specs: Sequence[Any], name: str) -> list[int]:
    """The displacement components the specs of group ``name`` prescribe."""
    comps: set[int] = set()
    for d in specs:
        if d.group == name:
            comps.update((0, 1, 2) if d.rotation is not None else d.components)
    return sorted(comps)


@dataclass(frozen=True)
class ReactionGroup:
    """One group's prescribed dofs, their nodes' reference points and the group's centre.

    Attributes:
        name: the group.
        dofs: local owned dof indices ``3 node + component``.
        X: the reference point of each dof's node, one row per dof.
        centre: the point the moment is taken about.
    """

    name: str
    dofs: np.ndarray
    X: np.ndarray
    centre: np.ndarray


class Reactions:
    """The reaction columns of the Dirichlet groups of one model.

    Args:
        groups: the groups, their nodes disjoint.
        gradient: ``gradient(x)``, the full gradient of ``g`` (no Dirichlet rows) as an array
            of shape ``(local nodes, 3)`` whose owned rows are complete.
        comm: the communicator the nodes are spread over.
    """

    def __init__(self, groups: Sequence[ReactionGroup],
                 gradient: Callable[[Any], np.ndarray], comm: MPI.Comm):
        self.groups, self.gradient, self.comm = list(groups), gradient, comm

    @classmethod
    def none(cls) -> Reactions:
        """No Dirichlet groups: no columns."""
        return cls([], lambda x: np.zeros((0, 3)), MPI.COMM_SELF)

    def column_names(self) -> list[str]:
        """``reaction_<group>_x/_y/_z`` then ``reaction_moment_<group>_x/_y/_z`` per group."""
        names: list[str] = []
        for group in self.groups:
            names += [f"reaction_{group.name}_{a}" for a in _AXES]
            names += [f"reaction_moment_{group.name}_{a}" for a in _AXES]
        return names

    def columns(self, x: Any, displacement: np.ndarray) -> dict[str, float]:
        """The reaction force and moment of each group at the state ``x``.

        Args:
            x: the state, as the gradient takes it.
            displacement: its nodal displacements, shape ``(local nodes, 3)``.
        """
        if not self.groups:
            return {}
        grad = self.gradient(x).ravel()
        disp = displacement.reshape(-1, 3)
        local = np.zeros((len(self.groups), 6))
        for k, group in enumerate(self.groups):
            R = np.zeros((len(group.dofs), 3))
            R[np.arange(len(group.dofs)), group.dofs % 3] = grad[group.dofs]
            local[k, :3] = R.sum(axis=0)
            arm = group.X + disp[group.dofs // 3] - group.centre
            local[k, 3:] = np.cross(arm, R).sum(axis=0)
        total = np.zeros_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return dict(zip(self.column_names(), map(float, total.ravel()), strict=True))


def disjoint(dofs_by_group: Sequence[np.ndarray], size: int) -> list[np.ndarray]:
    """Each group's dofs without those of an earlier group (a shared dof counts once)."""
    taken = np.zeros(size, dtype=bool)
    out = []
    for dofs in dofs_by_group:
        mine = np.unique(dofs[~taken[dofs]])
        taken[mine] = True
        out.append(mine)
    return out
