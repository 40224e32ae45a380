"""The surface contact's checks of a start state: surfaces that intersect or touch.

:func:`check_start` refuses a start where the mesh's surface meets itself (its bodies overlap,
named) or a meshed obstacle; :func:`surface_problems` gives ``validate`` the same verdicts
without a run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from solver.contact.boundary import Surface
from solver.contact.surface import SurfaceContact, SurfaceIntersects

__all__ = ["check_start", "surface_problems", "volume_names"]


def check_start(term: SurfaceContact, rest: Any, names: dict[int, str] | None = None,
                mesh: Any = None) -> None:
    """Refuse a surface that intersects or touches itself at the state ``rest``.

    ``names``: the volume groups by cell tag, to say which bodies overlap. With the ``mesh``,
    a meshed obstacle whose surface meets the body's nowhere but that lies inside it (a point
    of its first triangle in a cell) is refused too: the body would hang on it.

    Raises:
        SurfaceIntersects: naming what is wrong.
    """
    what = "the mesh's surface intersects itself at the start: its bodies overlap " \
        "(contact.self needs them apart)"
    if term.obstacle is not None:
        what = f"the body intersects obstacle[{term.obstacle[0]}] at the start (its mesh)"
    if _intersecting(term, rest):
        if term.obstacle is None:
            what += _which(term, term.positions(rest), names or {})
        raise SurfaceIntersects(what)
    if term.columns(rest)["min_distance"] <= 0.0:
        raise SurfaceIntersects(what.replace("intersects", "touches").replace(
            "touches itself", "touches itself (gap 0)"))
    if term.obstacle is not None and mesh is not None and _inside(mesh, term):
        raise SurfaceIntersects(f"obstacle[{term.obstacle[0]}] lies inside the body at the "
                                "start (its mesh): place it outside")


def _intersecting(term: SurfaceContact, x: Any) -> bool:
    """Whether the surfaces of ``term``'s collision mesh intersect at the state ``x``."""
    hit = bool(term.ipc.has_intersections(term.mesh, term.positions(x)))
    return bool(term.s.comm.bcast(hit, root=0))


def _inside(mesh: Any, term: SurfaceContact) -> bool:
    """Whether the centroid of the obstacle's first triangle lies in a cell of ``mesh``."""
    from mpi4py import MPI

    from solver import _compat

    _, ob = term.obstacle  # type: ignore[misc]
    points, triangles = ob.surface()
    point = ob.positions(points[triangles[0]], 0.0).mean(axis=0).reshape(1, 3)
    cells = _compat.colliding_cells(mesh, _compat.bounding_box_tree(mesh), point)
    return bool(mesh.comm.allreduce(cells[0] >= 0, op=MPI.LOR))


def surface_problems(mesh_data: Any, self_contact: bool,
                     obstacles: Sequence[tuple[int, Any]]) -> list[str]:
    """The problems of a mesh's surface at the start, for ``validate``.

    The surface meeting itself (``contact.self``) or a mesh obstacle ``(index, obstacle)``.
    """
    import dolfinx.fem

    from solver import _compat

    V = _compat.vector_function_space(mesh_data.mesh, "Lagrange", 1)
    surface = Surface(V, np.zeros(0, dtype=np.int32), mesh_data.cell_tags)
    names = volume_names(mesh_data)
    u = dolfinx.fem.Function(V)  # alive while its Vec is read (0.9: the Vec views it)
    rest = _compat.petsc_vec(u).copy()
    tiny = 1e-9 * float(np.linalg.norm(np.ptp(surface.X, axis=0)))  # touching pairs only
    terms = [SurfaceContact(surface, tiny, 1.0)] if self_contact else []
    problems = []
    for k, ob in obstacles:
        try:
            terms.append(SurfaceContact(surface, tiny, 1.0, (k, ob)))
        except ValueError as err:
            problems.append(f"obstacle[{k}].file: {err}")
    for term in terms:
        try:
            check_start(term, rest, names, mesh_data.mesh)
        except SurfaceIntersects as err:
            problems.append(str(err))
    return problems


def _which(term: SurfaceContact, V: np.ndarray, names: dict[int, str]) -> str:
    """``": a and b"``: the bodies (volume groups) whose surfaces intersect, if they are known."""
    ipc, labels, faces = term.ipc, term.s.face_labels, term.s.faces
    tags = sorted(set(labels.tolist()) - {-1})
    pairs = []
    for i, a in enumerate(tags):
        for b in tags[i:]:
            sub = faces[(labels == a) | (labels == b)]
            used, inverse = np.unique(sub, return_inverse=True)
            F = np.asfortranarray(inverse.reshape(-1, 3).astype(np.int32))
            W = np.asfortranarray(V[used])
            if ipc.has_intersections(ipc.CollisionMesh(W, ipc.edges(F), F), W):
                pairs.append(names.get(a, str(a)) if a == b else
                             f"{names.get(a, str(a))} and {names.get(b, str(b))}")
    return f": {'; '.join(pairs)}" if pairs else ""


def volume_names(mesh_data: Any) -> dict[int, str]:
    """The volume groups of a mesh by their cell tag."""
    dim = mesh_data.mesh.topology.dim
    return {tag: name for name, (d, tag) in mesh_data.groups.items() if d == dim}
