"""The only module that knows which dolfinx it runs on.

The package is written against the dolfinx 0.9 API. Debian 12 ships dolfinx 0.5.2, whose API
differs in a handful of places; every such difference is absorbed here, behind a small function
with the 0.9 meaning, so that no other module branches on versions.

Differences handled (0.5.2 -> 0.9):

* vector function spaces: ``VectorFunctionSpace(mesh, (family, k))`` ->
  ``functionspace(mesh, (family, k, (gdim,)))``;
* the PETSc vector of a function: ``u.vector`` -> ``u.x.petsc_vec``;
* bounding-box trees: ``BoundingBoxTree(mesh, tdim)`` / ``compute_collisions`` ->
  ``bb_tree(mesh, tdim)`` / ``compute_collisions_points``;
* ``gmshio.model_to_mesh``: a ``(mesh, cell_tags, facet_tags)`` triple in both, a ``MeshData``
  record from 0.10 on;
* the dofs of the cells: an ``AdjacencyList`` -> a 2D array;
* PETSc calls petsc4py does not wrap (``SNESSetLag*`` before 3.20, ``PetscOptionsUsed``) go
  through ``ctypes`` on the library petsc4py loaded: :func:`set_lag`, :func:`option_used`;
* ``gmshio.read_from_msh`` is broken in 0.5.2 and finalises gmsh itself in 0.9, so a ``.msh``
  file is always merged into a gmsh model here and converted with ``model_to_mesh``.
"""

from __future__ import annotations

import ctypes
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import dolfinx.geometry
import dolfinx.io.gmshio
import numpy as np

DOLFINX_VERSION: tuple[int, ...] = tuple(
    int(p) for p in dolfinx.__version__.split(".")[:3] if p.isdigit()
)
"""The running dolfinx version as a tuple, e.g. ``(0, 9, 0)``."""

_LEGACY = DOLFINX_VERSION < (0, 7, 0)

KSP_PC_FAILED = int(getattr(PETSc.KSP.ConvergedReason, "DIVERGED_PC_FAILED",
                            getattr(PETSc.KSP.ConvergedReason, "DIVERGED_PCSETUP_FAILED", -11)))
"""KSP's reason for a preconditioner that broke down (``-11``; petsc4py 3.18 names it
``DIVERGED_PCSETUP_FAILED``, later ones ``DIVERGED_PC_FAILED``)."""


def vector_function_space(mesh: Any, family: str, degree: int, dim: int | None = None) -> Any:
    """Return the vector-valued space ``(family, degree)^dim`` on ``mesh`` (``dim``: gdim)."""
    dim = mesh.geometry.dim if dim is None else dim
    if _LEGACY:
        return dolfinx.fem.VectorFunctionSpace(mesh, (family, degree), dim=dim)
    return dolfinx.fem.functionspace(mesh, (family, degree, (dim,)))


def function_space(mesh: Any, family: str, degree: int) -> Any:
    """Return the scalar space ``(family, degree)`` on ``mesh``."""
    if _LEGACY:
        return dolfinx.fem.FunctionSpace(mesh, (family, degree))
    return dolfinx.fem.functionspace(mesh, (family, degree))


def petsc_vec(u: Any) -> PETSc.Vec:
    """Return the PETSc vector that wraps the degrees of freedom of the function ``u``."""
    if _LEGACY:
        return u.vector
    return u.x.petsc_vec


def bounding_box_tree(mesh: Any) -> Any:
    """Return a bounding-box tree over the cells of ``mesh``."""
    tdim = mesh.topology.dim
    if _LEGACY:
        return dolfinx.geometry.BoundingBoxTree(mesh, tdim)
    return dolfinx.geometry.bb_tree(mesh, tdim)


