"""Tetrahedral meshes from gmsh: the ``box`` generator and ``.msh`` files with physical groups.

gmsh runs on rank 0 only; the mesh is distributed by dolfinx and the physical-group names are
broadcast, so every rank sees the same :class:`MeshData` and makes the same decisions (an
invalid mesh raises :class:`MeshError` on every rank, never on one rank only).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver import _compat
from solver.parallel import on_rank0

GMSH_TETRAHEDRON = 4
"""gmsh's element type number of the 4-node tetrahedron."""

BOX_FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")
"""The facet groups that the box generator tags, besides the volume group ``body``."""


class MeshError(ValueError):
    """A mesh that cannot be used; the message is one line naming the file or group."""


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
        kinds = {3: "volume", 2: "facets", 1: "edges", 0: "points"}
        if not self.groups:
            return "it has no physical groups"
        items = ", ".join(f"{n} ({kinds.get(d, d)})" for n, (d, _) in sorted(self.groups.items()))
        return f"its groups are: {items}"


@contextlib.contextmanager
def _gmsh_session() -> Iterator[Any]:
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        yield gmsh
    finally:
        gmsh.finalize()


def _physical_groups(gmsh: Any) -> dict[str, tuple[int, int]]:
    groups = {}
    for dim, tag in gmsh.model.getPhysicalGroups():
        name = gmsh.model.getPhysicalName(dim, tag) or f"{dim}:{tag}"
        groups[name] = (int(dim), int(tag))
    return groups


def _check_model(gmsh: Any, source: str) -> str | None:
    """Return a one-line reason why the model cannot be used, or ``None`` if it can."""
    types, _, _ = gmsh.model.mesh.getElements(dim=3)
    if len(types) == 0:
        return f"{source}: no 3D cells; this solver needs a tetrahedral mesh"
    if any(int(t) != GMSH_TETRAHEDRON for t in types):
        names = sorted({gmsh.model.mesh.getElementProperties(int(t))[0] for t in types})
        return f"{source}: cells of type {', '.join(names)}; only 4-node tetrahedra are supported"
    groups = _physical_groups(gmsh)
    if not any(d == 3 for d, _ in groups.values()):
        return f"{source}: no volume physical group; tag the cells (e.g. 'body') and the faces"
    return None


def _to_dolfinx(comm: MPI.Comm, build: Any, source: str) -> MeshData:
    """Run ``build(gmsh)`` on rank 0, check the model and distribute it on ``comm``."""
    error: str | None = None
    groups: dict[str, tuple[int, int]] | None = None
    if comm.rank == 0:
        with _gmsh_session() as gmsh:
            try:
                build(gmsh)
                error = _check_model(gmsh, source)
            except Exception as err:  # gmsh reports parse errors as plain Exceptions
                error = f"{source}: gmsh could not read it ({str(err).splitlines()[0]})"
            if error is None:
                groups = _physical_groups(gmsh)
            error = comm.bcast(error, root=0)
            if error is None:
                groups = comm.bcast(groups, root=0)
                mesh, ct, ft = _compat.model_to_mesh(gmsh.model, comm, 0)
    else:
        error = comm.bcast(None, root=0)
        if error is None:
            groups = comm.bcast(None, root=0)
            mesh, ct, ft = _compat.model_to_mesh(None, comm, 0)
    if error is not None:
        raise MeshError(error)
    assert groups is not None
    tdim = mesh.topology.dim
    mesh.topology.create_connectivity(tdim - 1, tdim)
    return MeshData(mesh, ct, ft, groups)


def _msh_nodes(path: Path) -> int:
    """The node count an ASCII ``.msh`` declares (0 if binary), read before gmsh allocates it.

    Raises:
        RuntimeError: for a file without the ``$MeshFormat`` header.
    """
    with open(path, "rb") as f:
        if not f.read(64).lstrip().startswith(b"$MeshFormat"):
            raise RuntimeError("not a gmsh .msh file (no $MeshFormat header)")
        f.seek(0)
        f.readline()
        version = f.readline().split()
        if len(version) < 2 or version[1] != b"0":
            return 0  # binary: the counts are not text
        for line in f:
            if line.strip() == b"$Nodes":
                counts = f.readline().split()
                try:
                    return int(counts[1] if version[0].startswith(b"4") else counts[0])
                except (IndexError, ValueError):
                    raise RuntimeError("a malformed $Nodes section") from None
    return 0


