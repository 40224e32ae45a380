"""A gmsh model as NumPy arrays and back: nodes, tetrahedra and named facet groups.

:func:`model_arrays` reads the meshed model of a gmsh session (every tetrahedron of a volume
group, every triangle of a facet group); :func:`add_bodies` writes several such meshes, each a
body, into a new model as discrete entities with a volume group per body and its facet groups
prefixed by its name (``ball.boundary``), which dolfinx then distributes like any other model.
No dolfinx: the mass-spring model reads meshes through here too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from solver.errors import MeshError

__all__ = ["RawMesh", "add_bodies", "boundary_faces", "describe_groups", "model_arrays",
           "physical_groups"]

GMSH_TETRAHEDRON, GMSH_TRIANGLE = 4, 2
"""gmsh's element type numbers of the 4-node tetrahedron and the 3-node triangle."""


@dataclass
class RawMesh:
    """The gmsh mesh itself, serial, as arrays (for the mass-spring model).

    Attributes:
        points: vertex coordinates, shape ``(n, 3)``.
        tets: vertex indices of the tetrahedra, shape ``(m, 4)``.
        facets: triangles (vertex indices, shape ``(k, 3)``) of every facet group by name.
        groups: ``name -> (dim, tag)`` as in :class:`solver.mesh.distribute.MeshData`.
    """

    points: np.ndarray
    tets: np.ndarray
    facets: dict[str, np.ndarray]
    groups: dict[str, tuple[int, int]]

    def facet_vertices(self, name: str) -> np.ndarray:
        """Return the vertices of the facet group ``name``.

        Raises:
            MeshError: if there is no facet group of that name (the message lists the groups).
        """
        if name not in self.facets:
            raise MeshError(f"the mesh has no facet group {name!r}; "
                            f"{describe_groups(self.groups)}")
        return np.unique(self.facets[name])


def describe_groups(groups: dict[str, tuple[int, int]]) -> str:
    """Return a one-line list of the groups, e.g. ``groups: body (volume), xmin (facets)``."""
    kinds = {3: "volume", 2: "facets", 1: "edges", 0: "points"}
    if not groups:
        return "it has no physical groups"
    items = ", ".join(f"{n} ({kinds.get(d, d)})" for n, (d, _) in sorted(groups.items()))
    return f"its groups are: {items}"


def physical_groups(gmsh: Any) -> dict[str, tuple[int, int]]:
    """``name -> (dim, tag)`` of the model's physical groups (unnamed ones as ``dim:tag``)."""
    groups = {}
    for dim, tag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(dim, tag) or f"{dim}:{tag}"
        groups[name] = (int(dim), int(tag))
    return groups


def _elements(gmsh: Any, dim: int, tag: int, index: np.ndarray, width: int) -> np.ndarray:
    """The elements of the physical group ``(dim, tag)`` as rows of vertex indices."""
    rows = [np.empty((0, width), dtype=np.int64)]
    for entity in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
        _, _, nodes = gmsh.model.mesh.getElements(dim, entity)
        if len(nodes):
            rows.append(index[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, width))
    return np.concatenate(rows)


def model_arrays(gmsh: Any) -> RawMesh:
    """The meshed model of the session: its tetrahedra (each once) and facet groups."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    points = np.asarray(coords, dtype=float).reshape(-1, 3)
    groups = physical_groups(gmsh)
    tets = np.concatenate([_elements(gmsh, 3, tag, index, 4)
                           for dim, tag in groups.values() if dim == 3])
    _, first = np.unique(np.sort(tets, axis=1), axis=0, return_index=True)
    tets = tets[np.sort(first)]
    facets = {name: _elements(gmsh, 2, tag, index, 3)
              for name, (dim, tag) in groups.items() if dim == 2}
    used = np.unique(tets)
    if len(used) == len(points):
        return RawMesh(points, tets, facets, groups)
    new = np.full(len(points), -1, dtype=np.int64)  # gmsh keeps points of lower dimension
    new[used] = np.arange(len(used))
    return RawMesh(points[used], new[tets], {k: new[v] for k, v in facets.items()}, groups)


def boundary_faces(tets: np.ndarray) -> np.ndarray:
    """The triangles of the tetrahedra's boundary (the faces of exactly one tetrahedron)."""
    faces = tets[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]].reshape(-1, 3)
    _, first, counts = np.unique(np.sort(faces, axis=1), axis=0, return_index=True,
                                 return_counts=True)
    return faces[first[counts == 1]]


def add_bodies(gmsh: Any, bodies: Sequence[tuple[str, RawMesh]]) -> None:
    """A new model of the ``(name, mesh)`` bodies: a volume group ``name`` each, facets prefixed.

    Each body's tetrahedra are one discrete volume, each of its facet groups ``g`` one
    discrete surface in the group ``name.g``; node and element numbers run on across bodies.
    """
    gmsh.model.add("bodies")
    nodes, elements = 0, 0
    for k, (name, raw) in enumerate(bodies, start=1):
        gmsh.model.addDiscreteEntity(3, k)
        gmsh.model.mesh.addNodes(3, k, np.arange(1, len(raw.points) + 1) + nodes,
                                 raw.points.ravel())
        elements = _add_elements(gmsh, k, GMSH_TETRAHEDRON, raw.tets + 1 + nodes, elements)
        gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, [k]), name)
        for group, tris in raw.facets.items():
            surface = gmsh.model.addDiscreteEntity(2)
            elements = _add_elements(gmsh, surface, GMSH_TRIANGLE, tris + 1 + nodes, elements)
            gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [surface]),
                                       f"{name}.{group}")
        nodes += len(raw.points)


def _add_elements(gmsh: Any, entity: int, kind: int, rows: np.ndarray, first: int) -> int:
    """Add the elements ``rows`` (node tags) to ``entity``; return the last element tag."""
    tags = np.arange(first + 1, first + len(rows) + 1)
    gmsh.model.mesh.addElementsByType(entity, kind, tags, rows.ravel())
    return first + len(rows)
