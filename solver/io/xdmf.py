"""``displacement.xdmf`` (+ ``.h5``) and ``obstacles.pvd``: field files without dolfinx.

* ``displacement.xdmf``: ``displacement`` and ``velocity`` as vertex fields on a fixed
  tetrahedral mesh, one grid per written step with the physical time as time value, appended in
  O(1) (:class:`VertexFieldWriter`); meshio's ``TimeSeriesReader`` and ParaView read it. A
  restart trims it to the restart time (:func:`trim_xdmf`).
* ``obstacles.pvd``: the obstacles' surfaces over time (:func:`write_obstacles`).

Both the FEM (through :class:`solver.io.fields.FieldWriter`) and the mass-spring model write here.
"""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from solver.io.output import replace_file
from solver.scene.sections import OUTPUT_FIELDS

__all__ = ["XDMF_NOTE", "VertexFieldWriter", "stored_cell_order", "stored_order", "trim_xdmf",
           "write_obstacles"]


XDMF_NOTE = ("displacement and velocity are the P1 interpolants (vertex values) of the "
             "solver's degree-{degree} Lagrange fields")
"""The statement stored in the XDMF file (``<Information Name="solver">``) for P2 results."""


_XINCLUDE = "http://www.w3.org/2001/XInclude"


def _edit_xdmf(path: Path, edit: Callable[[ET.Element], bool]) -> None:
    """Parse the XDMF file, let ``edit(root)`` change it, and replace the file atomically.

    ``edit`` returns whether it changed anything; the file is only rewritten then.
    """
    ET.register_namespace("xi", _XINCLUDE)
    text = path.read_text()
    if "xi:" in text and "xmlns:xi" not in text:  # as in files written by dolfinx 0.9
        text = text.replace("<Xdmf ", f'<Xdmf xmlns:xi="{_XINCLUDE}" ', 1)
    root = ET.fromstring(text)
    if edit(root):
        replace_file(path, lambda tmp: ET.ElementTree(root).write(tmp, xml_declaration=True,
                                                             encoding="utf-8"))


def trim_xdmf(path: Path, t_max: float) -> None:
    """Remove the time steps after ``t_max`` from an XDMF file and its HDF5 data.

    Used on rank 0 before a restart appends to the file again.
    """
    import h5py

    limit = t_max * (1 + 1e-12) + 1e-300

    def edit(root: ET.Element) -> bool:
        removed = False
        for parent in root.iter("Grid"):
            for grid in parent.findall("Grid"):
                time = grid.find("Time")
                if time is not None and float(time.get("Value", "0")) > limit:
                    parent.remove(grid)
                    removed = True
        return removed

    def trim_h5(tmp: Path) -> None:
        import shutil

        shutil.copyfile(path.with_suffix(".h5"), tmp)
        with h5py.File(tmp, "a") as h5:
            for group in h5.get("Function", {}).values():
                for name in list(group):
                    if float(name.replace("_", ".")) > limit:
                        del group[name]

    replace_file(path.with_suffix(".h5"), trim_h5)  # the trimmed copy replaces the file whole
    _edit_xdmf(path, edit)


