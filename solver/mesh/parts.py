"""Bodies placed from parts: each part meshed on its own, placed, checked apart, merged.

Each ``[[body]]`` with its own mesh (:class:`solver.scene.records.PartSpec`) is built by the
builder of its source (a ``.msh``, a ``.geo`` in the confined child, a closed ``.stl``/``.obj``
surface, the box generator) in a gmsh model of its own, read back as arrays, placed
(:class:`solver.physics.motion.Placement`), and the parts become one model
(:func:`solver.mesh.arrays.add_bodies`): a volume group per body, its facet groups prefixed by
its name. Bodies that overlap at the start (their surfaces cross, or one lies inside another)
are refused, naming both.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from solver.errors import MeshError
from solver.mesh.arrays import RawMesh, add_bodies, boundary_faces, model_arrays

__all__ = ["overlapping", "parts_builder"]

Builder = Callable[[Any], tuple[Callable[[Any], None], str]]
"""``spec -> (build(gmsh), source)``: how one part's mesh is made (its source's builder)."""

_DEFAULT_SIZES = (("Mesh.CharacteristicLengthMin", 0.0), ("Mesh.CharacteristicLengthMax", 1e22))


def _part(gmsh: Any, part: Any, make: Builder, check: Callable[[Any, str], str | None],
          where: str) -> RawMesh:
    """Mesh one part in a model of its own and return it placed (the model removed)."""
    build, source = make(part.mesh)
    gmsh.model.add(part.name)
    for option, value in _DEFAULT_SIZES:  # a previous part's sizes must not carry over
        gmsh.option.setNumber(option, value)
    build(gmsh)
    error = check(gmsh, source)
    if error is not None:
        raise MeshError(f"{where}: {error}")
    raw = model_arrays(gmsh)
    gmsh.model.remove()
    raw.points = part.placement.apply(raw.points)
    return raw


def parts_builder(parts: Sequence[Any], make: Builder, check: Callable[[Any, str], str | None],
                  max_cells: int) -> tuple[Callable[[Any], None], str]:
    """The builder of the merged mesh of ``parts``.

    Args:
        parts: the bodies' :class:`solver.scene.records.PartSpec`.
        make: the builder of one source (:func:`solver.mesh.gmsh_sources.builder`).
        check: the check of a meshed model (:func:`solver.mesh.gmsh_sources.check_model`).
        max_cells: the limit on the cells of all parts together.
    """

    def build(gmsh: Any) -> None:
        placed = [(p.name, _part(gmsh, p, make, check, f"body[{i}] ({p.name})"))
                  for i, p in enumerate(parts)]
        cells = sum(len(raw.tets) for _, raw in placed)
        if cells > max_cells:
            raise MeshError(f"the bodies have {cells} cells together, more than the limit of "
                            f"{max_cells}; use larger resolutions or raise --max-cells")
        pair = overlapping(placed)
        if pair is not None:
            raise MeshError(f"the bodies {pair[0]!r} and {pair[1]!r} overlap at the start "
                            f"({pair[2]}); place them apart")
        add_bodies(gmsh, placed)

    return build, "[[body]] parts"


def _inside(point: np.ndarray, raw: RawMesh) -> bool:
    """Whether ``point`` lies in a tetrahedron of ``raw`` (barycentric coordinates >= 0).

    The points tested are centroids of the other body's cells: strictly inside it, so inside
    this one only where the bodies overlap.
    """
    x = raw.points[raw.tets]
    T = np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1))
    ok = np.abs(np.linalg.det(T)) > 0
    lam = np.linalg.solve(T[ok], (point - x[ok, 0])[:, :, None])[:, :, 0]
    return bool(np.any(np.all(lam >= 0, axis=1) & (lam.sum(axis=1) <= 1)))


def _crossing(a: RawMesh, b: RawMesh) -> bool:
    """Whether the boundary surfaces of ``a`` and ``b`` intersect (the IPC Toolkit's test)."""
    import ipctk

    fa, fb = boundary_faces(a.tets), boundary_faces(b.tets)
    used_a, used_b = np.unique(fa), np.unique(fb)
    points = np.concatenate([a.points[used_a], b.points[used_b]])
    ia = np.full(len(a.points), -1)
    ia[used_a] = np.arange(len(used_a))
    ib = np.full(len(b.points), -1)
    ib[used_b] = np.arange(len(used_b)) + len(used_a)
    faces = np.asfortranarray(np.concatenate([ia[fa], ib[fb]]).astype(np.int32))
    mesh = ipctk.CollisionMesh(np.asfortranarray(points), ipctk.edges(faces), faces)
    return bool(ipctk.has_intersections(mesh, np.asfortranarray(points)))


def overlapping(bodies: Sequence[tuple[str, RawMesh]]) -> tuple[str, str, str] | None:
    """The first pair of bodies that overlap, with how, or ``None``.

    Pairs whose bounding boxes are apart are skipped; the others overlap if their surfaces
    intersect or a vertex of one lies inside the other.
    """
    boxes = [(raw.points.min(axis=0), raw.points.max(axis=0)) for _, raw in bodies]
    for i, (name_a, a) in enumerate(bodies):
        for j in range(i + 1, len(bodies)):
            name_b, b = bodies[j]
            if np.any(boxes[i][1] < boxes[j][0]) or np.any(boxes[j][1] < boxes[i][0]):
                continue
            if _crossing(a, b):
                return name_a, name_b, "their surfaces intersect"
            if _inside(a.points[a.tets[0]].mean(axis=0), b) or _inside(
                    b.points[b.tets[0]].mean(axis=0), a):
                return name_a, name_b, "one lies inside the other"
    return None
