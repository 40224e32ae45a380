"""The studies' shared tools (studies/study_tools.py): tables, fits, fronts, scenes."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from study_tools import beam, markdown_table, nodal_values, power_law_exponent, write_csv


def test_csv_and_markdown(tmp_path):
    rows = [{"case": "a", "value": 0.123456, "n": 3}, {"case": "b", "value": 2.0, "n": 4}]
    path = write_csv(rows, tmp_path / "sub" / "t.csv")
    with open(path) as f:
        back = list(csv.DictReader(f))
    assert [r["case"] for r in back] == ["a", "b"] and float(back[0]["value"]) == 0.123456
    table = markdown_table(rows).splitlines()
    assert table[0] == "| case | value | n |" and table[1] == "|---|---|---|"
    assert table[2] == "| a | 0.123 | 3 |"
    custom = markdown_table(rows, [("value", "v (%)", lambda v: f"{100 * v:.1f}%")])
    assert custom.splitlines()[3] == "| 200.0% |"


def test_nodal_values_are_ordered_by_coordinates_on_every_rank():
    from mpi4py import MPI

    import dolfinx.fem
    from conftest import make_scene

    from solver import _compat
    from solver.mesh import distribute as meshes

    mesh = meshes.from_spec(make_scene().mesh).mesh
    V = _compat.vector_function_space(mesh, "Lagrange", 1)
    u = dolfinx.fem.Function(V)
    u.interpolate(lambda x: np.stack([x[0], 10 * x[1], 100 * x[2]]))
    values = nodal_values(u)
    n_global = V.dofmap.index_map.size_global
    assert values.shape == (n_global, 3)
    # the values are the coordinates (scaled), so their order is the lexicographic one
    coords = values / np.array([1.0, 10.0, 100.0])
    assert np.all(np.diff(coords[:, 0]) >= -1e-12), "sorted by x first"
    keys = np.round(coords, 10)
    assert len({tuple(k) for k in keys}) == n_global, "every node once"
    gathered = MPI.COMM_WORLD.allgather(values)
    assert all(np.array_equal(g, values) for g in gathered), "the same on every rank"


def test_observed_orders_and_pareto_front():
    from study_tools import observed_orders, pareto_front

    h = [0.4, 0.2, 0.1]
    assert np.allclose(observed_orders(h, [3 * x**2 for x in h]), [2.0, 2.0])
    assert np.allclose(observed_orders(h, [x for x in h]), [1.0, 1.0])
    rows = [{"c": 1.0, "e": 0.5}, {"c": 2.0, "e": 0.1}, {"c": 3.0, "e": 0.2},
            {"c": 1.0, "e": 0.6}, {"c": 5.0, "e": 0.01}]
    assert pareto_front(rows, "c", "e") == [0, 1, 4]


def test_power_law_exponent_of_a_known_law():
    n = [1e3, 1e4, 1e5, 1e6]
    assert power_law_exponent([(x, 2e-4 * x**1.15) for x in n]) == pytest.approx(1.15)
    assert power_law_exponent([(x, 3.0 / x) for x in n], min_size=1e4) == pytest.approx(-1.0)
    assert np.isnan(power_law_exponent([(1e3, 1.0)])), "one point fits nothing"


def test_the_studies_start_from_the_demo_scene():
    from conftest import SCENES

    from solver.scene import load_scene

    assert beam() == load_scene(SCENES / "cantilever.toml"), "the beam is typed once"
    changed = beam({"mesh.resolution": 0.025}, gravity=None)
    assert changed.mesh.resolution == 0.025 and changed.gravity is None
    assert changed.material == beam().material