def _msh_builder(path: str | Path) -> tuple[Any, str]:
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} does not exist")

    def build(gmsh: Any) -> None:
        nodes = _msh_nodes(path)
        if nodes > MAX_CELLS:
            raise RuntimeError(f"its header declares {nodes} nodes, more than {MAX_CELLS}")
        gmsh.merge(str(path))

    return build, str(path)


MAX_CELLS = 4_000_000
"""The default limit of the cells a mesh may have (``--max-cells``): about 10 GB of P1 run."""

CELLS_PER_CUBE = 6.0
"""Tetrahedra gmsh makes per ``h^3`` of volume at element size ``h`` (measured: 5.7)."""


def estimated_cells(volume: float, resolution: float) -> float:
    """About how many tetrahedra of size ``resolution`` fill ``volume``."""
    return CELLS_PER_CUBE * volume / resolution**3


def _too_many(source: str, estimate: float, max_cells: int) -> MeshError:
    return MeshError(f"{source}: mesh.resolution gives about {estimate:.3g} cells, more than the "
                     f"limit of {max_cells}; use a larger resolution or raise --max-cells")


GEO_REFUSED = (
    "SystemCall", "NonBlockingSystemCall", "OnelabRun", "ShapeFromFile", "Save", "Print",
    "Printf", "Sleep", "Exit", "Abort", "CreateDir", "CreateDirectory", "DeleteFile",
    "RenameFile", "GetEnv", "Plugin", "MergeWithBoundingBox",
)
"""gmsh script commands a scene's ``.geo`` may not use: they run programs, read or write other
files, read the environment, or stop and stall the process (gmsh's manual, "General
commands"); ``Include`` and ``Merge`` are allowed for plain file names inside the ``.geo``'s
folder. ``--trust-scene`` lifts the check (:func:`check_geo`)."""

_GEO_COMMENT = re.compile(r"/\*.*?\*/|//[^\n]*", re.DOTALL)
_GEO_STRING = re.compile(r'"(?:[^"\\\n]|\\.)*"')
_GEO_WORD = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_GEO_FILE = re.compile(r'\b(Include|Merge)\s*"([^"]*)"\s*;')


def check_geo(path: Path, seen: frozenset[Path] = frozenset()) -> None:
    """Refuse a ``.geo`` script that can reach the system or files outside its folder.

    Comments and strings are stripped, then every word is compared case-insensitively with
    :data:`GEO_REFUSED`; ``Include`` and ``Merge`` must name a literal file in the script's
    folder (checked in turn, once each) and nothing else.

    Raises:
        MeshError: naming the file, the line and the command.
    """
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} does not exist")
    text = path.read_text(errors="replace")
    code = _GEO_COMMENT.sub(lambda m: "\n" * m.group(0).count("\n"), text)
    refused = {w.lower() for w in GEO_REFUSED}
    for number, line in enumerate(code.splitlines(), start=1):
        bare = _GEO_STRING.sub('""', line)
        for word in _GEO_WORD.findall(bare):
            if word.lower() in refused or (word in ("Include", "Merge") and
                                           not _GEO_FILE.search(line)):
                raise MeshError(f"{path}:{number}: the .geo command {word!r} is refused (it can "
                                "reach the system or other files); pass --trust-scene to allow "
                                "it")
        for _, name in _GEO_FILE.findall(line):
            target = (path.parent / name).resolve()
            if target.parent != path.parent.resolve() or not target.is_file():
                raise MeshError(f"{path}:{number}: {name!r} is not a file in the .geo's folder; "
                                "pass --trust-scene to allow it")
            if target.suffix == ".geo" and target not in seen:
                check_geo(target, seen | {path.resolve()})


_GEO_TO_MSH = """
import sys
import gmsh
geo, msh, h, max_cells = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
gmsh.initialize()
gmsh.option.setNumber("General.Terminal", 0)
try:
    gmsh.merge(geo)
    x0, y0, z0, x1, y1, z1 = gmsh.model.getBoundingBox(-1, -1)
    if h > 0 and 6.0 * (x1 - x0) * (y1 - y0) * (z1 - z0) / h**3 > max_cells:
        print(f"mesh.resolution gives about {6.0 * (x1 - x0) * (y1 - y0) * (z1 - z0) / h**3:.3g}"
              f" cells, more than the limit of {max_cells:.0f}; use a larger resolution or "
              "raise --max-cells", file=sys.stderr)
        sys.exit(1)
    if h > 0:
        gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
    if len(gmsh.model.mesh.getElements(dim=3)[0]) == 0:
        gmsh.model.mesh.generate(3)
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.write(msh)
except Exception as err:
    print(str(err).splitlines()[0] if str(err) else type(err).__name__, file=sys.stderr)
    sys.exit(1)
finally:
    gmsh.finalize()
"""
"""Meshes a ``.geo`` in a process of its own: gmsh's script parser keeps its error state for
the life of a process (gmsh 4.8: after one syntax error every later script fails), and a
script stays apart from the solver's memory."""

