"""The FEM's own energy terms of the step: inertia, elasticity and the declared loads.

For the unknown displacement vector ``x`` (a PETSc Vec of the P1/P2 coefficients),

* :class:`InertiaTerm`: ``w/2 (x - y)^T M (x - y)`` with the consistent or lumped mass ``M``
  (:class:`ConsistentMass`, :class:`LumpedMass`), the integrator's weight ``w`` and predictor
  ``y``;
* :class:`ElasticTerm`: ``Psi(x) = int psi(F(u)) dx``, compiled from the material's ``psi`` in
  UFL with its first and second derivatives (:func:`elastic_forms`);
* :class:`LoadTerm`: ``-s f . x`` for the load vector ``f`` (gravity ``M g`` and tractions
  ``int t.v ds``) and the load factor ``s``.

Each is a :data:`DofTerm`; the problem (:class:`solver.problem.Problem`) sums
them with the terms a scene declares (contact, damping).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from solver import _compat
from solver.physics import kinematics
from solver.physics.materials import Material
from solver.physics.terms import EnergyTerm, Step, Term

__all__ = ["ConsistentMass", "DofTerm", "ElasticTerm", "FemTerm", "Forms", "InertiaTerm",
           "LoadTerm", "LumpedMass", "add_matrix", "assemble_scalar", "copy_into",
           "elastic_forms", "quiet_form_builds"]

DofTerm = Term[PETSc.Vec, PETSc.Mat]
"""A term of the FEM: on the problem's PETSc vector, its Hessian added to the PETSc matrix."""
FemTerm = EnergyTerm[PETSc.Vec, PETSc.Mat]
"""The defaults of a :data:`DofTerm` (a FEM term's base class)."""


def add_matrix(J: PETSc.Mat, scale: float, A: PETSc.Mat) -> None:
    """``J += scale A`` for an ``A`` on the elastic pattern.

    ``J`` has that pattern too unless a term inserted entries beyond it (surface contact
    pairs): then ``A``'s pattern is a subset of ``J``'s, and adding it as the same pattern
    would add the arrays entry by entry into the wrong places.
    """
    total = PETSc.Mat.InfoType.GLOBAL_SUM
    same = J.getInfo(total)["nz_used"] == A.getInfo(total)["nz_used"]
    structure = PETSc.Mat.Structure.SAME_NONZERO_PATTERN if same else \
        PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN
    J.axpy(scale, A, structure=structure)


class ConsistentMass:
    """The consistent mass ``M_ij = int rho phi_i . phi_j dx`` as an assembled matrix."""

    kind = "consistent"

    def __init__(self, M: PETSc.Mat, M_bc: PETSc.Mat):
        self.M, self.M_bc = M, M_bc

    def mult(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Set ``y = M x``."""
        self.M.mult(x, y)

    def add_to(self, J: PETSc.Mat, scale: float) -> None:
        """Add ``scale M`` to ``J`` outside the Dirichlet rows and columns."""
        add_matrix(J, scale, self.M_bc)

    def diagonal(self) -> PETSc.Vec:
        """Return the diagonal of ``M``."""
        return self.M.getDiagonal()


class LumpedMass:
    """A diagonal mass ``m`` (HRZ lumping; equal to vertex quadrature / row sums for P1)."""

    kind = "lumped"

    def __init__(self, m: PETSc.Vec, m_bc: PETSc.Vec):
        self.m, self.m_bc = m, m_bc
        self._work = m.duplicate()

    def mult(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Set ``y = diag(m) x``."""
        y.pointwiseMult(self.m, x)

    def add_to(self, J: PETSc.Mat, scale: float) -> None:
        """Add ``scale diag(m)`` to ``J`` outside the Dirichlet rows."""
        self._work.axpby(scale, 0.0, self.m_bc)
        J.setDiagonal(self._work, addv=PETSc.InsertMode.ADD_VALUES)

    def diagonal(self) -> PETSc.Vec:
        """Return ``m``."""
        return self.m.copy()


@dataclass
class Forms:
    """The compiled elastic forms: energy ``Psi``, residual ``dPsi/du``, Jacobian ``d2Psi``."""

    energy: Any
    residual: Any
    jacobian: Any
    quadrature_degree: int


def elastic_forms(u: Any, material: Material, quadrature_degree: int,
                  regions: Sequence[tuple[Material, int]] = (), markers: Any = None) -> Forms:
    """Compile ``Psi = int psi(F) dx`` and its first and second derivatives in ``u``.

    With ``regions`` (``(material, marker)`` pairs over the cell ``markers``) the energy is
    ``sum_k int_{Omega_k} psi_k(F) dx``: ``material`` on the cells marked 0, each region's
    on its own.
    """
    V = u.function_space
    dx = ufl.Measure(
        "dx", domain=V.mesh, subdomain_data=markers,
        metadata={"quadrature_degree": int(quadrature_degree)}
    )
    F = kinematics.deformation_gradient(u)
    if regions:
        energy = material.psi(F) * dx(0)
        for other, marker in regions:
            energy += other.psi(F) * dx(marker)
    else:
        energy = material.psi(F) * dx
    residual = ufl.derivative(energy, u, ufl.TestFunction(V))
    jacobian = ufl.derivative(residual, u, ufl.TrialFunction(V))
    return Forms(
        dolfinx.fem.form(energy),
        dolfinx.fem.form(residual),
        dolfinx.fem.form(jacobian),
        int(quadrature_degree),
    )


def assemble_scalar(form: Any, comm: MPI.Comm) -> float:
    """Assemble the functional ``form``, summed over the ranks."""
    return float(comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM))


