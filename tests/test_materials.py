"""Materials: closed-form energy densities under homogeneous deformations, and parameters."""

from __future__ import annotations

import math

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl

from solver import _compat
from solver.physics import kinematics
from solver.physics.materials import (
    MATERIALS,
    Linear,
    NeoHookean,
    StableNeoHookean,
    default_quadrature_degree,
    lame_parameters,
    make_material,
)

E, NU = 2.0e5, 0.3
MU, LMBDA = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))
STRETCH = np.array([1.2, 0.9, 1.05])
C10, C01 = 0.3 * MU, 0.2 * MU
"""Mooney-Rivlin with ``2 (c10 + c01) = mu`` and ``K = lambda + 2 mu / 3``: the same small-strain
limit as ``(E, nu)``."""
BULK = LMBDA + 2 * MU / 3


def make(model: str):
    """The material with this file's parameters."""
    if model == "mooney-rivlin":
        return make_material(model, c10=C10, c01=C01, bulk_modulus=BULK)
    return make_material(model, E, NU)


def rotation(angle: float, axis: np.ndarray) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def closed_form(model: str, lam: np.ndarray) -> float:
    """Psi of F = R diag(lam) from the principal stretches (independent of the UFL code)."""
    if model == "linear":
        e = lam - 1.0
        return MU * np.sum(e**2) + 0.5 * LMBDA * np.sum(e) ** 2
    if model == "stvk":
        e = 0.5 * (lam**2 - 1.0)
        return MU * np.sum(e**2) + 0.5 * LMBDA * np.sum(e) ** 2
    J, ic = np.prod(lam), np.sum(lam**2)
    if model == "mooney-rivlin":
        i2 = lam[0] ** 2 * lam[1] ** 2 + lam[1] ** 2 * lam[2] ** 2 + lam[0] ** 2 * lam[2] ** 2
        return (C10 * (J ** (-2 / 3) * ic - 3) + C01 * (J ** (-4 / 3) * i2 - 3)
                + 0.5 * BULK * (J - 1) ** 2)
    if model == "neo-hookean":
        return 0.5 * MU * (ic - 3) - MU * math.log(J) + 0.5 * LMBDA * math.log(J) ** 2
    mu, lm = 4 / 3 * MU, LMBDA + 5 / 6 * MU
    alpha = 1 + mu / lm - mu / (4 * lm)
    rest = 0.5 * lm * (1 - alpha) ** 2 - 0.5 * mu * math.log(4.0)
    return (0.5 * mu * (ic - 3) + 0.5 * lm * (J - alpha) ** 2 - 0.5 * mu * math.log(ic + 1)
            - rest)


def energy_of_homogeneous(model: str, F0: np.ndarray) -> float:
    """Assemble int psi(F) dx over the unit cube for u = (F0 - I) X, divided by the volume."""
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    V = _compat.vector_function_space(mesh, "Lagrange", 1)
    u = dolfinx.fem.Function(V)
    G = F0 - np.eye(3)
    u.interpolate(lambda x: G @ x)
    psi = make(model).psi(kinematics.deformation_gradient(u))
    form = dolfinx.fem.form(psi * ufl.dx(domain=mesh, metadata={"quadrature_degree": 1}))
    return float(mesh.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM))


@pytest.mark.parametrize("model", list(MATERIALS))
def test_energy_density_closed_form_stretch(model):
    value = energy_of_homogeneous(model, np.diag(STRETCH))
    expected = closed_form(model, STRETCH)
    assert value == pytest.approx(expected, rel=1e-12), f"{model}: {value} vs {expected}"


@pytest.mark.parametrize("model", ["stvk", "neo-hookean", "stable-neo-hookean", "mooney-rivlin"])
def test_energy_density_is_frame_indifferent(model):
    R = rotation(0.7, np.array([1.0, 2.0, 0.5]))
    value = energy_of_homogeneous(model, R @ np.diag(STRETCH))
    expected = closed_form(model, STRETCH)
    assert value == pytest.approx(expected, rel=1e-10), f"{model}: {value} vs {expected}"


@pytest.mark.parametrize("model", ["stvk", "neo-hookean", "stable-neo-hookean", "mooney-rivlin"])
def test_small_strain_limit_is_linear_elasticity(model):
    eps = 1e-5 * np.array([[1.0, 0.4, -0.2], [0.4, -0.5, 0.3], [-0.2, 0.3, 0.8]])
    F0 = np.eye(3) + eps
    lin = energy_of_homogeneous("linear", F0)
    value = energy_of_homogeneous(model, F0)
    assert abs(value - lin) / lin < 1e-4, f"{model}: {value} vs linear {lin}"


