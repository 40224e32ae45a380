"""gmsh as the mesh source, without dolfinx: the builders of every mesh a scene can name.

A *builder* is a function ``build(gmsh)`` that fills gmsh's model: the ``box`` generator, a
``.msh`` file merged, or a ``.geo`` script meshed in a process of its own. The FEM mesh
(:mod:`solver.mesh.distribute`) distributes the model with dolfinx; the mass-spring model reads it
here as arrays (:func:`raw_from_spec`), so the NumPy reference never loads dolfinx.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from solver import interrupt
from solver.errors import MeshError
from solver.mesh.arrays import RawMesh, describe_groups, model_arrays, physical_groups
from solver.mesh.parts import parts_builder
from solver.trust.geo_child import MERGED, REFUSED
from solver.trust.policy import CHECKED, Trust, check_geo

__all__ = ["BOX_FACES", "MAX_CELLS", "MeshError", "RawMesh", "builder", "check_model",
           "check_source", "describe_groups", "estimated_cells", "gmsh_session", "is_geo",
           "node_grid",
           "physical_groups", "raw_from_spec"]

GMSH_TETRAHEDRON = 4
"""gmsh's element type number of the 4-node tetrahedron."""

BOX_FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")
"""The facet groups that the box generator tags, besides the volume group ``body``."""


@contextlib.contextmanager
def gmsh_session() -> Iterator[Any]:
    """gmsh, initialised and quiet, finalised on exit; the stop request kept.

    gmsh's Python module sets SIGINT to its default action (4.8 at import, later versions in
    ``initialize``) and 4.8 puts back at ``finalize`` what it found at import: both would
    undo the run's handlers (:mod:`solver.interrupt`), which are installed again after each.
    """
    import gmsh

    gmsh.initialize()
    interrupt.reinstate()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        yield gmsh
    finally:
        gmsh.finalize()
        interrupt.reinstate()


def check_model(gmsh: Any, source: str) -> str | None:
    """Return a one-line reason why the model cannot be used, or ``None`` if it can."""
    types, _, _ = gmsh.model.mesh.getElements(dim=3)
    if len(types) == 0:
        return f"{source}: no 3D cells; this solver needs a tetrahedral mesh"
    if any(int(t) != GMSH_TETRAHEDRON for t in types):
        names = sorted({gmsh.model.mesh.getElementProperties(int(t))[0] for t in types})
        return f"{source}: cells of type {', '.join(names)}; only 4-node tetrahedra are supported"
    groups = physical_groups(gmsh)
    if not any(d == 3 for d, _ in groups.values()):
        return f"{source}: no volume physical group; tag the cells (e.g. 'body') and the faces"
    return _volume_groups_problem(gmsh, source, groups)


def _volume_groups_problem(gmsh: Any, source: str,
                           groups: dict[str, tuple[int, int]]) -> str | None:
    """A volume group without cells, or cells in two volume groups (a cell has one tag)."""
    owner: dict[int, str] = {}
    for name, (dim, tag) in sorted(groups.items()):
        if dim != 3:
            continue
        entities = list(gmsh.model.getEntitiesForPhysicalGroup(dim, tag))
        if not any(len(gmsh.model.mesh.getElements(3, e)[1]) for e in entities):
            return f"{source}: the volume group {name!r} has no cells"
        for e in entities:
            if int(e) in owner:
                return (f"{source}: cells are in two volume groups, {owner[int(e)]!r} and "
                        f"{name!r}; give each cell one")
            owner[int(e)] = name
    return None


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


GEO_TIMEOUT_S = 600.0
"""The longest a ``.geo`` or surface may take to mesh (wall time; also its CPU-time limit)."""

READ_TIMEOUT_S = 60.0
"""The longest the meshing child may take to read its source, before any meshing (wall time):
a ``.geo`` script's own loops run then, and one that does not end is stopped after this."""

GEO_MEMORY_FRACTION = 0.5
"""The meshing child's address space: this fraction of the machine's memory."""