def assembled_vector(form: Any) -> PETSc.Vec:
    """Assemble the linear ``form`` into a new vector, ghost contributions added."""
    b = dolfinx.fem.petsc.assemble_vector(form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    return b


def copy_into(x: PETSc.Vec, u: Any) -> None:
    """Copy ``x`` into the function ``u`` (ghosts updated)."""
    uv = _compat.petsc_vec(u)
    x.copy(uv)
    uv.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)


class ElasticTerm(FemTerm):
    """``Psi(x) = int psi(F) dx``; its Hessian is assembled first, with identity Dirichlet rows.

    Args:
        forms: the compiled elastic forms.
        u: the function the forms are built on (``x`` is copied into it).
        bcs: the Dirichlet conditions (their rows of ``J`` become identity rows).
        comm: the mesh's communicator.
        can_be_infinite: the material is undefined at ``J <= 0``.
    """

    def __init__(self, forms: Forms, u: Any, bcs: list[Any], comm: MPI.Comm,
                 can_be_infinite: bool = False):
        self.forms, self.u, self.bcs, self.comm = forms, u, bcs, comm
        self.can_be_infinite = can_be_infinite

    def set_u(self, x: PETSc.Vec) -> None:
        """:func:`copy_into` the forms' function."""
        copy_into(x, self.u)

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """``{"elastic": Psi(x)}``."""
        self.set_u(x)
        return {"elastic": assemble_scalar(self.forms.energy, self.comm)}

    def add_gradient(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """``b += dPsi(x)`` (ghost contributions added)."""
        self.set_u(x)
        dolfinx.fem.petsc.assemble_vector(b, self.forms.residual)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)

    def add_hessian(self, x: PETSc.Vec, J: PETSc.Mat) -> None:
        """``J += d2Psi(x)`` with identity Dirichlet rows, assembled."""
        self.set_u(x)
        dolfinx.fem.petsc.assemble_matrix(J, self.forms.jacobian, bcs=self.bcs)
        J.assemble()


class InertiaTerm(FemTerm):
    """``w/2 (x - y)^T M (x - y)`` (absent while ``w = 0``: quasi-static, explicit)."""

    def __init__(self, mass: ConsistentMass | LumpedMass, template: PETSc.Vec):
        self.mass = mass
        self.y = template.duplicate()
        self.weight = 0.0
        self._w, self._Mw = template.duplicate(), template.duplicate()

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """The step's weight ``w`` and predictor ``y``."""
        self.weight = step.weight
        if step.predictor is not None:
            step.predictor.copy(self.y)

    def _force(self, x: PETSc.Vec) -> PETSc.Vec:
        self._w.waxpy(-1.0, self.y, x)
        self.mass.mult(self._w, self._Mw)
        return self._Mw

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """``{"inertia": w/2 |x - y|_M^2}``."""
        if self.weight == 0.0:
            return {}
        Mw = self._force(x)
        return {"inertia": 0.5 * self.weight * self._w.dot(Mw)}

    def add_gradient(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """``b += w M (x - y)``."""
        if self.weight != 0.0:
            b.axpy(self.weight, self._force(x))

    def add_hessian(self, x: PETSc.Vec, J: PETSc.Mat) -> None:
        """``J += w M`` outside the Dirichlet rows and columns."""
        if self.weight != 0.0:
            self.mass.add_to(J, self.weight)


class LoadTerm(FemTerm):
    """``-s f . x``: the potential of the declared loads ``f`` at the load factor ``s``."""

    def __init__(self, f: PETSc.Vec | None):
        self.f, self.factor = f, 1.0

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """The step's load factor."""
        self.factor = step.load_factor

    def terms(self, x: PETSc.Vec) -> dict[str, float]:
        """``{"potential": -s f . x}`` (nothing without loads)."""
        return {} if self.f is None else {"potential": -self.factor * self.f.dot(x)}

    def add_gradient(self, x: PETSc.Vec, b: PETSc.Vec) -> None:
        """``b -= s f``."""
        if self.f is not None:
            b.axpy(-self.factor, self.f)


def _not_a_form_build(record: logging.LogRecord) -> bool:
    """False for the INFO lines of FFCx's form builds (setuptools on the root logger)."""
    if record.levelno > logging.INFO:
        return True
    message = record.getMessage()
    return not (message == "running build_ext" or "libffcx_" in message)


@contextlib.contextmanager
def quiet_form_builds() -> Iterator[None]:
    """Drop the build lines of FFCx's form compilation within the block.

    setuptools logs each build step on the root logger, whose level the build sets to INFO: a
    first run would print a dozen compiler lines. The filter is the block's, removed after it.
    """
    root = logging.getLogger()
    outer = _not_a_form_build not in root.filters  # a nested block leaves it to the outer one
    root.addFilter(_not_a_form_build)
    try:
        yield
    finally:
        if outer:
            root.removeFilter(_not_a_form_build)
