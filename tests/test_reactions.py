"""Reaction forces and moments of the Dirichlet groups (``reaction_<group>_*`` columns).

Checked against the loads of a body at rest, against the discrete momentum balance of a moving
one (``R = (p_{n+1} - p_n) / h - F_ext`` for implicit Euler, every dof summed) and against the
torque of a twisted round shaft, ``T = G J theta / L`` with ``J = pi r^4 / 2``.
"""

from __future__ import annotations

import itertools
import math

import pytest
from conftest import make_scene

from solver.scene import parse_scene
from solver.simulation import run

RHO, G_ACC = 1000.0, 9.81
WEIGHT = RHO * 1.0 * 0.1 * 0.1 * G_ACC  # the 1 x 0.1 x 0.1 m beam
ROD = """SetFactory("OpenCASCADE");
L = 0.2; r = 0.05;
Cylinder(1) = {0, 0, 0, L, 0, 0, r};
e = 1e-6;
Physical Surface("xmin") = Surface In BoundingBox {-e, -r-e, -r-e, e, r+e, r+e};
Physical Surface("xmax") = Surface In BoundingBox {L-e, -r-e, -r-e, L+e, r+e, r+e};
Physical Volume("body") = {1};
"""


def stiff(E=5e9):
    return {"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": 0.35, "density": RHO}


@pytest.mark.parametrize("degree", [1, 2])
def test_reaction_carries_weight_and_traction_of_a_body_at_rest(shared_tmp, degree):
    traction = 1000.0  # Pa downwards on the 0.1 x 0.1 m free end: 10 N
    scene = make_scene(material=stiff(), discretization={"degree": degree},
                       time={"integrator": "quasi-static", "dt": 0.5, "steps": 2},
                       traction=[{"group": "xmax", "value": [0.0, 0.0, -traction]}])
    row = run(scene, shared_tmp).rows[-1]
    tip = traction * 0.01
    assert row["reaction_xmin_z"] == pytest.approx(WEIGHT + tip, rel=1e-9)
    assert abs(row["reaction_xmin_x"]) < 1e-7 * WEIGHT
    assert abs(row["reaction_xmin_y"]) < 1e-7 * WEIGHT
    # about the clamp's centroid (0, 0.05, 0.05): the weight acts at x = 0.5, the tip load at 1
    assert row["reaction_moment_xmin_y"] == pytest.approx(-(0.5 * WEIGHT + tip), rel=1e-5)
    assert abs(row["reaction_moment_xmin_x"]) < 1e-5 * WEIGHT
    assert abs(row["reaction_moment_xmin_z"]) < 1e-5 * WEIGHT


@pytest.mark.parametrize("method", ["fem", "mass-spring"])
def test_reaction_is_the_momentum_balance_of_a_moving_body(shared_tmp, comm, method):
    if method == "mass-spring" and comm.size > 1:
        pytest.skip("the mass-spring model is serial")
    scene = make_scene(discretization={"method": method})
    rows = run(scene, shared_tmp).rows
    assert len(rows) == 6
    for before, after in itertools.pairwise(rows):
        balance = (after["momentum_z"] - before["momentum_z"]) / after["dt"] + WEIGHT
        assert after["reaction_xmin_z"] == pytest.approx(balance, rel=1e-8)
        assert after["reaction_xmin_z"] > 0.1 * WEIGHT  # the clamp holds the falling beam


def test_torque_of_a_twisted_round_shaft(shared_tmp):
    E, nu, theta, L, r = 1e6, 0.3, 0.01, 0.2, 0.05
    geo = shared_tmp / "rod.geo"
    if not geo.exists():
        geo.write_text(ROD)
    scene = parse_scene({
        "mesh": {"file": "rod.geo", "resolution": 0.01},
        "material": {"model": "linear", "youngs_modulus": E, "poisson_ratio": nu,
                     "density": RHO},
        "discretization": {"degree": 2},
        "time": {"integrator": "quasi-static", "dt": 1.0, "steps": 1},
        "dirichlet": [{"group": "xmin"}, {"group": "xmax", "rotation": {
            "axis": [1, 0, 0], "center": [L, 0, 0], "rate": theta}}],
        "output": {"xdmf": False}}, shared_tmp)
    row = run(scene, shared_tmp / "out").rows[-1]
    torque = E / (2 * (1 + nu)) * math.pi * r**4 / 2 * theta / L
    # the faceted section's polar moment is below pi r^4 / 2 (0.99 of it at h = r / 5)
    assert row["reaction_moment_xmax_x"] == pytest.approx(torque, rel=0.02)
    assert row["reaction_moment_xmin_x"] == pytest.approx(-row["reaction_moment_xmax_x"],
                                                          rel=1e-3)
