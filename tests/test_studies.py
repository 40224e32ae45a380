"""Study tables: CSV round trip and Markdown layout."""

from __future__ import annotations

import csv

import numpy as np

from solver.studies import markdown_table, nodal_values, write_csv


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

    from solver import _compat, meshes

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
    from solver.studies import observed_orders, pareto_front

    h = [0.4, 0.2, 0.1]
    assert np.allclose(observed_orders(h, [3 * x**2 for x in h]), [2.0, 2.0])
    assert np.allclose(observed_orders(h, [x for x in h]), [1.0, 1.0])
    rows = [{"c": 1.0, "e": 0.5}, {"c": 2.0, "e": 0.1}, {"c": 3.0, "e": 0.2},
            {"c": 1.0, "e": 0.6}, {"c": 5.0, "e": 0.01}]
    assert pareto_front(rows, "c", "e") == [0, 1, 4]
