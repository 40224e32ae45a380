"""Cell fields of the output: the Cauchy stress, its von Mises value and ``J``, per cell.

For the displacement ``u`` with ``F = I + grad u``, ``J = det F`` and the first Piola stress
``P = d psi / d F`` of the material,

    sigma = P F^T / J,    sigma_vm = sqrt(3/2 s:s),  s = sigma - tr(sigma)/3 I,

each written as its average over the cell, ``(1/|K|) int_K . dx`` (one assembly of all eleven
components over a DG0 space, at the elastic forms' quadrature degree). For P1 and materials of
``F`` alone, sigma is constant in a cell and the average is its value. With bodies of their own
materials (``[[body]]``) each cell's ``P`` is that of its body's ``psi``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import numpy as np
import ufl

from solver import _compat
from solver.physics.kinematics import deformation_gradient, first_piola

__all__ = ["CELL_FIELDS", "CellFields"]

CELL_FIELDS = ("cauchy_stress", "von_mises", "J")
"""The cell fields, in the order of their components (9, 1, 1)."""

_SLICES = {"cauchy_stress": slice(0, 9), "von_mises": slice(9, 10), "J": slice(10, 11)}


def _values(material: Any, F: Any) -> Any:
    """The eleven components ``(sigma_ij, sigma_vm, J)`` of ``material`` at ``F``."""
    J = ufl.det(F)
    sigma = first_piola(material.psi, F) * F.T / J
    s = ufl.dev(sigma)
    vm = ufl.sqrt(1.5 * ufl.inner(s, s))
    return ufl.as_vector([sigma[i, j] for i in range(3) for j in range(3)] + [vm, J])


class CellFields:
    """Cell averages of the Cauchy stress, von Mises stress and ``J`` of a displacement.

    Args:
        u: the displacement function (its current values are used).
        material: the material (``psi(F)``) of the cells marked 0, or of all without regions.
        quadrature_degree: of the averages.
        regions: ``(material, marker)`` pairs of the bodies (``Problem.regions``).
        markers: the cell markers of ``regions``.
    """

    def __init__(self, u: Any, material: Any, quadrature_degree: int,
                 regions: Sequence[tuple[Any, int]] = (), markers: Any = None):
        mesh = u.function_space.mesh
        self.W = _compat.vector_function_space(mesh, "DG", 0, dim=11)
        w = ufl.TestFunction(self.W)
        dx = ufl.Measure("dx", domain=mesh, subdomain_data=markers,
                         metadata={"quadrature_degree": quadrature_degree})
        F = deformation_gradient(u)
        if regions:
            form = ufl.inner(_values(material, F), w) * dx(0)
            for other, marker in regions:
                form += ufl.inner(_values(other, F), w) * dx(marker)
        else:
            form = ufl.inner(_values(material, F), w) * dx
        self._form = dolfinx.fem.form(form)
        one = ufl.as_vector([1.0] * 11)
        volume = dolfinx.fem.petsc.assemble_vector(dolfinx.fem.form(ufl.inner(one, w) * dx))
        self._volume = volume.getArray(readonly=True).copy()
        owned = mesh.topology.index_map(mesh.topology.dim).size_local
        self._cells = _compat.cell_dofs(self.W)[:owned, 0]
        self._b = volume

    def values(self, names: Sequence[str]) -> dict[str, np.ndarray]:
        """The fields ``names`` of the owned cells, ``(cells, components)`` each."""
        b = self._b
        with b.localForm() as local:
            local.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, self._form)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        avg = (b.getArray(readonly=True) / self._volume).reshape(-1, 11)[self._cells]
        return {name: avg[:, _SLICES[name]] for name in names}