GEO_TIMEOUT_S = 600.0
"""The longest a ``.geo`` may take to mesh."""


def _geo_builder(path: Path, resolution: float | None,
                 max_cells: int = MAX_CELLS) -> tuple[Any, str]:
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} does not exist")

    def build(gmsh: Any) -> None:
        import subprocess
        import sys
        import tempfile

        with tempfile.TemporaryDirectory(prefix="solver-geo-") as tmp:
            msh = Path(tmp) / "mesh.msh"
            try:
                proc = subprocess.run(
                    [sys.executable, "-c", _GEO_TO_MSH, str(path), str(msh),
                     str(resolution or 0.0), str(max_cells)], capture_output=True, text=True,
                    timeout=GEO_TIMEOUT_S, check=False)
            except subprocess.TimeoutExpired:
                raise RuntimeError(f"meshing took more than {GEO_TIMEOUT_S:g} s") from None
            if proc.returncode != 0:
                raise RuntimeError((proc.stderr.strip().splitlines() or ["gmsh failed"])[-1])
            gmsh.merge(str(msh))

    return build, str(path)


def _box_builder(size: tuple[float, float, float], resolution: float) -> tuple[Any, str]:
    lx, ly, lz = (float(s) for s in size)

    def build(gmsh: Any) -> None:
        gmsh.model.add("box")
        gmsh.model.occ.addBox(0.0, 0.0, 0.0, lx, ly, lz)
        gmsh.model.occ.synchronize()
        lengths = (lx, ly, lz)
        for _, tag in gmsh.model.getEntities(2):
            c = gmsh.model.occ.getCenterOfMass(2, tag)
            for axis in range(3):
                for side, value in (("min", 0.0), ("max", lengths[axis])):
                    if abs(c[axis] - value) < 1e-9 * lengths[axis]:
                        name = "xyz"[axis] + side
                        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, [tag]), name)
        volumes = [tag for _, tag in gmsh.model.getEntities(3)]
        gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, volumes), "body")
        gmsh.option.setNumber("Mesh.CharacteristicLengthMin", resolution)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", resolution)
        gmsh.model.mesh.generate(3)

    return build, "box generator"


def _is_geo(spec: Any) -> bool:
    return spec.file is not None and Path(spec.file).suffix == ".geo"


def _builder(spec: Any, trust: bool = False, max_cells: int = MAX_CELLS) -> tuple[Any, str]:
    """How to build the mesh of ``spec`` in gmsh; a ``.geo`` is checked unless ``trust``.

    Raises:
        MeshError: for a refused ``.geo`` or a box of more than about ``max_cells`` cells.
    """
    if _is_geo(spec):
        if not trust:
            check_geo(Path(spec.file))
        return _geo_builder(Path(spec.file), spec.resolution, max_cells)
    if spec.file is not None:
        return _msh_builder(spec.file)
    estimate = estimated_cells(float(np.prod(spec.size)), spec.resolution)
    if estimate > max_cells:
        raise _too_many("box generator", estimate, max_cells)
    return _box_builder(spec.size, spec.resolution)


def read_msh(path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD) -> MeshData:
    """Read a gmsh ``.msh`` file of tetrahedra with named physical groups.

    Raises:
        MeshError: for a missing file, non-tetrahedral cells or a file without groups.
    """
    return _to_dolfinx(comm, *_msh_builder(path))


def box(
    size: tuple[float, float, float],
    resolution: float,
    comm: MPI.Comm = MPI.COMM_WORLD,
) -> MeshData:
    """Mesh the box ``[0, Lx] x [0, Ly] x [0, Lz]`` with tetrahedra of size about ``resolution``.

    The volume is the group ``body``; the faces are ``xmin, xmax, ymin, ymax, zmin, zmax``.
    """
    return _to_dolfinx(comm, *_box_builder(size, resolution))


