"""Tetrahedral meshes in dolfinx: a gmsh model distributed, with its named physical groups.

gmsh runs on rank 0 only (the builders of :mod:`solver.mesh.gmsh_sources`); the mesh is distributed
by dolfinx and the physical-group names are broadcast, so every rank sees the same
:class:`MeshData` and makes the same decisions (an invalid mesh raises :class:`MeshError` on
every rank, never on one rank only).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver import _compat, interrupt
from solver.errors import MeshError
from solver.mesh.gmsh_sources import (
    BOX_FACES,
    MAX_CELLS,
    RawMesh,
    builder,
    check_model,
    check_source,
    describe_groups,
    gmsh_session,
    node_grid,
    physical_groups,
    raw_from_spec,
)
from solver.parallel import on_rank0
from solver.trust.policy import CHECKED, Trust

__all__ = ["BOX_FACES", "MAX_CELLS", "MeshData", "MeshError", "RawMesh", "body_table", "box",
           "check_mesh", "describe_bodies", "from_spec", "group_sizes", "locate_points",
           "node_grid", "raw_from_spec", "read_msh"]


@dataclass
class MeshData:
    """A distributed mesh with its tags and named physical groups.

    Attributes:
        mesh: the dolfinx mesh.
        cell_tags: cell markers (volume physical groups).
        facet_tags: facet markers (surface physical groups), possibly empty.
        groups: ``name -> (dim, tag)`` of every physical group, the same on every rank.
    """

    mesh: Any
    cell_tags: Any
    facet_tags: Any
    groups: dict[str, tuple[int, int]]

    def facets(self, name: str) -> np.ndarray:
        """Return the local indices of the facets in the facet group ``name``.

        Raises:
            MeshError: if there is no facet group of that name (the message lists the groups).
        """
        dim, tag = self.groups.get(name, (-1, -1))
        if dim != self.mesh.topology.dim - 1:
            raise MeshError(f"the mesh has no facet group {name!r}; {self.describe_groups()}")
        ft = self.facet_tags
        return ft.indices[ft.values == tag].astype(np.int32)

    def describe_groups(self) -> str:
        """Return a one-line list of the groups, e.g. ``groups: body (volume), xmin (facets)``."""
        return describe_groups(self.groups)


def _to_dolfinx(comm: MPI.Comm, build: Any, source: str) -> MeshData:
    """Run ``build(gmsh)`` on rank 0, check the model and distribute it on ``comm``."""
    error: str | interrupt.Interrupted | None = None
    groups: dict[str, tuple[int, int]] | None = None
    if comm.rank == 0:
        with gmsh_session() as gmsh:
            try:
                build(gmsh)
                error = check_model(gmsh, source)
            except interrupt.Interrupted as stop:  # raised on every rank below
                error = stop
            except MeshError as err:  # its own message, one line
                error = str(err)
            except Exception as err:  # gmsh reports parse errors as plain Exceptions
                error = f"{source}: gmsh could not read it ({str(err).splitlines()[0]})"
            if error is None:
                groups = physical_groups(gmsh)
            error = comm.bcast(error, root=0)
            if error is None:
                groups = comm.bcast(groups, root=0)
                mesh, ct, ft = _compat.model_to_mesh(gmsh.model, comm, 0)
    else:
        error = comm.bcast(None, root=0)
        if error is None:
            groups = comm.bcast(None, root=0)
            mesh, ct, ft = _compat.model_to_mesh(None, comm, 0)
    if isinstance(error, interrupt.Interrupted):
        raise error
    if error is not None:
        raise MeshError(error)
    assert groups is not None
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    return MeshData(mesh, ct, ft, groups)


@dataclass(frozen=True)
class _FileSpec:
    file: Path
    resolution: float | None = None


@dataclass(frozen=True)
class _BoxSpec:
    size: tuple[float, float, float]
    resolution: float
    file: None = None


def read_msh(path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD) -> MeshData:
    """Read a gmsh ``.msh`` file of tetrahedra with named physical groups.

    Raises:
        MeshError: for a missing file, non-tetrahedral cells or a file without groups.
    """
    return _to_dolfinx(comm, *builder(_FileSpec(Path(path))))


def box(
    size: tuple[float, float, float],
    resolution: float,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MeshData:
    """Mesh the box ``[0, Lx] x [0, Ly] x [0, Lz]`` with tetrahedra of size about ``resolution``.

    The volume is the group ``body``; the faces are ``xmin, xmax, ymin, ymax, zmin, zmax``.
    """
    return _to_dolfinx(comm, *builder(_BoxSpec(size, resolution)))


def from_spec(spec: Any, comm: MPI.Comm = MPI.COMM_WORLD, trust: Trust = CHECKED,
              max_cells: int = MAX_CELLS) -> MeshData:
    """Return the mesh that a :class:`solver.scene.MeshSpec` describes.

    A ``.geo`` file is meshed by gmsh at the spec's resolution in the confined child, after
    the allow-list (checked on rank 0), as ``trust`` says (:class:`solver.trust.policy.Trust`).

    Raises:
        MeshError: on every rank, for a missing, refused or unusable mesh.
    """
    on_rank0(comm, lambda: check_source(spec, trust))
    return _to_dolfinx(comm, *builder(spec, trust, max_cells))


PROBE_SNAP = 1e-2
"""A probe outside the mesh by at most this fraction of the mesh's bounding-box diagonal moves
onto the mesh, with a warning (a point on a curved surface lies outside its faceted mesh:
``meshes/ball.geo`` at 0.025 leaves most points of the sphere up to about 1 mm outside)."""


def _inside(mesh: Any, point: np.ndarray) -> bool:
    """Whether some rank's cells contain ``point`` (collective)."""
    cells = _compat.colliding_cells(mesh, _compat.bounding_box_tree(mesh), point[None])
    return bool(mesh.comm.allreduce(int(cells[0] >= 0), op=MPI.MAX))


