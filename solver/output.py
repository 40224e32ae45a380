"""The output contract: ``summary.json``, ``steps.csv``, ``displacement.xdmf`` and probes.

* ``steps.csv``: one row per step (row 0 is the initial state), written and flushed as the run
  goes, so a run that stops early keeps every completed step.
* ``displacement.xdmf`` (+ ``.h5``): ``displacement`` and ``velocity`` as P1 fields on the
  mesh's vertices (a P2 solution is interpolated to P1 first), one grid per written step with
  the physical time as time value, appended in O(1) (:class:`VertexFieldWriter`); meshio's
  ``TimeSeriesReader`` and ParaView read it.
* ``summary.json``: written atomically at the end of a run, also when it failed.

Only rank 0 writes files; the FEM's fields are gathered there.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

from mpi4py import MPI
from petsc4py import PETSc

import dolfinx
import dolfinx.fem
import numpy as np

from solver import _compat
from solver.meshes import locate_points
from solver.parallel import on_rank0

STEP_COLUMNS = (
    "step", "t", "dt", "newton_its", "ksp_its", "kinetic", "elastic", "potential",
    "total_energy", "momentum_x", "momentum_y", "momentum_z", "com_x", "com_y", "com_z",
    "wall_s",
)  # fmt: skip
"""The fixed columns of ``steps.csv``; probe columns ``<probe>_ux, _uy, _uz`` follow, then
``cutbacks`` (how many times the step was halved before it succeeded)."""

INTEGER_COLUMNS = ("step", "newton_its", "ksp_its", "cutbacks")
"""Columns written as integers."""


class OutputError(OSError):
    """An output directory that cannot be written."""


RUN_FILES = ("summary.json", "steps.csv", "displacement.xdmf", "displacement.h5",
             "displacement.bp", "checkpoint", "obstacles.pvd", "obstacles")
"""What a run writes into its folder (and what ``--overwrite`` removes)."""


def prepare_directory(out: str | Path, comm: MPI.Comm, overwrite: bool = False,
                      keep: bool = False) -> Path:
    """Create ``out`` (on rank 0), check that it is writable and holds no other run's files.

    Args:
        out: the folder.
        comm: the communicator (the check runs on rank 0, its verdict on every rank).
        overwrite: remove the files of an earlier run (:data:`RUN_FILES`) instead of refusing.
        keep: the folder's run continues (a restart into it): its files stay.

    Raises:
        OutputError: on every rank, with a one-line message.
    """
    if not str(out).strip():
        raise OutputError("--out must name a folder, got ''")
    out = Path(out)
    on_rank0(comm, lambda: _check_directory(out, overwrite, keep))
    return out


def _check_directory(out: Path, overwrite: bool, keep: bool) -> None:
    import shutil

    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise OutputError(f"--out {str(out)!r} cannot be written: "
                          f"{err.strerror or err}") from None
    found = [name for name in RUN_FILES if (out / name).exists()]
    if not found or keep:
        return
    if not overwrite:
        raise OutputError(f"--out {str(out)!r} holds the files of an earlier run "
                          f"({', '.join(found)}): pass --overwrite to replace them, or "
                          f"--restart {str(out)!r} to continue it")
    for name in found:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


class DirectoryLock:
    """``OUT/.lock``, held with ``flock`` by rank 0 for the whole run.

    The kernel releases the lock when the process ends, also when it is killed, so a stale
    lock never blocks a later run; the file keeps the pid of its last holder.
    """

    def __init__(self, out: Path, comm: MPI.Comm):
        self._file: IO[str] | None = None
        on_rank0(comm, lambda: self._acquire(out))

    def _acquire(self, out: Path) -> None:
        import fcntl

        f = open(out / ".lock", "a+")  # closed in release()
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = f.read().strip() or "?"
            f.close()
            raise OutputError(f"{out} is in use by pid {pid} (another run writes there)") from None
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        self._file = f

    def release(self) -> None:
        """Let the next run have the folder."""
        if self._file is not None:
            self._file.close()
            self._file = None


class Probes:
    """Point values of a function at named points, gathered on every rank.

    Raises:
        MeshError: (on every rank) if a point lies outside the mesh.
    """

    def __init__(self, mesh: Any, points: Mapping[str, Sequence[float]]):
        self.names = list(points)
        self.comm = mesh.comm
        self.points = np.array([points[n] for n in self.names], dtype=np.float64).reshape(-1, 3)
        self._local, self._cells = locate_points(mesh, dict(points))

    def evaluate(self, u: Any) -> np.ndarray:
        """Return the values of ``u`` at the probes, shape ``(n_probes, 3)``, on every rank."""
        values = np.zeros((len(self.names), 3))
        if self._local:
            values[self._local] = u.eval(self.points[self._local], self._cells).reshape(-1, 3)
        return self.comm.allreduce(values, op=MPI.SUM)


def probe_columns(names: Sequence[str]) -> list[str]:
    """The ``steps.csv`` columns of the probes: ``<probe>_ux, <probe>_uy, <probe>_uz`` each."""
    return [f"{n}_u{c}" for n in names for c in "xyz"]


class StepLog:
    """``steps.csv``, one flushed row per step, on rank 0."""

    def __init__(self, path: Path, comm: MPI.Comm, extra_columns: Sequence[str],
                 rows: Sequence[dict[str, float]] = ()):
        """Open ``path`` and write the header, then ``rows`` (the steps before a restart)."""
        self.columns = [*STEP_COLUMNS, *extra_columns, "cutbacks"]
        self.rows: list[dict[str, float]] = []
        self._file: IO[str] | None = None

        def open_file() -> None:
            # header and earlier rows to a new file that replaces the old one whole: a kill
            # in between leaves the old file, never a truncated one
            def write(tmp: Path) -> None:
                with open(tmp, "w", newline="") as f:
                    writer = csv.writer(f)
                    writer.writerow(self.columns)
                    for row in rows:
                        writer.writerow([_fmt(row[c]) for c in self.columns])

            replace_file(path, write)
            self._file = open(path, "a", newline="")  # closed in close()
            self._writer = csv.writer(self._file)

        on_rank0(comm, open_file)
        self.rows.extend(rows)

    def append(self, row: dict[str, float]) -> None:
        """Record ``row`` (keys: the columns) and write it."""
        self.rows.append(row)
        if self._file is not None:
            self._writer.writerow([_fmt(row[c]) for c in self.columns])
            self._file.flush()

    def close(self) -> None:
        """Close the file."""
        if self._file is not None:
            self._file.close()
            self._file = None


def _fmt(value: float) -> str:
    if isinstance(value, int | np.integer):
        return str(int(value))
    return repr(float(value))


def parse_steps(path: str | Path) -> list[dict[str, float]]:
    """Read ``steps.csv`` back into rows (integer columns as ``int``, the others ``float``).

    A torn last line (a run killed while writing it) is dropped.

    Raises:
        ValueError: naming the file and line of a row that is not a ``steps.csv`` row.
    """
    with open(path, newline="") as f:
        lines = list(csv.reader(f))
    if not lines or "step" not in lines[0]:
        raise ValueError(f"{path}: not a steps.csv file (no header with 'step')")
    header, rows = lines[0], []
    for number, line in enumerate(lines[1:], start=2):
        try:
            if len(line) != len(header):
                raise ValueError
            rows.append({k: int(v) if k in INTEGER_COLUMNS else float(v)
                         for k, v in zip(header, line, strict=True)})
        except ValueError:
            if number == len(lines):
                break
            raise ValueError(f"{path}: line {number} is torn or not a steps.csv row") from None
    return rows


XDMF_NOTE = ("displacement and velocity are the P1 interpolants (vertex values) of the "
             "solver's degree-{degree} Lagrange fields")
"""The statement stored in the XDMF file (``<Information Name="solver">``) for P2 results."""


class FieldWriter:
    """``displacement.xdmf``: the P1 interpolants of displacement and velocity over time.

    The P1 values are gathered on rank 0 in the global numbering of the P1 dofs and written by
    a :class:`VertexFieldWriter` (mesh once, O(1) work per step, both files complete after
    every step). For P2 results the file says that it holds the P1 interpolants
    (:data:`XDMF_NOTE`), and where dolfinx has ADIOS2 (0.9) ``displacement.bp`` (VTX, readable
    by ParaView) keeps the P2 fields themselves.
    """

    def __init__(self, path: Path, V: Any, degree: int, enabled: bool = True,
                 append: bool = False):
        """Create ``path`` with the mesh, or with ``append`` continue an existing file."""
        self.enabled, self.path, self.degree = enabled, path, degree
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
            self._writer = VertexFieldWriter(path, points, cells, True, append, note)

        on_rank0(self.comm, open_writer)

    def write(self, u: Any, v: Any, t: float) -> None:
        """Write ``u`` and ``v`` at time ``t`` (interpolated to P1; P2 also to VTX)."""
        if not self.enabled:
            return
        self._u1.interpolate(u)
        self._v1.interpolate(v)
        parts = self.comm.gather([(self._first, f.x.array[: 3 * self._owned].reshape(-1, 3))
                                  for f in (self._u1, self._v1)], root=0)
        writer = self._writer

        def write_fields() -> None:
            assert parts is not None and writer is not None
            u_all, v_all = (np.concatenate([p[k][1] for p in sorted(parts, key=lambda p: p[0][0])])
                            for k in (0, 1))
            writer.write(u_all, v_all, t)

        on_rank0(self.comm, write_fields)
        if self.degree > 1:
            self._write_vtx(u, v, t)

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


def replace_file(path: Path, write: Callable[[Path], object]) -> None:
    """Write ``path`` whole through ``write(tmp)`` and a rename; no ``.tmp`` stays on failure."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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