class VertexFieldWriter:
    """``displacement.xdmf`` (+ ``.h5``) of vertex and cell fields on a fixed tetrahedral mesh.

    The mesh is stored once; each write adds the datasets ``Function/<name>/<t>`` (the time,
    ``.`` written ``_``, as dolfinx names them), flushes the HDF5 file and appends one grid to
    the XDMF file in a single write before its closing tags: O(1) work per step, and both
    files are complete after every step. With ``append`` the existing time steps are kept (a
    restart trims them first). ``note``: an ``<Information Name="solver">`` text. ``fields``:
    the names (:data:`solver.scene.records.OUTPUT_FIELDS`) written at every time.
    """

    TAIL = "    </Grid>\n  </Domain>\n</Xdmf>\n"

    def __init__(self, path: Path, points: np.ndarray, tets: np.ndarray, enabled: bool = True,
                 append: bool = False, note: str | None = None,
                 fields: Sequence[str] = ("displacement", "velocity")):
        import h5py

        self.enabled, self.path, self.vtx_path = enabled, Path(path), None
        self.fields = tuple(fields)
        if not enabled:
            return
        self.h5_path = self.path.with_suffix(".h5")
        self.n_points, self.n_cells = len(points), len(tets)
        _check_space(self.path, np.asarray(points).nbytes + np.asarray(tets).nbytes)
        self.h5 = h5py.File(self.h5_path, "a" if append and self.h5_path.is_file() else "w")
        self._order: dict[str, np.ndarray | None] = {"Node": None, "Cell": None}
        if "Mesh" not in self.h5:
            self.h5["Mesh/geometry"] = np.asarray(points, dtype=np.float64)
            self.h5["Mesh/topology"] = np.asarray(tets, dtype=np.int64)
        else:
            nodes = stored_order(np.asarray(self.h5["Mesh/geometry"]), points)
            self._order = {"Node": nodes, "Cell": stored_cell_order(
                np.asarray(self.h5["Mesh/topology"]), np.asarray(tets), nodes)}
        group = self.h5.require_group(f"Function/{self.fields[0]}")
        times = sorted(float(name.replace("_", ".")) for name in group)
        head = self._head(note) + "".join(self._grid(t) for t in times)
        replace_file(self.path, lambda tmp: tmp.write_text(head + self.TAIL))
        self._end = len(head.encode())

    def _head(self, note: str | None) -> str:
        from xml.sax.saxutils import quoteattr

        h5, n, c = self.h5_path.name, self.n_points, self.n_cells
        info = f"    <Information Name=\"solver\" Value={quoteattr(note)} />\n" if note else ""
        return (
            '<?xml version="1.0" encoding="utf-8"?>\n'
            f'<Xdmf Version="3.0" xmlns:xi="{_XINCLUDE}">\n  <Domain>\n{info}'
            '    <Grid Name="mesh" GridType="Uniform">\n'
            f'      <Topology TopologyType="Tetrahedron" NumberOfElements="{c}" '
            'NodesPerElement="4">\n'
            f'        <DataItem Dimensions="{c} 4" NumberType="Int" Precision="8" '
            f'Format="HDF">{h5}:/Mesh/topology</DataItem>\n      </Topology>\n'
            '      <Geometry GeometryType="XYZ">\n'
            f'        <DataItem Dimensions="{n} 3" NumberType="Float" Precision="8" '
            f'Format="HDF">{h5}:/Mesh/geometry</DataItem>\n      </Geometry>\n    </Grid>\n'
            '    <Grid Name="TimeSeries" GridType="Collection" CollectionType="Temporal">\n')

    def _grid(self, t: float) -> str:
        key = repr(float(t)).replace(".", "_")
        pointer = "xpointer(//Grid[@Name=&quot;mesh&quot;]/*[self::Topology or self::Geometry])"
        attributes = "".join(self._attribute(name, key) for name in self.fields)
        return (f'      <Grid Name="t={float(t)!r}" GridType="Uniform">\n'
                f'        <xi:include xpointer="{pointer}" />\n'
                f'        <Time Value="{float(t)!r}" />\n{attributes}      </Grid>\n')

    def _attribute(self, name: str, key: str) -> str:
        kind, centre, n = OUTPUT_FIELDS[name]
        rows = self.n_points if centre == "Node" else self.n_cells
        return (f'        <Attribute Name="{name}" AttributeType="{kind}" Center="{centre}">\n'
                f'          <DataItem Dimensions="{rows} {n}" NumberType="Float" '
                f'Precision="8" Format="HDF">{self.h5_path.name}:/Function/{name}/{key}'
                "</DataItem>\n        </Attribute>\n")

    def write(self, u: Any, v: Any, t: float) -> None:
        """Append ``u`` and ``v`` (nodal values, ``(n, 3)`` arrays or Vecs) at time ``t``."""
        self.write_fields(t, {"displacement": u, "velocity": v})

    def write_fields(self, t: float, values: dict[str, Any]) -> None:
        """Append the fields at time ``t``: ``values[name]``, an array (or Vec) per field."""
        if not self.enabled:
            return
        key = repr(float(t)).replace(".", "_")
        _check_space(self.path, 8 * sum(
            OUTPUT_FIELDS[n][2] * (self.n_points if OUTPUT_FIELDS[n][1] == "Node"
                                   else self.n_cells) for n in self.fields))
        try:
            for name in self.fields:
                values_ = values[name]
                array = values_.getArray(readonly=True) if hasattr(values_, "getArray") else values_
                _, centre, n = OUTPUT_FIELDS[name]
                array = np.asarray(array).reshape(-1, n)
                order = self._order[centre]
                self.h5[f"Function/{name}/{key}"] = array if order is None else array[order]
            self.h5.flush()
        except (OSError, RuntimeError) as err:  # a full disk
            # every HDF5 object freed from now on reports the failure again: say it once
            sys.unraisablehook = _quiet_after_a_failed_write
            raise OSError(f"{self.h5_path}: {str(err).split('(')[0].strip()}") from None
        grid = self._grid(t).encode()
        with open(self.path, "r+b") as f:
            f.seek(self._end)
            f.write(grid + self.TAIL.encode())  # one write: the old end or the new one
        self._end += len(grid)

    def close(self) -> None:
        """Close the HDF5 file."""
        if self.enabled:
            self.enabled = False
            try:
                self.h5.close()
            except (OSError, RuntimeError):  # after a failed write: it said so already
                pass


