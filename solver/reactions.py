"""Reaction forces and moments of the Dirichlet groups, from the residual at their dofs.

At a converged state the gradient of the incremental potential vanishes at every free dof; at
a constrained dof ``i`` it is what the support must supply:

    R_i = dg/dx_i = w (M (x - y))_i + dPsi/dx_i - s f_i - (contact, friction, damping forces)_i,

the force the support exerts on the body (``M a + f_int - f_ext`` of the equation of motion at
that node). Per Dirichlet group the ``steps.csv`` columns are its sum
``reaction_<group>_x/_y/_z`` (N) and its moment
``reaction_moment_<group>_x/_y/_z = sum_i (X_i + u_i - c) x R_i`` (N m) about ``c``: the
rotation's ``center`` for a rotated group, else the area centroid of the group's facets in the
reference configuration. A node on several groups counts in the first of them (scene order).
The FEM builds its groups in :func:`solver.fem.reactions`, the mass-spring model in its own
module; this one loads neither dolfinx nor UFL.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI

import numpy as np

__all__ = ["ReactionGroup", "Reactions", "disjoint", "group_names", "rotation_centre"]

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


@dataclass(frozen=True)
class ReactionGroup:
    """One group's nodes (local, owned, blocks of 3 dofs), their reference points, its centre."""

    name: str
    nodes: np.ndarray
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
        grad = self.gradient(x)
        local = np.zeros((len(self.groups), 6))
        for k, group in enumerate(self.groups):
            R = grad[group.nodes]
            local[k, :3] = R.sum(axis=0)
            arm = group.X + displacement[group.nodes] - group.centre
            local[k, 3:] = np.cross(arm, R).sum(axis=0)
        total = np.zeros_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return dict(zip(self.column_names(), map(float, total.ravel()), strict=True))


def disjoint(nodes_by_group: Sequence[np.ndarray], size: int) -> list[np.ndarray]:
    """Each group's nodes without those of an earlier group (a shared node counts once)."""
    taken = np.zeros(size, dtype=bool)
    out = []
    for nodes in nodes_by_group:
        mine = nodes[~taken[nodes]]
        taken[mine] = True
        out.append(mine)
    return out