def from_spec(spec: Any, comm: MPI.Comm = MPI.COMM_WORLD, trust: bool = False,
              max_cells: int = MAX_CELLS) -> MeshData:
    """Return the mesh that a :class:`solver.scene.MeshSpec` describes.

    A ``.geo`` file is meshed by gmsh at the spec's resolution, after :func:`check_geo`
    unless ``trust`` (``--trust-scene``).

    Raises:
        MeshError: on every rank, for a missing, refused or unusable mesh.
    """
    if _is_geo(spec) and not trust:
        on_rank0(comm, lambda: check_geo(Path(spec.file)))
    return _to_dolfinx(comm, *_builder(spec, trust=True, max_cells=max_cells))


@dataclass
class RawMesh:
    """The gmsh mesh itself, serial, as arrays (for the mass-spring model).

    Attributes:
        points: vertex coordinates, shape ``(n, 3)``.
        tets: vertex indices of the tetrahedra, shape ``(m, 4)``.
        facets: triangles (vertex indices, shape ``(k, 3)``) of every facet group by name.
        groups: ``name -> (dim, tag)`` as in :class:`MeshData`.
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
            info = MeshData(None, None, None, self.groups).describe_groups()
            raise MeshError(f"the mesh has no facet group {name!r}; {info}")
        return np.unique(self.facets[name])


def raw_from_spec(spec: Any, trust: bool = False, max_cells: int = MAX_CELLS) -> RawMesh:
    """Mesh a :class:`solver.scene.MeshSpec` with gmsh in this process and return the arrays.

    Raises:
        MeshError: as :func:`from_spec`.
    """
    build, source = _builder(spec, trust, max_cells)
    with _gmsh_session() as gmsh:
        try:
            build(gmsh)
            error = _check_model(gmsh, source)
        except Exception as err:
            error = f"{source}: gmsh could not read it ({str(err).splitlines()[0]})"
        if error is not None:
            raise MeshError(error)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[tags.astype(np.int64)] = np.arange(len(tags))
        points = np.asarray(coords, dtype=float).reshape(-1, 3)
        groups = _physical_groups(gmsh)
        tets = []
        for dim, tag in gmsh.model.getPhysicalGroups(3):
            for entity in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
                _, _, nodes = gmsh.model.mesh.getElements(3, entity)
                tets.append(index[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, 4))
        facets = {}
        for name, (dim, tag) in groups.items():
            if dim != 2:
                continue
            tris = []
            for entity in gmsh.model.getEntitiesForPhysicalGroup(dim, tag):
                _, _, nodes = gmsh.model.mesh.getElements(2, entity)
                tris.append(index[np.asarray(nodes[0], dtype=np.int64)].reshape(-1, 3))
            facets[name] = np.concatenate(tris) if tris else np.empty((0, 3), dtype=np.int64)
    used = np.unique(np.concatenate(tets))
    return RawMesh(points, np.concatenate(tets), facets, groups) if len(used) == len(
        points) else _compress(points, np.concatenate(tets), facets, groups, used)


def _compress(points: np.ndarray, tets: np.ndarray, facets: dict[str, np.ndarray],
              groups: dict[str, tuple[int, int]], used: np.ndarray) -> RawMesh:
    """Drop nodes that no tetrahedron uses (gmsh keeps geometry points of lower dimension)."""
    new = np.full(len(points), -1, dtype=np.int64)
    new[used] = np.arange(len(used))
    return RawMesh(points[used], new[tets], {k: new[v] for k, v in facets.items()}, groups)


def node_grid(coords: np.ndarray, scale: float) -> np.ndarray:
    """Integer, partition-independent coordinates of nodes: ``round(x / (1e-10 scale))``.

    Two meshes built from the same input have the same grid values at the same node whatever
    their partition or rank count; used to match checkpoints and to compare runs node by node.
    """
    return np.round(np.asarray(coords, dtype=float) / (1e-10 * scale)).astype(np.int64)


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
        from solver.contact import contact_problems

        problems += contact_problems(mesh_data, parts["obstacles"], parts["contact"].groups)
    mesh = mesh_data.mesh
    cells = mesh.topology.index_map(mesh.topology.dim).size_global
    vertices = mesh.topology.index_map(0).size_global
    groups = ", ".join(sorted(mesh_data.groups))
    return problems, f"{cells} cells, {vertices} vertices, groups: {groups}"