def _child_memory() -> int:
    """:data:`GEO_MEMORY_FRACTION` of the physical memory, in bytes."""
    import os

    return int(GEO_MEMORY_FRACTION * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def _wait(proc: Any, merged: Path, source: Path) -> tuple[int, str]:
    """Wait for the meshing child: its exit code and stderr; killed on a stop request.

    It has :data:`READ_TIMEOUT_S` until it writes ``merged`` (its source read), and
    :data:`GEO_TIMEOUT_S` in all.

    Raises:
        MeshError: naming ``source`` when the child took longer.
    """
    import subprocess
    import time

    from solver import interrupt

    start = time.monotonic()
    while True:
        try:
            _, err = proc.communicate(timeout=0.1)
            return int(proc.returncode), str(err)
        except subprocess.TimeoutExpired:
            pass
        late = time.monotonic() - start > (GEO_TIMEOUT_S if merged.exists() else READ_TIMEOUT_S)
        if interrupt.received() or late:
            proc.kill()
            proc.communicate()
            if interrupt.received():
                raise interrupt.Interrupted(interrupt.received())
            if not merged.exists():
                raise MeshError(f"{source}: reading it took more than {READ_TIMEOUT_S:g} s, "
                                "before any meshing (a loop that does not end?)")
            raise MeshError(f"{source}: meshing took more than {GEO_TIMEOUT_S:g} s")


def _mesh_in_child(gmsh: Any, source: Path, resolution: float | None, max_cells: int,
                   landlock: bool, surface: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Mesh ``source`` in the confined child :mod:`solver.trust.geo_child`; merge its mesh.

    ``surface``: the points and triangles of a checked closed surface, written for the child as
    a binary STL (``source`` names it in messages).

    Raises:
        MeshError: where the limits refuse the mesh or it takes too long, naming ``source``.
        RuntimeError: with the child's one line where gmsh failed.
    """
    import os
    import subprocess
    import sys
    import tempfile

    with tempfile.TemporaryDirectory(prefix="solver-mesh-") as tmp:
        msh, given = Path(tmp) / "mesh.msh", source
        if surface is not None:
            import meshio

            given = Path(tmp) / "surface.stl"
            meshio.write(given, meshio.Mesh(surface[0], [("triangle", surface[1])]), binary=True)
        proc = subprocess.Popen(
            [sys.executable, "-m", "solver.trust.geo_child", str(given), str(msh),
             str(resolution or 0.0), str(max_cells), str(os.getpid()),
             str(int(GEO_TIMEOUT_S)), str(_child_memory()), "1" if landlock else "0"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "TMPDIR": tmp})
        code, err = _wait(proc, msh.with_name(MERGED), source)
        line = (err.strip().splitlines() or ["gmsh failed"])[-1]
        if code == REFUSED:
            raise MeshError(f"{source}: {line}")
        if code != 0:
            raise RuntimeError(line)
        gmsh.merge(str(msh))


def _geo_builder(path: Path, resolution: float | None, max_cells: int = MAX_CELLS,
                 landlock: bool = True) -> tuple[Any, str]:
    """Mesh ``path`` in the confined child :mod:`solver.trust.geo_child` (Landlock if asked)."""
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} does not exist")

    def build(gmsh: Any) -> None:
        _mesh_in_child(gmsh, path, resolution, max_cells, landlock)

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


def closed_surface(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """The points and triangles of a closed, non-self-intersecting surface file.

    Raises:
        MeshError: for an unreadable file, an open surface (an edge not shared by exactly two
            triangles) or one that intersects itself.
    """
    from solver.contact.obstacles import read_surface

    try:
        points, triangles = read_surface(str(path))
    except ValueError as err:
        raise MeshError(f"mesh.file: {err}") from None
    edges = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    open_edges = int(np.sum(counts != 2))
    if open_edges:
        raise MeshError(f"mesh.file: the surface {str(path)!r} is not closed ({open_edges} edges "
                        "not shared by exactly two triangles): it bounds no volume")
    import ipctk

    faces = np.asfortranarray(triangles)
    mesh = ipctk.CollisionMesh(np.asfortranarray(points), ipctk.edges(faces), faces)
    if ipctk.has_intersections(mesh, np.asfortranarray(points)):
        raise MeshError(f"mesh.file: the surface {str(path)!r} intersects itself")
    return points, triangles


def _surface_builder(path: Path, resolution: float | None,
                     max_cells: int = MAX_CELLS) -> tuple[Any, str]:
    """A closed ``.stl``/``.obj`` surface: patches remeshed, the volume tetrahedralised.

    At ``resolution`` (default the triangles' size), in the confined meshing child
    (:func:`solver.trust.geo_child.mesh_surface`: limits, stopped by SIGINT and SIGTERM);
    volume group ``body``, facet group ``boundary``.
    """
    points, triangles = closed_surface(path)
    x = points[triangles]
    volume = abs(float(np.einsum("ij,ij->i", x[:, 0], np.cross(x[:, 1], x[:, 2])).sum()) / 6)
    if volume <= 1e-9 * float(np.ptp(points, axis=0).max()) ** 3:  # flat: gmsh would not end
        raise MeshError(f"mesh.file: the surface {str(path)!r} encloses no volume")
    size = resolution or float(np.sqrt(np.linalg.norm(np.cross(x[:, 1] - x[:, 0],
                                                                 x[:, 2] - x[:, 0]), axis=1)
                                       .mean()))
    estimate = estimated_cells(volume, size)
    if estimate > max_cells:
        raise _too_many(str(path), estimate, max_cells)

    def build(gmsh: Any) -> None:
        _mesh_in_child(gmsh, path, size, max_cells, True, (points, triangles))

    return build, str(path)


def is_geo(spec: Any) -> bool:
    """Whether the mesh spec names a ``.geo`` script."""
    return spec.file is not None and Path(spec.file).suffix == ".geo"


def check_source(spec: Any, trust: Trust) -> None:
    """Hold the ``.geo`` of ``spec`` to the allow-list if ``trust`` asks it (else nothing).

    Raises:
        MeshError: naming the file, the line and the word refused.
    """
    for part in getattr(spec, "parts", ()):
        check_source(part.mesh, trust)
    if is_geo(spec) and trust.allow_list:
        check_geo(Path(spec.file))


def builder(spec: Any, trust: Trust = CHECKED,
            max_cells: int = MAX_CELLS) -> tuple[Any, str]:
    """How to build the mesh of ``spec`` in gmsh (a ``.geo`` confined as ``trust`` says).

    The allow-list is :func:`check_source`'s, called once by each entry point before this.

    Raises:
        MeshError: for a box of more than about ``max_cells`` cells.
    """
    if getattr(spec, "parts", ()):
        return parts_builder(spec.parts, lambda part: builder(part, trust, max_cells),
                             check_model, max_cells)
    if is_geo(spec):
        return _geo_builder(Path(spec.file), spec.resolution, max_cells, trust.landlock)
    if spec.file is not None and Path(spec.file).suffix.lower() in (".stl", ".obj"):
        return _surface_builder(Path(spec.file), spec.resolution, max_cells)
    if spec.file is not None:
        return _msh_builder(spec.file)
    estimate = estimated_cells(float(np.prod(spec.size)), spec.resolution)
    if estimate > max_cells:
        raise _too_many("box generator", estimate, max_cells)
    return _box_builder(spec.size, spec.resolution)


def raw_from_spec(spec: Any, trust: Trust = CHECKED, max_cells: int = MAX_CELLS) -> RawMesh:
    """Mesh a :class:`solver.scene.MeshSpec` with gmsh in this process and return the arrays.

    Raises:
        MeshError: as :func:`from_spec`.
    """
    check_source(spec, trust)
    build, source = builder(spec, trust, max_cells)
    with gmsh_session() as gmsh:
        try:
            build(gmsh)
            error = check_model(gmsh, source)
        except interrupt.Interrupted:
            raise
        except MeshError as err:
            error = str(err)
        except Exception as err:
            error = f"{source}: gmsh could not read it ({str(err).splitlines()[0]})"
        if error is not None:
            raise MeshError(error)
        return model_arrays(gmsh)


def node_grid(coords: np.ndarray, scale: float) -> np.ndarray:
    """Integer, partition-independent coordinates of nodes: ``round(x / (1e-10 scale))``.

    Two meshes built from the same input have the same grid values at the same node whatever
    their partition or rank count; used to match checkpoints and to compare runs node by node.
    """
    return np.round(np.asarray(coords, dtype=float) / (1e-10 * scale)).astype(np.int64)
