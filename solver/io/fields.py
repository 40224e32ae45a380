"""The FEM's fields in the output: P1 interpolants to XDMF, and probe values.

:class:`FieldWriter` gathers the P1 interpolants of the displacement and velocity on rank 0
and writes them with :class:`solver.io.xdmf.VertexFieldWriter`; :class:`Probes` evaluates a
function at named points, whichever rank owns them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mpi4py import MPI

import dolfinx
import dolfinx.fem
import numpy as np

from solver import _compat
from solver.io.xdmf import XDMF_NOTE, VertexFieldWriter
from solver.mesh.distribute import locate_points
from solver.parallel import on_rank0

__all__ = ["FieldWriter", "Probes"]


class Probes:
    """Point values of a function at named points, gathered on every rank.

    Raises:
        MeshError: (on every rank) if a point lies outside the mesh.
    """

    def __init__(self, mesh: Any, points: Mapping[str, Sequence[float]]):
        self.names = list(points)
        self.comm = mesh.comm
        self._local, self._cells, self.points = locate_points(mesh, dict(points))

    def evaluate(self, u: Any) -> np.ndarray:
        """Return the values of ``u`` at the probes, shape ``(n_probes, 3)``, on every rank."""
        values = np.zeros((len(self.names), 3))
        if self._local:
            values[self._local] = u.eval(self.points[self._local], self._cells).reshape(-1, 3)
        return self.comm.allreduce(values, op=MPI.SUM)


class FieldWriter:
    """``displacement.xdmf``: the P1 interpolants of displacement and velocity over time.

    With ``fields`` naming cell fields (:mod:`solver.io.cell_fields`), ``cells`` computes them
    and they are gathered in the order of the written cells.

    The P1 values are gathered on rank 0 in the global numbering of the P1 dofs and written by
    a :class:`VertexFieldWriter` (mesh once, O(1) work per step, both files complete after
    every step). For P2 results the file says that it holds the P1 interpolants
    (:data:`XDMF_NOTE`), and where dolfinx has ADIOS2 (0.9) ``displacement.bp`` (VTX, readable
    by ParaView) keeps the P2 fields themselves.
    """

    def __init__(self, path: Path, V: Any, degree: int, enabled: bool = True,
                 append: bool = False, fields: Sequence[str] = ("displacement", "velocity"),
                 cells: Any = None):
        """Create ``path`` with the mesh, or with ``append`` continue an existing file."""
        self.enabled, self.path, self.degree = enabled, path, degree
        self.fields, self.cells = tuple(fields), cells
        self._vtx: Any = None
        self._vtx_path: Path | None = None
        self._writer: VertexFieldWriter | None = None
        if not enabled:
            return
        mesh = V.mesh
        self.comm = mesh.comm
        self.V1 = V if degree == 1 else _compat.vector_function_space(mesh, "Lagrange", 1)
        self._u1 = dolfinx.fem.Function(self.V1, name="displacement")
        self._v1 = dolfinx.fem.Function(self.V1, name="velocity")
        imap = self.V1.dofmap.index_map
        self._owned = imap.size_local
        self._first = imap.local_range[0]
        points, cells = _gathered_mesh(self.V1, self.comm)
        note = XDMF_NOTE.format(degree=degree) if degree > 1 else None

        def open_writer() -> None:
            self._writer = VertexFieldWriter(path, points, cells, True, append, note,
                                             self.fields)

        on_rank0(self.comm, open_writer)

    def write(self, u: Any, v: Any, t: float) -> None:
        """Write ``u`` and ``v`` at time ``t`` (interpolated to P1; P2 also to VTX)."""
        if not self.enabled:
            return
        local = self._local_values(u, v)
        parts = self.comm.gather((self._first, local), root=0)
        writer = self._writer

        def write_fields() -> None:
            assert parts is not None and writer is not None
            ordered = [p[1] for p in sorted(parts, key=lambda p: p[0])]
            writer.write_fields(t, {name: np.concatenate([p[name] for p in ordered])
                                    for name in self.fields})

        on_rank0(self.comm, write_fields)
        if self.degree > 1:
            self._write_vtx(u, v, t)

    def _local_values(self, u: Any, v: Any) -> dict[str, np.ndarray]:
        """This rank's owned rows of every field (P1 vertices, cells)."""
        local: dict[str, np.ndarray] = {}
        for f, name in ((self._u1, "displacement"), (self._v1, "velocity")):
            if name in self.fields:
                f.interpolate(u if name == "displacement" else v)
                local[name] = f.x.array[: 3 * self._owned].reshape(-1, 3).copy()
        wanted = [name for name in self.fields if name not in local]
        if wanted:
            local.update(self.cells.values(wanted))
        return local

    def _write_vtx(self, u: Any, v: Any, t: float) -> None:
        if self._vtx is None and self._vtx_path is None:
            self._vtx = _compat.vtx_writer(self.comm, str(self.path.with_suffix(".bp")), [u, v])
            if self._vtx is not None:
                self._vtx_path = self.path.with_suffix(".bp")
        if self._vtx is not None:
            self._vtx.write(t)

    @property
    def vtx_path(self) -> Path | None:
        """The VTX file of the P2 fields, if one was written."""
        return self._vtx_path

    def close(self) -> None:
        """Close the VTX and HDF5 files."""
        if self._vtx is not None:
            self._vtx.close()
            self._vtx = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def _gathered_mesh(V1: Any, comm: MPI.Comm) -> tuple[np.ndarray, np.ndarray]:
    """The P1 dof coordinates and the cells in the global P1 numbering, on rank 0."""
    imap = V1.dofmap.index_map
    owned = imap.size_local
    coords = V1.tabulate_dof_coordinates()[:owned]
    cells_owned = V1.mesh.topology.index_map(V1.mesh.topology.dim).size_local
    local = _compat.cell_dofs(V1)[:cells_owned]
    cells = np.asarray(imap.local_to_global(local.ravel().astype(np.int32))).reshape(-1, 4)
    gathered = comm.gather((imap.local_range[0], coords, cells), root=0)
    if comm.rank != 0:
        return np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64)
    assert gathered is not None
    ordered = sorted(gathered, key=lambda g: g[0])
    return (np.concatenate([g[1] for g in ordered]),
            np.concatenate([g[2] for g in ordered]).astype(np.int64))