def colliding_cells(mesh: Any, tree: Any, points: np.ndarray) -> list[int]:
    """Return, for each point, one local cell that contains it, or -1 if none does.

    Args:
        mesh: the mesh.
        tree: a tree from :func:`bounding_box_tree`.
        points: an array of shape ``(n, 3)``.
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    if _LEGACY:
        candidates = dolfinx.geometry.compute_collisions(tree, points)
    else:
        candidates = dolfinx.geometry.compute_collisions_points(
            tree, points
        )
    cells = dolfinx.geometry.compute_colliding_cells(mesh, candidates, points)
    out = []
    for i in range(points.shape[0]):
        links = cells.links(i)
        out.append(int(links[0]) if len(links) > 0 else -1)
    return out


def model_to_mesh(model: Any, comm: MPI.Comm, rank: int = 0) -> tuple[Any, Any, Any]:
    """Convert the gmsh model held on ``rank`` into a distributed dolfinx mesh.

    Returns:
        ``(mesh, cell_tags, facet_tags)``; ``facet_tags`` may be ``None`` when the model has no
        facet groups.
    """
    result = dolfinx.io.gmshio.model_to_mesh(model, comm, rank, gdim=3)
    if isinstance(result, tuple):
        mesh, cell_tags, facet_tags = result[0], result[1], result[2]
    else:  # dolfinx >= 0.10: a MeshData record
        mesh, cell_tags, facet_tags = result.mesh, result.cell_tags, result.facet_tags
    return mesh, cell_tags, facet_tags



def cell_dofs(V: Any) -> np.ndarray:
    """The dofs of every local cell, shape ``(cells, dofs per cell)`` (unblocked)."""
    dofs = V.dofmap.list
    if _LEGACY:  # an AdjacencyList
        return np.asarray(dofs.array).reshape(-1, V.dofmap.dof_layout.num_dofs)
    return np.asarray(dofs)


def cell_nodes(mesh: Any) -> np.ndarray:
    """The geometry nodes of every local cell, shape ``(cells, nodes per cell)``."""
    dofmap = mesh.geometry.dofmap
    if _LEGACY:  # an AdjacencyList
        return np.asarray(dofmap.array).reshape(dofmap.num_nodes, -1)
    return np.asarray(dofmap)


def has_adios2() -> bool:
    """True when dolfinx was built with ADIOS2 (``dolfinx.io.VTXWriter``): 0.9 on Debian 13."""
    import dolfinx.common
    import dolfinx.io

    return bool(getattr(dolfinx.common, "has_adios2", False)) and hasattr(dolfinx.io, "VTXWriter")


def vtx_writer(comm: Any, path: str, functions: list[Any]) -> Any:
    """Return an ADIOS2 ``VTXWriter`` for ``functions`` (kept at their own degree), or None.

    ``None`` where dolfinx has no ADIOS2 (Debian 12's 0.5.2). The writer's ``write(t)`` writes
    the functions' current values; ``close()`` ends the file.
    """
    if not has_adios2():
        return None
    import dolfinx.io

    return dolfinx.io.VTXWriter(comm, path, functions, engine="BP4")


def set_lag(snes: PETSc.SNES, what: str, lag: int) -> None:
    """Call ``SNESSetLag<what>``: ``what`` is ``Preconditioner`` or ``Jacobian``.

    petsc4py wraps neither.

    ``-2``: rebuild at the next occasion, then keep; ``-1``: keep; ``1``: rebuild every time.
    """
    method = getattr(snes, f"setLag{what}", None)
    if method is not None:
        method(lag)
        return
    lib = _petsc_library()
    if lib is None:
        raise RuntimeError(f"PETSc's library cannot be found to set the {what} lag")
    integer = ctypes.c_int64 if np.dtype(PETSc.IntType).itemsize == 8 else ctypes.c_int32
    code = getattr(lib, f"SNESSetLag{what}")(ctypes.c_void_p(snes.handle), integer(lag))
    if code != 0:
        raise RuntimeError(f"SNESSetLag{what} failed with PETSc error {code}")


def _petsc_library() -> ctypes.CDLL | None:
    """The PETSc library petsc4py loaded (found in this process's memory map)."""
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "/libpetsc" in line}
        return ctypes.CDLL(sorted(paths)[0]) if paths else None
    except (OSError, IndexError):
        return None


def option_used(name: str) -> bool | None:
    """Whether PETSc's database option ``name`` (full name) was read (``PetscOptionsUsed``).

    petsc4py does not wrap it; ``None`` where the library cannot be asked.
    """
    lib = _petsc_library()
    if lib is None:
        return None
    used = ctypes.c_int(1)
    if lib.PetscOptionsUsed(None, name.encode(), ctypes.byref(used)) != 0:
        return None
    return bool(used.value)