def _onto_mesh(mesh: Any, point: np.ndarray, anchors: int = 4) -> tuple[float, np.ndarray]:
    """The nearest point of the mesh found towards nearby cell centres, and how far it is.

    Bisection on the segments from ``point`` (outside) to the centres of the cells nearest to
    it (inside), ``anchors`` per rank; the shortest wins (collective).
    """
    x = mesh.geometry.x
    centres = x[_compat.cell_nodes(mesh)].mean(axis=1) if len(x) else np.empty((0, 3))
    near = np.argsort(np.linalg.norm(centres - point, axis=1))[:anchors]
    candidates = np.concatenate(mesh.comm.allgather(centres[near]))
    best = (np.inf, point)
    for anchor in candidates:
        out, inside = 0.0, 1.0
        for _ in range(30):
            middle = 0.5 * (out + inside)
            if _inside(mesh, point + middle * (anchor - point)):
                inside = middle
            else:
                out = middle
        moved = point + inside * (anchor - point)
        best = min(best, (float(np.linalg.norm(moved - point)), moved), key=lambda b: b[0])
    return best


def _snap(mesh: Any, names: list[str], pts: np.ndarray, missing: list[str]) -> list[str]:
    """Move the missing probes within :data:`PROBE_SNAP` onto the mesh; return those still out."""
    x = mesh.geometry.x
    lo, hi = np.empty(3), np.empty(3)
    mesh.comm.Allreduce(x.min(axis=0) if len(x) else np.full(3, np.inf), lo, op=MPI.MIN)
    mesh.comm.Allreduce(x.max(axis=0) if len(x) else np.full(3, -np.inf), hi, op=MPI.MAX)
    tolerance = PROBE_SNAP * float(np.linalg.norm(hi - lo))
    out = []
    for name in missing:
        i = names.index(name)
        distance, moved = _onto_mesh(mesh, pts[i])
        if distance > tolerance:
            out.append(name)
            continue
        if mesh.comm.rank == 0:
            print(f"warning: output.probes.{name} lies {distance:.3g} m outside the mesh; "
                  f"moved onto it at {[round(float(c), 9) for c in moved]}",
                  file=sys.stderr, flush=True)
        pts[i] = moved
    return out


