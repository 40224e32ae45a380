"""Rayleigh damping as a dissipation potential, against the modal damping ratio.

The first bending mode of a clamped bar decays with ``zeta = alpha / (2 omega) + beta omega /
2`` (BDF2, small dt).
"""

from __future__ import annotations

import math

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
import scipy.linalg
from conftest import ROOT

from solver import fem
from solver.physics.integrators import BDF2
from solver.physics.terms import Step
from solver.scene import parse_scene
from solver.timeloop import Stepper


def bar(damping):
    data = {
        "mesh": {"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.05},
        "material": {"model": "linear", "youngs_modulus": 1e6, "poisson_ratio": 0.3,
                     "density": 1000.0},
        "time": {"integrator": "bdf2", "dt": 1e-3, "steps": 1},
        "dirichlet": [{"group": "xmin"}],
        "output": {"xdmf": False},
    }
    if damping is not None:
        data["damping"] = damping
    return parse_scene(data, ROOT)


def _dense(mat):
    dense = mat.convert("dense", PETSc.Mat())  # into a new matrix: not in place
    values = dense.getDenseArray().copy()  # a view of ``dense``'s memory: copied while it lives
    dense.destroy()
    return values


def first_mode(model):
    """``(omega, phi)`` of the lowest mode of ``K phi = omega^2 M phi`` on the free dofs."""
    problem = model.problem
    problem.begin_step(Step(0.0, 0.0))
    x = model.new_vector()
    problem.jacobian(None, x, problem.J, problem.J)  # K (linear: the same at every x)
    K, M = _dense(problem.J), _dense(problem.mass.M)
    free = np.setdiff1d(np.arange(K.shape[0]), model.constrained_dofs)
    w2, vecs = scipy.linalg.eigh(K[np.ix_(free, free)], M[np.ix_(free, free)],
                                 subset_by_index=[0, 0])
    phi = np.zeros(K.shape[0])
    phi[free] = vecs[:, 0]
    return math.sqrt(w2[0]), phi, M


def measured_ratio(damping, periods=3.0, per_period=200):
    model = fem.build(bar(damping), MPI.COMM_SELF, implicit=True, petsc_options={})
    omega, phi, M = first_mode(model)
    period = 2 * math.pi / omega
    h = period / per_period
    stepper = Stepper(model, BDF2(), t_end=periods * period)
    stepper.state.v.setArray(phi)  # start in the mode, at its rest position
    q = []
    for _ in range(int(periods * per_period)):
        assert stepper.attempt(h).failure is None
        stepper.accept(h)
        q.append(phi @ M @ stepper.state.u.getArray(readonly=True))
    q = np.array(q)
    peaks = [i for i in range(1, len(q) - 1) if q[i - 1] < q[i] >= q[i + 1]]
    cycles = len(peaks) - 1
    delta = math.log(q[peaks[0]] / q[peaks[-1]]) / cycles
    return omega, delta / math.sqrt(4 * math.pi**2 + delta**2)


@pytest.mark.serial
@pytest.mark.parametrize(("alpha", "beta"), [(3.0, 0.0), (0.0, 2e-3), (1.5, 1e-3)])
def test_a_mode_decays_with_the_rayleigh_damping_ratio(alpha, beta):
    omega, zeta = measured_ratio({"mass": alpha, "stiffness": beta})
    assert zeta == pytest.approx(alpha / (2 * omega) + beta * omega / 2, rel=0.03)


@pytest.mark.serial
def test_without_damping_bdf2_barely_dissipates_the_mode():
    _, zeta = measured_ratio(None)
    assert abs(zeta) < 1e-3