def stored_order(stored: np.ndarray, points: np.ndarray) -> np.ndarray | None:
    """The vertices of ``points`` in the order of the file's ``stored`` geometry.

    A restart on another partition or rank count numbers the vertices otherwise than the run
    that wrote the file; its fields are written in the file's order so that every grid
    matches the one stored mesh. ``None``: the same order already.

    Raises:
        ValueError: if the two sets of vertices differ (another mesh).
    """
    from solver.mesh.gmsh_sources import node_grid

    points = np.asarray(points, dtype=float)
    if stored.shape == points.shape and np.array_equal(stored, points):
        return None
    scale = max(float(np.ptp(stored)) if stored.size else 1.0, 1e-300)
    keys = [np.ascontiguousarray(node_grid(c, scale)).view(np.dtype((np.void, 24))).ravel()
            for c in (stored, points)]
    order = np.argsort(keys[1])
    pos = np.clip(np.searchsorted(keys[1][order], keys[0]), 0, len(order) - 1)
    if stored.shape != points.shape or not np.all(keys[1][order][pos] == keys[0]):
        raise ValueError("the mesh of the restart differs from the one in displacement.h5")
    return order[pos]


def stored_cell_order(stored: np.ndarray, tets: np.ndarray,
                      nodes: np.ndarray | None) -> np.ndarray | None:
    """The cells of ``tets`` in the order of the file's ``stored`` topology.

    ``nodes``: the vertex order of :func:`stored_order` (``stored`` vertex ``k`` is vertex
    ``nodes[k]`` of ``tets``). ``None``: the same order already.

    Raises:
        ValueError: if the two sets of cells differ (another mesh).
    """
    if nodes is None and stored.shape == tets.shape and np.array_equal(stored, tets):
        return None
    renumber = np.arange(len(nodes) if nodes is not None else int(tets.max(initial=-1)) + 1)
    if nodes is not None:
        renumber[nodes] = np.arange(len(nodes))  # a vertex of tets -> its stored number
    keys = [np.ascontiguousarray(np.sort(c, axis=1).astype(np.int64)).view(
        np.dtype((np.void, 32))).ravel() for c in (stored, renumber[tets])]
    order = np.argsort(keys[1])
    pos = np.clip(np.searchsorted(keys[1][order], keys[0]), 0, max(len(order) - 1, 0))
    if stored.shape != tets.shape or not np.all(keys[1][order][pos] == keys[0]):
        raise ValueError("the mesh of the restart differs from the one in displacement.h5")
    return order[pos]


SPACE_MARGIN = 1 << 20
"""Free bytes the field files keep in reserve: HDF5 must never fail half-way through a write
(its objects then report the failure again and again, and the file may be left unreadable)."""


def _check_space(path: Path, nbytes: int) -> None:
    """Raise ``OSError`` (no space) before a write of ``nbytes`` could fill the disk."""
    import shutil

    free = shutil.disk_usage(path.parent).free
    if free < nbytes + SPACE_MARGIN:
        raise OSError(28, f"no space left for the fields ({free // 1024} KiB free)", str(path))


def _quiet_after_a_failed_write(unraisable: Any) -> None:
    """Drop what h5py's objects report while they are freed after a failed write.

    Once a write failed (a full disk), every HDF5 object freed later reports the same error
    through ``sys.unraisablehook``; the one ``error:`` line has said it already.
    """
    import traceback

    where = repr(getattr(unraisable, "object", "")) + "".join(
        traceback.format_tb(getattr(unraisable, "exc_traceback", None)))
    if "h5py" not in where:
        sys.__unraisablehook__(unraisable)


def write_obstacles(out: Path, surfaces: Sequence[tuple[float, int, np.ndarray, np.ndarray]]
                    ) -> Path:
    """Write obstacle surfaces and the ParaView collection ``obstacles.pvd`` of them.

    The surfaces go to ``out/obstacles/<k>_<n>.vtu``; the collection places them in time.

    Args:
        out: the run's folder.
        surfaces: ``(t, k, points, triangles)`` per obstacle ``k`` and output time ``t``.
    """
    import meshio

    folder = out / "obstacles"
    folder.mkdir(exist_ok=True)
    entries = []
    for n, (t, k, points, triangles) in enumerate(surfaces):
        name = f"obstacles/{k}_{n:05d}.vtu"
        meshio.write(out / name, meshio.Mesh(points, [("triangle", triangles)]))
        entries.append(f'    <DataSet timestep="{t!r}" part="{k}" file="{name}"/>')
    text = ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n'
            "  <Collection>\n" + "\n".join(entries) + "\n  </Collection>\n</VTKFile>\n")
    replace_file(out / "obstacles.pvd", lambda tmp: tmp.write_text(text))
    return out / "obstacles.pvd"