def locate_points(mesh: Any, points: dict[str, Any]) -> tuple[list[int], np.ndarray, np.ndarray]:
    """Find named points in the distributed ``mesh``: each is owned by the lowest rank that has it.

    A point outside the mesh by at most :data:`PROBE_SNAP` of its bounding-box diagonal moves
    onto the mesh (a warning on stderr says how far).

    Returns:
        ``(local, cells, points)``: the indices (into ``points``' order) of the points this
        rank owns, a containing local cell of each, and the points (moved where they were).

    Raises:
        MeshError: on every rank, naming the points that lie outside the mesh.
    """
    names = list(points)
    pts = np.array([points[n] for n in names], dtype=np.float64).reshape(-1, 3)
    local, cells, missing = _owners(mesh, names, pts)
    if missing:
        still = _snap(mesh, names, pts, missing)
        if still:
            raise MeshError(f"output.probes: {', '.join(still)} lie(s) outside the mesh "
                            f"(at {[list(points[n]) for n in still]})")
        local, cells, _ = _owners(mesh, names, pts)
    return local, cells, pts


def _owners(mesh: Any, names: list[str], pts: np.ndarray) -> tuple[list[int], np.ndarray,
                                                                      list[str]]:
    """The points this rank owns, their cells, and the names of the points no rank has."""
    comm = mesh.comm
    cells = _compat.colliding_cells(mesh, _compat.bounding_box_tree(mesh), pts) if len(pts) else []
    rank, size = comm.rank, comm.size
    found = np.array([rank if c >= 0 else size for c in cells], dtype=np.int64)
    owners = np.empty_like(found)
    comm.Allreduce(found, owners, op=MPI.MIN)
    missing = [n for n, o in zip(names, owners, strict=True) if o == size]
    local = [i for i, o in enumerate(owners) if o == rank]
    return local, np.array([cells[i] for i in local], dtype=np.int32), missing


def group_sizes(mesh_data: MeshData, names: Any) -> list[tuple[int, float]]:
    """``(cells, volume)`` of each volume group of ``names``, summed over the ranks."""
    mesh = mesh_data.mesh
    owned = mesh.topology.index_map(mesh.topology.dim).size_local
    x = mesh.geometry.x[_compat.cell_nodes(mesh)[:owned, :4]]
    volumes = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
    tags = mesh_data.cell_tags
    out = []
    for name in names:
        cells = tags.indices[(tags.values == mesh_data.groups[name][1]) & (tags.indices < owned)]
        local = np.array([len(cells), volumes[cells].sum()])
        total = mesh.comm.allreduce(local, op=MPI.SUM)
        out.append((int(total[0]), float(total[1])))
    return out


def body_table(mesh_data: MeshData, bodies: Any) -> list[dict[str, Any]]:
    """Each ``[[body]]``'s name, cells, volume (m^3), mass (kg) and material (``summary.json``).

    ``bodies``: :class:`solver.scene.records.BodySpec` records (``group``, ``material``).
    """
    sizes = group_sizes(mesh_data, [b.group for b in bodies])
    return [{"name": b.group, "cells": cells, "volume": volume,
             "mass": b.material.density * volume,
             "material": {"model": b.material.model, **b.material.parameters,
                          "density": b.material.density}}
            for b, (cells, volume) in zip(bodies, sizes, strict=True)]


def describe_bodies(table: list[dict[str, Any]]) -> str:
    """The lines of ``validate``'s body table (one per body, each starting with a newline)."""
    def material(m: dict[str, Any]) -> str:
        return ", ".join(f"{k} {v:g}" for k, v in m.items() if k != "model")

    return "".join(f"\n  body {b['name']}: {b['cells']} cells, volume {b['volume']:.6g} m^3, "
                   f"mass {b['mass']:.6g} kg, {b['material']['model']} "
                   f"({material(b['material'])})" for b in table)


