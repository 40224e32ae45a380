"""The output contract: the run folder, ``steps.csv`` and ``summary.json``.

* the run folder (``--out``): created, locked for one run, refused when it holds another
  run's files unless ``--overwrite`` (:func:`prepare_directory`, :class:`DirectoryLock`);
* ``steps.csv``: one row per step (row 0 is the initial state), written and flushed as the run
  goes, so a run that stops early keeps every completed step (:class:`StepLog`);
* ``summary.json``: written atomically at the end of a run, also when it failed
  (:func:`write_summary`).

The field files are :mod:`solver.io.xdmf`'s (and :mod:`solver.io.fields`' for the FEM), the console
:mod:`solver.io.console`'s, the plot :mod:`solver.io.plot`'s. Only rank 0 writes files.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

from mpi4py import MPI

import numpy as np

from solver.parallel import on_rank0
from solver.physics.diagnostics import ENERGY_COLUMNS

__all__ = ["INTEGER_COLUMNS", "RUN_FILES", "STEP_COLUMNS", "DirectoryLock", "OutputError",
           "StepLog", "iteration_stats", "parse_steps", "prepare_directory", "probe_columns",
           "replace_file", "versions", "write_summary"]


STEP_COLUMNS = ("step", "t", "dt", "newton_its", "ksp_its", *ENERGY_COLUMNS, "wall_s")
"""The fixed columns of ``steps.csv``: the step's, the model-wide ones
(:data:`solver.physics.diagnostics.ENERGY_COLUMNS`), its wall time; the terms' columns and the
probes' ``<probe>_ux, _uy, _uz`` follow, then ``cutbacks`` (how many times the step was halved
before it succeeded)."""


INTEGER_COLUMNS = ("step", "newton_its", "ksp_its", "cutbacks")
"""Columns written as integers."""


class OutputError(OSError):
    """An output directory that cannot be written."""


RUN_FILES = ("summary.json", "steps.csv", "displacement.xdmf", "displacement.h5",
             "displacement.bp", "checkpoint", "obstacles.pvd", "obstacles", "signals")
"""What a run writes into its folder (and what ``--overwrite`` removes).

``signals``: one byte per SIGINT or SIGTERM the run received, its number
(:func:`solver.interrupt.handling`).
"""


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


_OWN_FILES = {"checkpoint": re.compile(r"(meta\.json|state\d+\.npz)(\.tmp)?"),
              "obstacles": re.compile(r"\d+_\d{5}\.vtu")}
"""The files a run writes inside its folders ``checkpoint/`` and ``obstacles/``."""

PACKAGE = Path(__file__).resolve().parents[1]
"""The ``solver`` package's folder: no run writes into it."""

_HIDDEN = (".lock", ".write-test")
"""The run's own hidden files in ``--out``."""


def _refuse_links(out: Path) -> None:
    """Refuse a folder where a file the run writes is a symbolic link (it would be followed)."""
    names = [*RUN_FILES, *_HIDDEN, *(f"{n}.tmp" for n in RUN_FILES)]
    names += [f"{d}/{f.name}" for d in _OWN_FILES if (out / d).is_dir() and
              not (out / d).is_symlink() for f in (out / d).iterdir()]
    links = [n for n in names if (out / n).is_symlink()]
    if links:
        raise OutputError(f"--out {str(out)!r}: {', '.join(links)} is a symbolic link; a run "
                          "writes its own files there (remove the link)")


def _remove_run_files(out: Path, found: list[str]) -> None:
    """``--overwrite``: remove the run's files, and its folders only if nothing else is in them.

    Every folder is looked at before anything is removed: a refusal leaves the folder whole.
    """
    folders = [name for name in found if name in _OWN_FILES]
    for name in folders:
        others = [f.name for f in (out / name).iterdir()
                  if not _OWN_FILES[name].fullmatch(f.name)]
        if others:
            raise OutputError(f"--overwrite: {out / name} holds files no run writes "
                              f"({', '.join(sorted(others)[:3])}); not removing anything")
    for name in found:
        path = out / name
        if name not in _OWN_FILES:
            path.unlink()
            continue
        for f in path.iterdir():
            f.unlink()
        path.rmdir()


def _check_directory(out: Path, overwrite: bool, keep: bool) -> None:
    try:  # every OSError of the folder's name (too long, ...) is a bad --out
        source = [n for n in ("pyproject.toml", ".git") if (out / n).exists()]
        if source:
            raise OutputError(f"--out {str(out)!r} is a source tree (it holds {source[0]}); "
                              "choose a folder of its own for the run")
        if out.resolve().is_relative_to(PACKAGE):
            raise OutputError(f"--out {str(out)!r} is inside the solver's own package "
                              f"({PACKAGE}); choose a folder of its own for the run")
        out.mkdir(parents=True, exist_ok=True)
        _refuse_links(out)
        probe = out / f".write-test.{os.getpid()}"  # one per process: starts cannot race
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        os.close(fd)
        probe.unlink()
    except OutputError:
        raise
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
    _remove_run_files(out, found)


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

        try:
            fd = os.open(out / ".lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as err:  # a folder, a link, no permission: not a lock file
            raise OutputError(f"{out / '.lock'} cannot be the run's lock file: "
                              f"{err.strerror or err}") from None
        f = os.fdopen(fd, "a+")  # closed in release()
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = "".join(c for c in f.read(32) if c.isdigit())[:12] or "?"  # never echo it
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
        """Record ``row`` (keys: the columns) and write it.

        Raises:
            ValueError: if ``row`` has a value for a column the header does not declare (a
                column a term or the diagnostics report without declaring it).
        """
        undeclared = row.keys() - set(self.columns)
        if undeclared:
            raise ValueError(f"steps.csv: columns not in its header: {sorted(undeclared)}")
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


def replace_file(path: Path, write: Callable[[Path], object]) -> None:
    """Write ``path`` whole through ``write(tmp)`` and a rename; no ``.tmp`` stays on failure."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.unlink(missing_ok=True)  # a stale file, or a link planted there: never followed
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def versions(comm: MPI.Comm) -> dict[str, Any]:
    """Return the versions of dolfinx, PETSc, MPI and Python, and the number of ranks."""
    from petsc4py import PETSc

    import dolfinx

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
