"""Rayleigh damping as a dissipation potential of the step (``[damping] mass, stiffness``).

With the scheme's velocity ``v(u) = c/h (u - base)`` (implicit Euler: ``c = 1``,
``base = u_n``; BDF2: ``c = 3/2``, ``base = (4 u_n - u_{n-1})/3``) the damping force
``C v`` with ``C = alpha M + beta K_0`` is the gradient of

    R(u) = c/(2h) (u - base)^T C (u - base),

added to ``g``: ``dR/du = C v(u)``, ``d2R/du2 = c/h C``. ``K_0`` is the small-strain stiffness,
the Hessian of ``int psi_lin(eps(w)) dx`` (the linear-elastic energy of ``w = u - base`` in
UFL), assembled once; ``M`` the problem's (consistent or lumped) mass. A mode of frequency
``omega`` then has the damping ratio ``zeta = alpha/(2 omega) + beta omega/2``.
"""

from __future__ import annotations

from typing import Any

from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from solver.physics.fem_terms import FemTerm, add_matrix
from solver.physics.materials import linear_psi
from solver.physics.terms import Step
from solver.problem import LumpedMass, Problem

__all__ = ["RayleighDamping"]


class RayleighDamping(FemTerm):
    """The term ``R`` of :class:`solver.problem.Problem` (``alpha`` in 1/s, ``beta`` in s)."""

    def __init__(self, problem: Problem, alpha: float, beta: float):
        self.alpha, self.beta = alpha, beta
        self.C, self.C_bc = self._operators(problem)
        self.base = problem.new_vector()
        self._w, self._Cw = self.base.duplicate(), self.base.duplicate()
        self.scale = 0.0

    def _operators(self, problem: Problem) -> tuple[PETSc.Mat, PETSc.Mat]:
        """``C`` and ``C`` with zero Dirichlet rows and columns (for the Jacobian)."""
        V = problem.V
        w = dolfinx.fem.Function(V)
        mu, lmbda = problem.material.small_strain()
        energy = linear_psi(mu, lmbda, ufl.Identity(3) + ufl.grad(w)) * ufl.dx(
            domain=V.mesh, metadata={"quadrature_degree": max(1, 2 * (problem.degree - 1))})
        form = dolfinx.fem.form(ufl.derivative(ufl.derivative(
            energy, w, ufl.TestFunction(V)), w, ufl.TrialFunction(V)))
        mats = []
        for bcs, mass in ((None, _mass_of(problem, False)), (problem.bcs, _mass_of(problem, True))):
            C = dolfinx.fem.petsc.create_matrix(problem.forms.jacobian)
            C.zeroEntries()
            if bcs is None:
                dolfinx.fem.petsc.assemble_matrix(C, form)
            else:
                dolfinx.fem.petsc.assemble_matrix(C, form, bcs=bcs, diagonal=0.0)
            C.assemble()
            C.scale(self.beta)
            if isinstance(mass, PETSc.Vec):
                d = mass.copy()
                d.scale(self.alpha)
                C.setDiagonal(d, addv=PETSc.InsertMode.ADD_VALUES)
            else:
                C.axpy(self.alpha, mass, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
            mats.append(C)
        return mats[0], mats[1]

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """Fix ``c/h`` and ``base`` of the step (an explicit step has no velocity map)."""
        if step.velocity is None:
            return
        c, base = step.velocity
        self.scale = c / step.h
        base.copy(self.base)

    def _force(self, x: PETSc.Vec) -> PETSc.Vec:
        self._w.waxpy(-1.0, self.base, x)
        self.C.mult(self._w, self._Cw)
        return self._Cw

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """Return ``{"damping": R(x)}``."""
        if self.scale == 0.0:
            return {}
        Cw = self._force(x)
        return {"damping": 0.5 * self.scale * self._w.dot(Cw)}

    def add_gradient(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """``b += c/h C (x - base)``."""
        if self.scale != 0.0:
            b.axpy(self.scale, self._force(x))

    def add_hessian(self, x: PETSc.Vec, J: PETSc.Mat) -> None:
        """``J += c/h C`` (zero Dirichlet rows and columns)."""
        if self.scale != 0.0:
            add_matrix(J, self.scale, self.C_bc)


def _mass_of(problem: Problem, constrained: bool) -> Any:
    """The mass matrix (or lumped vector), with zero Dirichlet rows if ``constrained``."""
    mass = problem.mass
    if isinstance(mass, LumpedMass):
        return mass.m_bc if constrained else mass.m
    return mass.M_bc if constrained else mass.M