@pytest.mark.parametrize("model", list(MATERIALS))
def test_the_rest_state_has_no_energy_and_no_stress(model):
    """psi(I) = 0 and P(I) = d psi / d F (I) = 0, evaluated on psi itself (UFL)."""
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 1, 1, 1)
    material = make(model)
    identity = ufl.Identity(3)
    P = kinematics.first_piola(material.psi, identity)
    dx = ufl.dx(domain=mesh, metadata={"quadrature_degree": 1})

    def integral(expr):
        return mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * dx)),
                                   op=MPI.SUM)

    assert abs(integral(material.psi(identity))) < 1e-9 * E, "psi(I) = 0"
    assert math.sqrt(integral(ufl.inner(P, P))) < 1e-9 * E, "P(I) = 0"
    # a small stretch does store energy (the check above is not vacuous)
    assert energy_of_homogeneous(model, np.diag([1.01, 1.0, 1.0])) > 1e-6 * E


def test_stable_neo_hookean_is_finite_when_inverted_and_neo_hookean_is_not():
    F0 = np.diag([-0.8, 1.0, 1.0])
    value = energy_of_homogeneous("stable-neo-hookean", F0)
    assert value == pytest.approx(closed_form("stable-neo-hookean", np.array([-0.8, 1, 1])))
    assert not math.isfinite(energy_of_homogeneous("neo-hookean", F0))
    assert NeoHookean.requires_positive_j and not StableNeoHookean.requires_positive_j


def test_lame_parameters_against_hand_values_and_the_bulk_modulus():
    assert lame_parameters(2.5, 0.25) == pytest.approx((1.0, 1.0)), "nu = 1/4: lambda = mu"
    assert lame_parameters(3.0, 0.0) == pytest.approx((1.5, 0.0)), "nu = 0: lambda = 0"
    mu, lmbda = lame_parameters(E, NU)
    assert lmbda + 2 * mu / 3 == pytest.approx(E / (3 * (1 - 2 * NU))), "bulk modulus K"
    assert mu * (3 * lmbda + 2 * mu) / (lmbda + mu) == pytest.approx(E), "Young's modulus"


@pytest.mark.parametrize(
    ("E_", "nu", "word"),
    [(0.0, 0.3, "youngs_modulus"), (-1.0, 0.3, "youngs_modulus"), (1.0, 0.5, "poisson_ratio"),
     (1.0, -1.0, "poisson_ratio"), (math.nan, 0.3, "youngs_modulus"),
     (1.0, math.inf, "poisson_ratio")],
)
def test_bad_parameters_are_rejected(E_, nu, word):
    with pytest.raises(ValueError, match=word):
        Linear(E_, nu)


def test_unknown_model_lists_known_models():
    with pytest.raises(ValueError, match="known models: \"linear\", \"stvk\""):
        make_material("mooney", E, NU)


@pytest.mark.parametrize(
    ("model", "degree", "expected"),
    [("linear", 1, 1), ("neo-hookean", 1, 1), ("linear", 2, 2), ("stvk", 2, 4),
     ("neo-hookean", 2, 4), ("stable-neo-hookean", 2, 4), ("mooney-rivlin", 2, 4)],
)
def test_documented_quadrature_degrees(model, degree, expected):
    assert default_quadrature_degree(make(model), degree) == expected


def test_mooney_rivlin_small_strain_limit_converges_at_first_order_to_linear_elasticity():
    """|psi_MR - psi_lin| / psi_lin falls like the strain (cubic terms over quadratic ones)."""
    G = np.array([[1.0, 0.4, -0.2], [0.4, -0.5, 0.3], [-0.2, 0.3, 0.8]])
    errors = []
    for size in (1e-3, 1e-4):
        F0 = np.eye(3) + size * G
        lin = energy_of_homogeneous("linear", F0)
        errors.append(abs(energy_of_homogeneous("mooney-rivlin", F0) - lin) / lin)
    assert errors[1] < 2e-4, f"at strain 1e-4 the relative difference is {errors[1]:.2e}"
    rate = math.log10(errors[0] / errors[1])
    assert 0.8 < rate < 1.2, f"observed order {rate:.2f}, expected 1"
    assert make("mooney-rivlin").small_strain() == pytest.approx((MU, LMBDA))


def test_mooney_rivlin_is_undefined_when_inverted_and_checks_its_parameters():
    assert not math.isfinite(energy_of_homogeneous("mooney-rivlin", np.diag([-0.8, 1.0, 1.0])))
    with pytest.raises(TypeError, match="bulk_modulus"):
        make_material("mooney-rivlin", c10=1.0, c01=1.0)
