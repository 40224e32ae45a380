"""The cell fields of ``[output] fields``: Cauchy stress, von Mises stress and ``J``.

A bar stretched uniaxially by ``eps`` (symmetry planes at ``xmin``, ``ymin``, ``zmin``, the end
``xmax`` moved by ``eps L``) is homogeneous: ``sigma_xx = E eps`` and every other component
zero, ``sigma_vm = |sigma_xx|``, ``J = 1 + (1 - 2 nu) eps``, to first order in ``eps``; the
reaction on ``xmax`` is ``E eps A``.
"""

from __future__ import annotations

from mpi4py import MPI

import meshio
import numpy as np
import pytest
from conftest import ROOT

from solver.scene import parse_scene
from solver.simulation import run

E, NU, EPS = 1e6, 0.3, 1e-4


def stretched(model, degree, fields):
    return parse_scene({
        "mesh": {"generator": "box", "size": [1.0, 0.2, 0.2], "resolution": 0.1},
        "material": {"model": model, "youngs_modulus": E, "poisson_ratio": NU,
                     "density": 1000.0},
        "discretization": {"degree": degree},
        "time": {"integrator": "quasi-static", "dt": 1.0, "steps": 1},
        "dirichlet": [{"group": "xmin", "components": ["x"]},
                      {"group": "ymin", "components": ["y"]},
                      {"group": "zmin", "components": ["z"]},
                      {"group": "xmax", "displacement": [EPS, 0.0, 0.0], "components": ["x"]}],
        "output": {"fields": fields}}, ROOT)


def last_fields(xdmf):
    with meshio.xdmf.TimeSeriesReader(str(xdmf)) as reader:
        _, cells = reader.read_points_cells()
        _, points, cell_data = reader.read_data(reader.num_steps - 1)
    return points, {k: np.asarray(v[0]) for k, v in cell_data.items()}, len(cells[0].data)


@pytest.mark.parametrize(("model", "degree"), [("linear", 1), ("neo-hookean", 2)])
def test_stress_and_volume_ratio_of_a_uniaxial_stretch(shared_tmp, model, degree):
    fields = ["displacement", "cauchy_stress", "von_mises", "J"]
    result = run(stretched(model, degree, fields), shared_tmp)
    assert result.rows[-1]["reaction_xmax_x"] == pytest.approx(E * EPS * 0.04, rel=2e-4)
    if MPI.COMM_WORLD.rank != 0:
        return
    points, cells, n_cells = last_fields(shared_tmp / "displacement.xdmf")
    assert list(points) == ["displacement"], "velocity was not asked for"
    sigma = cells["cauchy_stress"].reshape(-1, 3, 3)
    assert len(sigma) == n_cells == result.summary["cells"]
    scale = E * EPS
    assert np.allclose(sigma[:, 0, 0], scale, rtol=2e-4)
    others = sigma.reshape(-1, 9)[:, 1:]
    assert np.abs(others).max() < 1e-6 * scale
    assert np.allclose(cells["von_mises"].ravel(), scale, rtol=2e-4)
    assert np.allclose(cells["J"].ravel(), 1 + (1 - 2 * NU) * EPS, rtol=0, atol=1e-8)


SIDE_BY_SIDE = """SetFactory("OpenCASCADE");
Box(1) = {0, 0, 0, 1, 0.1, 0.2};
Box(2) = {0, 0.1, 0, 1, 0.1, 0.2};
BooleanFragments{ Volume{1}; Delete; }{ Volume{2}; Delete; }
e = 1e-6;
Physical Surface("xmin") = Surface In BoundingBox {-e, -e, -e, e, 0.2 + e, 0.2 + e};
Physical Surface("xmax") = Surface In BoundingBox {1 - e, -e, -e, 1 + e, 0.2 + e, 0.2 + e};
Physical Surface("ymin") = Surface In BoundingBox {-e, -e, -e, 1 + e, e, 0.2 + e};
Physical Surface("zmin") = Surface In BoundingBox {-e, -e, -e, 1 + e, 0.2 + e, e};
Physical Volume("soft") = Volume In BoundingBox {-e, -e, -e, 1 + e, 0.1 + e, 0.2 + e};
Physical Volume("stiff") = Volume In BoundingBox {-e, 0.1 - e, -e, 1 + e, 0.2 + e, 0.2 + e};
"""


