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