def versions(comm: MPI.Comm) -> dict[str, Any]:
    """Return the versions of dolfinx, PETSc, MPI and Python, and the number of ranks."""
    return {
        "dolfinx": dolfinx.__version__,
        "petsc": ".".join(str(p) for p in PETSc.Sys.getVersion()),
        "mpi": MPI.Get_library_version().splitlines()[0].strip(),
        "mpi_ranks": comm.size,
        "python": sys.version.split()[0],
    }


def iteration_stats(values: list[int]) -> dict[str, Any]:
    """Return total, mean, max and the per-step list of iteration counts."""
    return {
        "total": int(sum(values)),
        "mean": float(np.mean(values)) if values else 0.0,
        "max": int(max(values)) if values else 0,
        "per_step": [int(v) for v in values],
    }


def write_summary(path: Path, summary: dict[str, Any], comm: MPI.Comm) -> None:
    """Write ``summary`` as JSON atomically (rank 0); non-finite numbers become ``null``."""

    def write() -> None:
        text = json.dumps(_finite(summary), indent=2, sort_keys=False) + "\n"
        replace_file(path, lambda tmp: tmp.write_text(text))

    on_rank0(comm, write)


def _finite(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    return obj


def format_summary(summary: dict[str, Any]) -> str:
    """Return the short human-readable block printed at the end of a run."""
    newton = summary["newton_its"]
    per_step = " ".join(str(n) for n in newton["per_step"])
    wall = summary["wall_s"]
    lines = [
        f"status      {summary['status']}",
        f"mesh        {summary['cells']} cells, {summary['dofs']} dofs, "
        f"{summary['versions']['mpi_ranks']} rank(s)",
        f"steps       {summary['steps']} of dt <= {summary['dt']:g} s (t = {summary['t']:g} of "
        f"{summary['t_end']:g} s, {summary['cutbacks']} cutbacks)",
        f"newton      {newton['total']} its, mean {newton['mean']:.2f}, max {newton['max']}"
        f"; per step: {per_step}",
        f"linear      {summary['ksp_its']['total']} its "
        f"({summary['ksp_its']['total'] / max(newton['total'], 1):.1f} per Newton it)"
        + (f", preset {solver.get('resolved_preset') or solver.get('preset')}"
           if (solver := summary.get("solver")) else ""),
        "wall time   "
        + ", ".join(f"{k} {wall[k]:.2f}s" for k in ("mesh", "compile", "assemble", "solve",
                                                     "output", "total")),
    ]
    for name, value in summary.get("probes", {}).items():
        lines.append(f"probe {name:<5} u = [{value[0]:.6g}, {value[1]:.6g}, {value[2]:.6g}] m")
    return "\n".join(lines)


class ProgressBar:
    r"""A one-line progress display on rank 0, drawn by tqdm.

    ``[#####.....]  45.0%  t = 0.225 / 0.5 s  step 27  newton 2  cutbacks 0  eta 00:03``,
    redrawn in place at most every ``interval`` seconds and closed with a newline; it draws
    nothing unless ``enabled``. The CLI enables it only when stdout is a terminal and neither
    ``--quiet`` nor ``--log`` is given (``--progress on|off`` decides otherwise).
    """

    FORMAT = ("[{bar:30}] {percentage:5.1f}%  t = {n:.4g} / {total:.4g} s  {postfix}  "
              "eta {remaining}")

    def __init__(self, t_end: float, enabled: bool, stream: Any = None, interval: float = 0.2):
        self._bar = None
        if enabled:
            from tqdm import tqdm

            self._bar = tqdm(total=t_end, file=stream if stream is not None else sys.stdout,
                             bar_format=self.FORMAT, ascii=".#", mininterval=interval,
                             dynamic_ncols=False, leave=True)

    def update(self, step: int, t: float, newton_its: int, cutbacks: int = 0) -> None:
        """Redraw for the state after ``step`` (time ``t``)."""
        if self._bar is None:
            return
        self._bar.set_postfix_str(f"step {step}  newton {newton_its}  cutbacks {cutbacks}",
                                  refresh=False)
        self._bar.update(t - self._bar.n)

    def close(self) -> None:
        """End the line."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def plot_steps(steps_csv: str | Path, png: str | Path) -> Path:
    """Plot the energies and the probe displacements of ``steps.csv`` against time to ``png``.

    Raises:
        ValueError: for a file without rows or without the ``t`` column.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = parse_steps(steps_csv)
    if not rows or "t" not in rows[0]:
        raise ValueError(f"{steps_csv}: no steps to plot")
    t = np.array([r["t"] for r in rows])
    probes = sorted({k[:-3] for k in rows[0] if re.fullmatch(r".+_u[xyz]", k)})
    fig, axes = plt.subplots(1 + bool(probes), 1, figsize=(7, 3.2 * (1 + bool(probes))),
                             sharex=True, squeeze=False)
    ax = axes[0][0]
    for key in ("kinetic", "elastic", "potential", "total_energy"):
        ax.plot(t, [r[key] for r in rows], label=key.replace("_", " "))
    ax.set_ylabel("energy (J)")
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    if probes:
        ax = axes[1][0]
        for name in probes:
            for comp in "xyz":
                ax.plot(t, [r[f"{name}_u{comp}"] for r in rows], label=f"{name} u_{comp}")
        ax.set_ylabel("displacement (m)")
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1][0].set_xlabel("t (s)")
    fig.suptitle(f"{Path(steps_csv).parent.name}: {len(rows) - 1} steps to t = {t[-1]:.4g} s")
    fig.tight_layout()
    png = Path(png)
    fig.savefig(png, dpi=100)
    plt.close(fig)
    return png