def test_each_body_stresses_by_its_own_material(shared_tmp):
    """Two bars side by side, ``nu = 0``, stretched 1%: ``sigma_xx = E_i eps`` in each body.

    ``[material]`` (1 MPa) is the soft bar's, a ``[[body]]`` (3 MPa) the stiff one's; linear
    elasticity makes it exact, and the reaction is ``(E_1 + E_2) eps A_i``.
    """
    eps, soft, stiff = 1e-2, 1e6, 3e6
    geo = shared_tmp / "bars.geo"
    if MPI.COMM_WORLD.rank == 0:
        geo.write_text(SIDE_BY_SIDE)
    MPI.COMM_WORLD.barrier()
    scene = parse_scene({
        "mesh": {"file": str(geo), "resolution": 0.1},
        "material": {"model": "linear", "youngs_modulus": soft, "poisson_ratio": 0.0,
                     "density": 1000.0},
        "body": [{"group": "stiff", "youngs_modulus": stiff}],
        "time": {"integrator": "quasi-static", "dt": 1.0, "steps": 1},
        "dirichlet": [{"group": "xmin", "components": ["x"]},
                      {"group": "ymin", "components": ["y"]},
                      {"group": "zmin", "components": ["z"]},
                      {"group": "xmax", "displacement": [eps, 0.0, 0.0], "components": ["x"]}],
        "output": {"fields": ["displacement", "cauchy_stress", "von_mises"]}}, ROOT)
    result = run(scene, shared_tmp / "out")
    assert result.rows[-1]["reaction_xmax_x"] == pytest.approx((soft + stiff) * eps * 0.02,
                                                               rel=1e-9)
    if MPI.COMM_WORLD.rank != 0:
        return
    with meshio.xdmf.TimeSeriesReader(str(shared_tmp / "out" / "displacement.xdmf")) as reader:
        points, cells = reader.read_points_cells()
        _, _, cell_data = reader.read_data(reader.num_steps - 1)
    centre_y = points[cells[0].data].mean(axis=1)[:, 1]
    expected = np.where(centre_y > 0.1, stiff, soft) * eps
    sigma = np.asarray(cell_data["cauchy_stress"][0]).reshape(-1, 3, 3)
    assert np.allclose(sigma[:, 0, 0], expected, rtol=1e-8), (sigma[:, 0, 0].min(),
                                                              sigma[:, 0, 0].max())
    assert np.allclose(np.asarray(cell_data["von_mises"][0]).ravel(), expected, rtol=1e-8)


def test_a_mooney_rivlin_body_stresses_by_its_own_parameters(shared_tmp):
    """A ``[[body]]`` of another model with that model's own parameters (``c10, c01, K``).

    Its small-strain limit is ``mu = 2 (c10 + c01)``, ``E = 9 K mu / (3 K + mu)``: the
    uniaxial stretch gives ``sigma_xx = E eps`` to ``O(eps)``, not ``[material]``'s 1 MPa.
    """
    c10, c01, bulk = 1e5, 5e4, 1e6
    mu = 2 * (c10 + c01)
    expected = 9 * bulk * mu / (3 * bulk + mu) * EPS
    data = stretched("linear", 1, ["displacement", "cauchy_stress", "von_mises"]).to_dict()
    data["body"] = [{"group": "body", "model": "mooney-rivlin", "c10": c10, "c01": c01,
                     "bulk_modulus": bulk}]
    result = run(parse_scene(data, ROOT), shared_tmp)
    assert result.rows[-1]["reaction_xmax_x"] == pytest.approx(expected * 0.04, rel=1e-3)
    if MPI.COMM_WORLD.rank != 0:
        return
    _, cells, _ = last_fields(shared_tmp / "displacement.xdmf")
    sigma = cells["cauchy_stress"].reshape(-1, 3, 3)
    assert np.allclose(sigma[:, 0, 0], expected, rtol=1e-3)
    assert np.allclose(cells["von_mises"].ravel(), expected, rtol=1e-3)