def check_mesh(parts: dict[str, Any], comm: MPI.Comm = MPI.COMM_WORLD,
               trust: Trust = CHECKED, max_cells: int = MAX_CELLS) -> tuple[list[str], str]:
    """Build a scene's mesh and check what the scene asks of it, without running.

    Args:
        parts: the valid parts of a scene (:func:`solver.scene.scene_problems`): ``mesh``
            and, where valid, ``dirichlet``, ``traction``, ``probes``, ``bodies``,
            ``obstacles`` and ``contact``.
        comm: the communicator the mesh is built on.
        trust: the scene's trust (:data:`solver.trust.policy.VOUCHED` for ``--trust-scene``).
        max_cells: the size limit (``--max-cells``).

    Returns:
        ``(problems, summary)``: one message per missing group (Dirichlet and traction
        conditions) or probe outside the mesh, and a one-line description of the mesh.
    """
    try:
        mesh_data = from_spec(parts["mesh"], comm, trust=trust, max_cells=max_cells)
    except MeshError as err:
        return [str(err)], ""
    named = [(f"dirichlet[{i}]", d.group) for i, d in enumerate(parts.get("dirichlet", ()))]
    named += [(f"traction[{i}]", t.group) for i, t in enumerate(parts.get("traction", ()))]
    problems = []
    for where, group in named:
        try:
            mesh_data.facets(group)
        except MeshError as err:
            problems.append(f"{where}: {err}")
    if parts.get("probes"):
        try:
            locate_points(mesh_data.mesh, parts["probes"])
        except MeshError as err:
            problems.append(str(err))
    bodies = parts.get("bodies", ())
    missing = [f"body[{i}].group: the mesh has no volume group {b.group!r}; "
               f"{mesh_data.describe_groups()}" for i, b in enumerate(bodies)
               if mesh_data.groups.get(b.group, (-1,))[0] != mesh_data.mesh.topology.dim]
    problems += missing
    problems += _contact_problems(mesh_data, parts)
    mesh = mesh_data.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    vertices = mesh.topology.index_map(0).size_global
    groups = ", ".join(sorted(mesh_data.groups))
    notes = "".join(f"; note: {n}" for n in _sphere_notes(mesh_data, parts.get("obstacles", ())))
    table = "" if missing else describe_bodies(body_table(mesh_data, bodies))
    return problems, f"{cells} cells, {vertices} vertices, groups: {groups}{notes}{table}"


def _contact_problems(mesh_data: MeshData, parts: dict[str, Any]) -> list[str]:
    """The contact's problems at the start: its distance, bodies inside or meeting obstacles."""
    from solver.contact.rigid import distance_problem
    from solver.physics.diagnostics import bounding_box

    problems = []
    if parts.get("contact") is not None:  # given with obstacles or self-contact
        mesh = mesh_data.mesh
        problem = distance_problem(parts["contact"].distance,
                                   bounding_box(mesh.geometry.x, mesh.comm))
        problems += [] if problem is None else [problem]
    if parts.get("obstacles"):
        from solver.contact.dof_terms import contact_problems

        analytic = [ob for ob in parts["obstacles"] if ob.shape != "mesh"]
        if analytic:
            problems += contact_problems(mesh_data, analytic, parts["contact"].groups)
    meshed = [(k, ob) for k, ob in enumerate(parts.get("obstacles", ())) if ob.shape == "mesh"]
    if parts.get("self_contact") or meshed:
        from solver.contact.surface_checks import surface_problems

        problems += surface_problems(mesh_data, bool(parts.get("self_contact")), meshed)
    return problems


def _sphere_notes(mesh_data: MeshData, obstacles: Any) -> list[str]:
    """Spheres smaller than the boundary's cells: they can pass between the contact points."""
    spheres = [(k, ob) for k, ob in enumerate(obstacles) if ob.shape == "sphere"]
    if not spheres:
        return []
    from solver import _compat
    from solver.contact.boundary import Surface

    surface = Surface(_compat.vector_function_space(mesh_data.mesh, "Lagrange", 1),
                      np.zeros(0, dtype=np.int32))
    x = surface.X[surface.faces]
    edge = float(np.linalg.norm(x - np.roll(x, 1, axis=1), axis=2).mean())
    return [f"obstacle[{k}] (a sphere of radius {ob.radius:g} m) is smaller than the mesh's "
            f"boundary edges (about {edge:.3g} m): it can pass between the contact points; "
            'use shape = "mesh" for it' for k, ob in spheres if 2 * ob.radius < edge]