class VertexFieldWriter:
    """``displacement.xdmf`` (+ ``.h5``) of vertex fields on a fixed tetrahedral mesh.

    The mesh is stored once; each write adds the datasets ``Function/<name>/<t>`` (the time,
    ``.`` written ``_``, as dolfinx names them), flushes the HDF5 file and appends one grid to
    the XDMF file in a single write before its closing tags: O(1) work per step, and both
    files are complete after every step. With ``append`` the existing time steps are kept (a
    restart trims them first). ``note``: an ``<Information Name="solver">`` text.
    """

    FIELDS = ("displacement", "velocity")
    TAIL = "    </Grid>\n  </Domain>\n</Xdmf>\n"

    def __init__(self, path: Path, points: np.ndarray, tets: np.ndarray, enabled: bool = True,
                 append: bool = False, note: str | None = None):
        import h5py

        self.enabled, self.path, self.vtx_path = enabled, Path(path), None
        if not enabled:
            return
        self.h5_path = self.path.with_suffix(".h5")
        self.n_points, self.n_cells = len(points), len(tets)
        # a failed write (a full disk) makes every HDF5 object freed later report it again
        sys.unraisablehook = _quiet_after_a_failed_write
        _check_space(self.path, np.asarray(points).nbytes + np.asarray(tets).nbytes)
        self.h5 = h5py.File(self.h5_path, "a" if append and self.h5_path.is_file() else "w")
        if "Mesh" not in self.h5:
            self.h5["Mesh/geometry"] = np.asarray(points, dtype=np.float64)
            self.h5["Mesh/topology"] = np.asarray(tets, dtype=np.int64)
        group = self.h5.require_group(f"Function/{self.FIELDS[0]}")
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
        attributes = "".join(
            f'        <Attribute Name="{name}" AttributeType="Vector" Center="Node">\n'
            f'          <DataItem Dimensions="{self.n_points} 3" NumberType="Float" '
            f'Precision="8" Format="HDF">{self.h5_path.name}:/Function/{name}/{key}'
            "</DataItem>\n        </Attribute>\n" for name in self.FIELDS)
        return (f'      <Grid Name="t={float(t)!r}" GridType="Uniform">\n'
                f'        <xi:include xpointer="{pointer}" />\n'
                f'        <Time Value="{float(t)!r}" />\n{attributes}      </Grid>\n')

    def write(self, u: Any, v: Any, t: float) -> None:
        """Append ``u`` and ``v`` (nodal values, ``(n, 3)`` arrays or Vecs) at time ``t``."""
        if not self.enabled:
            return
        key = repr(float(t)).replace(".", "_")
        _check_space(self.path, 2 * 24 * self.n_points)
        try:
            for name, values in zip(self.FIELDS, (u, v), strict=True):
                array = values.getArray(readonly=True) if hasattr(values, "getArray") else values
                self.h5[f"Function/{name}/{key}"] = np.asarray(array).reshape(-1, 3)
            self.h5.flush()
        except (OSError, RuntimeError) as err:  # a full disk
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
