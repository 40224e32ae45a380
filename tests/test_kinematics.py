"""Kinematics: F, C, E, J of homogeneous deformations, rotations and ramps."""

from __future__ import annotations

import math

from mpi4py import MPI

import dolfinx.fem
import dolfinx.mesh
import numpy as np
import pytest
import ufl

from solver import _compat
from solver.physics import kinematics, motion


def average(expr, mesh):
    """The mean of a scalar UFL expression over the unit cube."""
    form = dolfinx.fem.form(expr * ufl.dx(domain=mesh, metadata={"quadrature_degree": 1}))
    return mesh.comm.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


@pytest.fixture(scope="module")
def homogeneous():
    """U = G X on the unit cube, G a fixed matrix: F = I + G everywhere."""
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 1, 1, 1)
    G = np.array([[0.1, 0.2, 0.0], [0.0, -0.1, 0.3], [0.05, 0.0, 0.2]])
    u = dolfinx.fem.Function(_compat.vector_function_space(mesh, "Lagrange", 1))
    u.interpolate(lambda x: G @ x)
    return mesh, u, np.eye(3) + G


def test_deformation_gradient_strain_and_volume_ratio(homogeneous):
    mesh, u, F0 = homogeneous
    F = kinematics.deformation_gradient(u)
    for i in range(3):
        for j in range(3):
            assert average(F[i, j], mesh) == pytest.approx(F0[i, j], abs=1e-14)
    C0 = F0.T @ F0
    E = kinematics.green_lagrange(F)
    assert average(E[0, 1], mesh) == pytest.approx(0.5 * C0[0, 1], abs=1e-14)
    assert average(kinematics.volume_ratio(F), mesh) == pytest.approx(np.linalg.det(F0))
    assert average(kinematics.first_invariant(F), mesh) == pytest.approx(np.trace(C0))
    eps = kinematics.small_strain(F)
    assert average(eps[0, 2], mesh) == pytest.approx(0.5 * (F0[0, 2] + F0[2, 0]), abs=1e-14)


def test_a_rotation_has_no_green_lagrange_strain():
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 1, 1, 1)
    R = motion.rotation_matrix([1.0, 2.0, 0.5], 0.8)
    E = kinematics.green_lagrange(ufl.as_matrix(R.tolist()))
    assert math.sqrt(average(ufl.inner(E, E), mesh)) < 1e-14
    eps = kinematics.small_strain(ufl.as_matrix(R.tolist()))
    assert math.sqrt(average(ufl.inner(eps, eps), mesh)) > 0.1, "but a linearised strain"


def test_rotation_matrix():
    R = motion.rotation_matrix([0.0, 0.0, 2.0], math.pi / 2)
    assert R @ [1.0, 0.0, 0.0] == pytest.approx([0.0, 1.0, 0.0], abs=1e-15), "x to y about z"
    axis = np.array([1.0, -2.0, 3.0])
    Q = motion.rotation_matrix(axis, 1.3)
    assert Q @ Q.T == pytest.approx(np.eye(3), abs=1e-15) and np.linalg.det(Q) == pytest.approx(1)
    assert Q @ axis == pytest.approx(axis), "the axis stays"


def test_rotation_displacement_and_ramp():
    X = np.array([[1.0, 0.0, 0.0], [2.0, 1.0, 0.5]])
    center = [1.0, 0.0, 0.0]
    full = motion.rotation_displacement(X, [0, 0, 1], center, 2 * math.pi)
    assert np.abs(full).max() < 1e-14, "a full turn comes back"
    half = motion.rotation_displacement(X, [0, 0, 1], center, math.pi)
    assert X[1] + half[1] == pytest.approx([0.0, -1.0, 0.5]), "mirrored through the axis"
    assert half[0] == pytest.approx([0.0, 0.0, 0.0]), "the centre does not move"
    assert [motion.ramp_factor(t, 2.0) for t in (0.0, 1.0, 2.0, 5.0)] == [0.0, 0.5, 1, 1]
    assert motion.ramp_factor(0.0, 0.0) == 1.0, "no ramp: at once"
