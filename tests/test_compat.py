"""The version shims of solver/_compat.py, exercised on whichever dolfinx is installed."""

from __future__ import annotations

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import numpy as np

from solver import _compat
from solver.mesh import distribute as meshes


def test_version_tuple_matches_dolfinx():
    assert ".".join(map(str, _compat.DOLFINX_VERSION)) == dolfinx.__version__.split(".dev")[0]
    assert _compat.DOLFINX_VERSION >= (0, 5, 0)


def test_vector_function_space_and_its_petsc_vector():
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2)
    for degree in (1, 2):
        V = _compat.vector_function_space(mesh, "Lagrange", degree)
        assert V.dofmap.index_map_bs == 3
        u = dolfinx.fem.Function(V)
        vec = _compat.petsc_vec(u)
        vec.set(2.5)
        assert np.all(u.x.array[: vec.getLocalSize()] == 2.5), "the Vec wraps u's array"
    n_vertices = mesh.topology.index_map(0).size_global
    V1 = _compat.vector_function_space(mesh, "Lagrange", 1)
    assert V1.dofmap.index_map.size_global == n_vertices


def test_point_location():
    mesh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 3, 3, 3)
    tree = _compat.bounding_box_tree(mesh)
    points = np.array([[0.5, 0.5, 0.5], [2.0, 0.0, 0.0]])
    cells = _compat.colliding_cells(mesh, tree, points)
    found = MPI.COMM_WORLD.allreduce(int(cells[0] >= 0), op=MPI.SUM)
    assert found >= 1, "the centre is in some rank's cells"
    assert cells[1] == -1, "a point outside the mesh is in no cell"


def test_model_to_mesh_gives_tags():
    md = meshes.box((1.0, 1.0, 1.0), 0.5)
    assert md.cell_tags is not None and md.facet_tags is not None
    total = MPI.COMM_WORLD.allreduce(len(md.facets("zmax")), op=MPI.SUM)
    assert total >= 2, "the zmax face has facets"
