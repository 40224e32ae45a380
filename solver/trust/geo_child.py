"""The confined child that meshes a ``.geo`` or a surface: ``python -m solver.trust.geo_child``.

Arguments: ``SOURCE MSH RESOLUTION MAX_CELLS PARENT_PID CPU_S MEMORY_BYTES LANDLOCK``. The
child confines itself first (:func:`solver.trust.confine.confine`: death with its parent, CPU,
memory and file-size limits, and with ``LANDLOCK = 1`` no programs and no writes outside the
folder of ``MSH``). A ``.geo`` ``SOURCE`` is merged into gmsh, held to ``MAX_CELLS`` cells
(estimated from the bounding box at ``RESOLUTION`` before meshing, counted after) and meshed in
3-D; a ``.stl`` one (a closed surface the solver has checked) is split into patches, remeshed
and filled with tetrahedra of size ``RESOLUTION`` (:func:`mesh_surface`). The child writes
:data:`MERGED` beside ``MSH`` once the source is read (the parent gives the reading a shorter
time than the meshing) and then ``MSH``. It exits 0 on success, else with one line on stderr:
:data:`REFUSED` where the limits refuse the mesh, 1 where gmsh fails. A process of its own:
gmsh's script parser keeps its error state for the life of a process (gmsh 4.8: after one
syntax error every later script fails), a script stays apart from the solver, and a large
surface's remeshing can be stopped and is held to the limits.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["MERGED", "REFUSED", "SURFACE_ANGLE", "main", "mesh_geo", "mesh_surface"]

MERGED = "merged"
"""The file the child writes beside its mesh once its source is read."""

SURFACE_ANGLE = 40.0
"""Degrees: a surface's triangles are grouped into patches across edges whose dihedral angle
is below this (gmsh's ``classifySurfaces``), and the patches remeshed."""

REFUSED = 3
"""The exit code of a mesh the cell limit refuses (gmsh read it: not a broken file)."""

_TOO_MANY = ("mesh.resolution gives about {:.3g} cells, more than the limit of {:.0f}; use a "
             "larger resolution or raise --max-cells")


class _Refused(Exception):
    """A mesh the limits refuse (its message is the child's one line)."""


def mesh_geo(gmsh: Any, geo: str, msh: str, h: float, max_cells: float) -> None:
    """Merge ``geo``, mesh it at ``h`` (0: its own sizes) within ``max_cells``, write ``msh``.

    Raises:
        _Refused: more cells than ``max_cells``, estimated as ``6 V / h^3`` or counted.
    """
    gmsh.merge(geo)
    Path(msh).with_name(MERGED).touch()
    x0, y0, z0, x1, y1, z1 = gmsh.model.getBoundingBox(-1, -1)
    estimate = 6.0 * (x1 - x0) * (y1 - y0) * (z1 - z0) / h**3 if h > 0 else 0.0
    if estimate > max_cells:
        raise _Refused(_TOO_MANY.format(estimate, max_cells))
    if h > 0:
        gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
    if len(gmsh.model.mesh.getElements(dim=3)[0]) == 0:
        gmsh.model.mesh.generate(3)
    _write(gmsh, msh, max_cells, "the .geo")


def _write(gmsh: Any, msh: str, max_cells: float, what: str) -> None:
    """Write the model's mesh to ``msh`` if it has at most ``max_cells`` cells.

    Raises:
        _Refused: for more cells.
    """
    cells = sum(len(t) for t in gmsh.model.mesh.getElements(dim=3)[1])
    if cells > max_cells:
        raise _Refused(f"{what} gives {cells} cells, more than the limit of {max_cells:.0f}; "
                       "use a larger resolution or raise --max-cells")
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.write(msh)


def mesh_surface(gmsh: Any, stl: str, msh: str, h: float, max_cells: float) -> None:
    """Fill the closed surface ``stl`` with tetrahedra of size ``h`` (at most ``max_cells``).

    The triangles are grouped into patches (:data:`SURFACE_ANGLE`), the patches remeshed, and
    the volume they bound meshed: volume group ``body``, facet group ``boundary``; written to
    ``msh``.

    Raises:
        _Refused: for more cells than ``max_cells``.
    """
    import math

    gmsh.merge(stl)
    Path(msh).with_name(MERGED).touch()
    gmsh.model.mesh.classifySurfaces(math.radians(SURFACE_ANGLE), True, True, math.pi)
    gmsh.model.mesh.createGeometry()
    surfaces = [tag for _, tag in gmsh.model.getEntities(2)]
    loop = gmsh.model.geo.addSurfaceLoop(surfaces)
    gmsh.model.geo.addVolume([loop])
    gmsh.model.geo.synchronize()
    gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(2, surfaces), "boundary")
    volumes = [tag for _, tag in gmsh.model.getEntities(3)]
    gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, volumes), "body")
    gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
    gmsh.model.mesh.generate(3)
    _write(gmsh, msh, max_cells, "the surface")


def main(argv: Sequence[str]) -> int:
    """Confine this process, then mesh (see the module); the exit code."""
    import gmsh  # before the confinement: finding libgmsh runs ldconfig, a program

    from solver.trust.confine import confine

    geo, msh, h, max_cells = argv[0], argv[1], float(argv[2]), float(argv[3])
    parent, cpu_s, memory = int(argv[4]), int(argv[5]), int(argv[6])
    confine(Path(msh).parent, parent, cpu_s, memory, landlock=argv[7] == "1")
    gmsh.initialize()
    gmsh.option.setNumber("General.Terminal", 0)
    try:
        if geo.endswith(".stl"):
            mesh_surface(gmsh, geo, msh, h, max_cells)
        else:
            mesh_geo(gmsh, geo, msh, h, max_cells)
    except _Refused as err:
        print(err, file=sys.stderr)
        return REFUSED
    except Exception as err:
        print(str(err).splitlines()[0] if str(err) else type(err).__name__, file=sys.stderr)
        return 1
    finally:
        gmsh.finalize()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
