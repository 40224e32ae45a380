"""Checkpoints and restart: ``<out>/checkpoint/`` holds the state keyed by dof-node coordinates.

The state is gathered on rank 0 with the coordinates of every dof node, so a restart depends
neither on how the mesh was partitioned (which can differ from run to run) nor on the number of
ranks. ``meta.json`` is written last (atomically): it is the commit point of a checkpoint.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from solver.io.output import parse_steps, replace_file
from solver.io.xdmf import trim_xdmf
from solver.mesh.distribute import node_grid
from solver.parallel import on_rank0
from solver.physics.integrators import State

__all__ = [
    "META_KEYS",
    "Checkpoints",
    "RestartError",
    "comparable",
    "restore_outputs",
    "steps_digest",
]


class RestartError(ValueError):
    """A checkpoint that cannot continue this scene on this communicator."""


def comparable(raw: dict[str, Any]) -> dict[str, Any]:
    """The scene without the keys a restart may change (the length of the run)."""
    out = json.loads(json.dumps(raw, default=str))
    for key in ("steps", "end"):
        out.get("time", {}).pop(key, None)
    return out


def _node_keys(coords: np.ndarray, scale: float) -> np.ndarray:
    """Exact, partition-independent keys of dof nodes: coordinates on a 1e-10 * scale grid."""
    grid = node_grid(coords, scale)
    return np.ascontiguousarray(grid).view(np.dtype((np.void, 24))).ravel()


class Checkpoints:
    """``<out>/checkpoint/``: ``state<step>.npz`` and ``meta.json``.

    Args:
        out: the output folder.
        comm: the communicator of the state vectors.
        X: the dof-node coordinates (a Vec laid out like the state).
    """

    VECTORS = ("u", "v", "u_prev", "v_prev")

    def __init__(self, out: Path, comm: MPI.Comm, X: PETSc.Vec):
        self.dir = out / "checkpoint"
        self.comm = comm
        self.coords = X.getArray(readonly=True).reshape(-1, 3).copy()
        lo = comm.allreduce(float(self.coords.min()) if len(self.coords) else np.inf, op=MPI.MIN)
        hi = comm.allreduce(float(self.coords.max()) if len(self.coords) else -np.inf, op=MPI.MAX)
        self.scale = max(hi - lo, 1e-300)

    def write(self, meta: dict[str, Any], state: State) -> None:
        """Write ``state`` and then ``meta`` (with the key scale) as the step ``meta['step']``."""
        local = {k: getattr(state, k).getArray(readonly=True).reshape(-1, 3) for k in self.VECTORS}
        gathered = self.comm.gather({"coords": self.coords, **local}, root=0)
        on_rank0(self.comm, lambda: self._save(meta, gathered))

    def _save(self, meta: dict[str, Any], gathered: Any) -> None:
        self.dir.mkdir(exist_ok=True)
        meta = {**meta, "steps_sha256": steps_digest(self.dir.parent / "steps.csv",
                                                     int(meta["step"]))}
        arrays = {k: np.concatenate([g[k] for g in gathered]) for k in gathered[0]}
        name = self.dir / f"state{int(meta['step'])}.npz"
        def save(tmp: Path) -> None:
            with open(tmp, "wb") as f:
                np.savez(f, **arrays)

        replace_file(name, save)
        meta["state_sha256"] = _file_digest(name)
        text = json.dumps({**meta, "scale": self.scale}, indent=1)
        replace_file(self.dir / "meta.json", lambda tmp: tmp.write_text(text))  # commit point
        for old in self.dir.glob("state*.npz"):
            if old.name != name.name:
                old.unlink()

    def read(self, source: Path, scene_key: dict[str, Any], dofs: int,
             state: State) -> dict[str, Any]:
        """Load the checkpoint in ``source`` into ``state``; return its ``meta``.

        Raises:
            RestartError: on every rank, if there is none or it belongs to another scene
                (``scene_key``: :func:`comparable` of the scene) or mesh.
        """
        meta, data = on_rank0(self.comm, lambda: _load(source, scene_key, dofs))
        saved = _node_keys(data["coords"], meta["scale"])
        order = np.argsort(saved)
        mine = _node_keys(self.coords, meta["scale"])
        pos = np.clip(np.searchsorted(saved[order], mine), 0, len(order) - 1)
        found = bool(self.comm.allreduce(bool(np.all(saved[order][pos] == mine)), op=MPI.LAND))
        if not found:
            raise RestartError("--restart: the checkpoint's mesh nodes differ from this mesh")
        index = order[pos]
        for k in self.VECTORS:
            getattr(state, k).setArray(data[k][index].ravel())
        state.h_prev = float(meta["h_prev"])
        return meta


META_KEYS = ("step", "t", "h", "h_prev", "dofs", "scene", "stats", "scale",
             "steps_sha256", "state_sha256")
"""What ``meta.json`` must hold (the digests tie it to ``steps.csv`` and its state file)."""

_META_RULES = {
    "step": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
             "a whole number >= 0"),
    "t": (lambda v: _real(v) and v >= 0, "a finite time >= 0"),
    "h": (lambda v: _real(v) and v > 0, "a finite step > 0"),
    "h_prev": (lambda v: _real(v) and v >= 0, "a finite step >= 0"),
    "scale": (lambda v: _real(v) and v > 0, "a finite length > 0"),
    "dofs": (lambda v: isinstance(v, int) and v > 0, "a whole number > 0"),
}


def _real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and \
        bool(np.isfinite(value))


def _file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def steps_digest(path: Path, step: int) -> str:
    """SHA-256 of the header and rows ``0..step`` of ``steps.csv`` as written."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for _ in range(step + 2):
            line = f.readline()
            if not line:  # fewer rows than the step: no checkpoint of this file
                return "short"
            digest.update(line)
    return digest.hexdigest()


