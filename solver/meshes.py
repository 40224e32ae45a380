"""Tetrahedral meshes in dolfinx: a gmsh model distributed, with its named physical groups.

gmsh runs on rank 0 only (the builders of :mod:`solver.gmsh_sources`); the mesh is distributed
by dolfinx and the physical-group names are broadcast, so every rank sees the same
:class:`MeshData` and makes the same decisions (an invalid mesh raises :class:`MeshError` on
every rank, never on one rank only).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver import _compat, interrupt
from solver.errors import MeshError
from solver.gmsh_sources import (
    BOX_FACES,
    MAX_CELLS,
    RawMesh,
    builder,
    check_model,
    describe_groups,
    gmsh_session,
    is_geo,
    node_grid,
    physical_groups,
    raw_from_spec,
)
from solver.parallel import on_rank0
from solver.trust import check_geo

__all__ = ["BOX_FACES", "MAX_CELLS", "MeshData", "MeshError", "RawMesh", "box", "check_mesh",
           "from_spec", "locate_points", "node_grid", "raw_from_spec", "read_msh"]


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


def from_spec(spec: Any, comm: MPI.Comm = MPI.COMM_WORLD, trust: bool = False,
              max_cells: int = MAX_CELLS) -> MeshData:
    """Return the mesh that a :class:`solver.scene.MeshSpec` describes.

    A ``.geo`` file is meshed by gmsh at the spec's resolution, after :func:`check_geo`
    unless ``trust`` (``--trust-scene``).

    Raises:
        MeshError: on every rank, for a missing, refused or unusable mesh.
    """
    if is_geo(spec) and not trust:
        on_rank0(comm, lambda: check_geo(Path(spec.file)))
    return _to_dolfinx(comm, *builder(spec, trust=True, max_cells=max_cells))


def locate_points(mesh: Any, points: dict[str, Any]) -> tuple[list[int], np.ndarray]:
    """Find named points in the distributed ``mesh``: each is owned by the lowest rank that has it.

    Returns:
        ``(local, cells)``: the indices (into ``points``' order) of the points this rank owns,
        and a containing local cell of each.

    Raises:
        MeshError: on every rank, naming the points that lie outside the mesh.
    """
    names = list(points)
    comm = mesh.comm
    pts = np.array([points[n] for n in names], dtype=np.float64).reshape(-1, 3)
    cells = _compat.colliding_cells(mesh, _compat.bounding_box_tree(mesh), pts) if len(pts) else []
    rank, size = comm.rank, comm.size
    found = np.array([rank if c >= 0 else size for c in cells], dtype=np.int64)
    owners = np.empty_like(found)
    comm.Allreduce(found, owners, op=MPI.MIN)
    missing = [n for n, o in zip(names, owners, strict=True) if o == size]
    if missing:
        raise MeshError(f"output.probes: {', '.join(missing)} lie(s) outside the mesh "
                        f"(at {[list(points[n]) for n in missing]})")
    local = [i for i, o in enumerate(owners) if o == rank]
    return local, np.array([cells[i] for i in local], dtype=np.int32)


def check_mesh(parts: dict[str, Any], comm: MPI.Comm = MPI.COMM_WORLD,
               trust: bool = False, max_cells: int = MAX_CELLS) -> tuple[list[str], str]:
    """Build a scene's mesh and check what the scene asks of it, without running.

    Args:
        parts: the valid parts of a scene (:func:`solver.scene.scene_problems`): ``mesh``
            and, where valid, ``dirichlet``, ``traction``, ``output``, ``obstacles`` and
            ``contact``.
        comm: the communicator the mesh is built on.
        trust: skip the ``.geo`` check (``--trust-scene``).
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
    if "output" in parts:
        try:
            locate_points(mesh_data.mesh, parts["output"].probes)
        except MeshError as err:
            problems.append(str(err))
    if parts.get("obstacles"):
        from solver.contact_terms import contact_problems

        problems += contact_problems(mesh_data, parts["obstacles"], parts["contact"].groups)
    mesh = mesh_data.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    vertices = mesh.topology.index_map(0).size_global
    groups = ", ".join(sorted(mesh_data.groups))
    return problems, f"{cells} cells, {vertices} vertices, groups: {groups}"
