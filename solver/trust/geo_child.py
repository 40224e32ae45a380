"""The confined child that meshes a scene's ``.geo``: ``python -m solver.trust.geo_child``.

Arguments: ``GEO MSH RESOLUTION MAX_CELLS PARENT_PID CPU_S MEMORY_BYTES LANDLOCK``. The child
confines itself first (:func:`solver.trust.confine.confine`: death with its parent, CPU, memory
and file-size limits, and with ``LANDLOCK = 1`` no programs and no writes outside the folder of
``MSH``), then merges ``GEO`` into gmsh, refuses more than ``MAX_CELLS`` cells (estimated from
the bounding box at ``RESOLUTION`` before meshing, counted after), meshes it in 3-D and writes
``MSH``. It exits 0 on success, else with one line on stderr: :data:`REFUSED` where the
limits refuse the mesh, 1 where gmsh fails. A process of its own: gmsh's
script parser keeps its error state for the life of a process (gmsh 4.8: after one syntax
error every later script fails), and a script stays apart from the solver.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["REFUSED", "main", "mesh_geo"]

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
    x0, y0, z0, x1, y1, z1 = gmsh.model.getBoundingBox(-1, -1)
    estimate = 6.0 * (x1 - x0) * (y1 - y0) * (z1 - z0) / h**3 if h > 0 else 0.0
    if estimate > max_cells:
        raise _Refused(_TOO_MANY.format(estimate, max_cells))
    if h > 0:
        gmsh.option.setNumber("Mesh.CharacteristicLengthMin", h)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
    if len(gmsh.model.mesh.getElements(dim=3)[0]) == 0:
        gmsh.model.mesh.generate(3)
    cells = sum(len(t) for t in gmsh.model.mesh.getElements(dim=3)[1])
    if cells > max_cells:
        raise _Refused(f"the .geo gives {cells} cells, more than the limit of {max_cells:.0f}; "
                       "use a larger resolution or raise --max-cells")
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.write(msh)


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