def _read_meta(source: Path) -> dict[str, Any]:
    meta_path = source / "checkpoint" / "meta.json"
    if not meta_path.is_file():
        raise RestartError(f"--restart {str(source)!r}: no checkpoint/meta.json there")
    try:
        meta = json.loads(meta_path.read_text())
    except (ValueError, UnicodeDecodeError) as err:
        raise RestartError(f"{meta_path}: not a checkpoint's meta.json ({err})") from None
    missing = [k for k in META_KEYS if not isinstance(meta, dict) or k not in meta]
    if missing:
        raise RestartError(f"{meta_path}: lacks {', '.join(missing)}")
    for key, (valid, what) in _META_RULES.items():
        if not valid(meta[key]):
            raise RestartError(f"{meta_path}: {key} = {meta[key]!r} must be {what}")
    return meta


def _differences(a: Any, b: Any, where: str = "") -> list[str]:
    """The dotted keys in which two scene tables differ."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [where or "the scene"]
    out = []
    for key in sorted(set(a) | set(b)):
        name = f"{where}.{key}" if where else str(key)
        if (key in a) != (key in b):  # a key or a section given on one side only
            only = a.get(key, b.get(key))
            out += [f"{name}.{k}" for k in only] if isinstance(only, dict) and only else [name]
        else:
            out += _differences(a[key], b[key], name)
    return out


def _load(source: Path, scene_key: dict[str, Any], dofs: int) -> tuple[dict[str, Any], Any]:
    meta = _read_meta(source)
    if meta["scene"] != scene_key:
        keys = ", ".join(_differences(meta["scene"], scene_key)[:4])
        raise RestartError(f"--restart: the checkpoint belongs to another scene (it differs in "
                           f"{keys}; only time.steps and time.end may change)")
    if meta["dofs"] != dofs:
        raise RestartError(f"--restart: the checkpoint has {meta['dofs']} dofs, this mesh "
                           f"{dofs}: it belongs to another mesh")
    steps = source / "steps.csv"
    if not steps.is_file():
        raise RestartError(f"--restart: {steps} is missing")
    if steps_digest(steps, int(meta["step"])) != meta["steps_sha256"]:
        raise RestartError(f"--restart: the checkpoint (step {meta['step']}) belongs to another "
                           f"run than {steps} (it was overwritten since); not continuing it")
    state = source / "checkpoint" / f"state{meta['step']}.npz"
    if not state.is_file() or _file_digest(state) != meta["state_sha256"]:
        raise RestartError(f"--restart: {state} is missing or is not the state meta.json "
                           "describes (its SHA-256 differs); not continuing it")
    try:
        with np.load(state, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as err:
        raise RestartError(f"--restart: {state} cannot be read ({err})") from None
    shapes = {k: data[k].shape if k in data else None for k in ("coords", *Checkpoints.VECTORS)}
    if any(shape != (dofs // 3, 3) for shape in shapes.values()):
        raise RestartError(f"--restart: {state} holds {shapes}, not ({dofs // 3}, 3) arrays")
    return meta, data


def restore_outputs(source: Path, out: Path, comm: MPI.Comm, step: int, t: float,
                    xdmf: bool) -> list[dict[str, float]]:
    """Return the rows of ``source/steps.csv`` up to ``step``; bring the XDMF file up to ``t``.

    The XDMF and HDF5 files are copied from ``source`` when it is another folder, then the time
    steps after ``t`` are removed (rank 0; the rows are read before ``out`` is rewritten).
    """

    def restore() -> list[dict[str, float]]:
        rows = [r for r in parse_steps(source / "steps.csv") if r["step"] <= step]
        if xdmf:
            for suffix in (".xdmf", ".h5"):
                if not (source / f"displacement{suffix}").is_file():
                    raise RestartError(f"--restart: {source / f'displacement{suffix}'} is missing")
            if source.resolve() != out.resolve():
                for suffix in (".xdmf", ".h5"):
                    shutil.copyfile(source / f"displacement{suffix}", out / f"displacement{suffix}")
            trim_xdmf(out / "displacement.xdmf", t)
        return rows

    return on_rank0(comm, restore)
