"""Shared fixtures. Tests run serially and under ``mpirun -n 2`` (each rank runs pytest)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mpi4py import MPI

import pytest

from solver.scene import Scene, parse_scene

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Skip tests that start their own processes when pytest itself runs under MPI."""
    if MPI.COMM_WORLD.size > 1:
        skip = pytest.mark.skip(reason="starts its own (MPI) processes; run serially")
        for item in items:
            if "serial" in item.keywords:
                item.add_marker(skip)


@pytest.fixture
def comm() -> MPI.Comm:
    return MPI.COMM_WORLD


@pytest.fixture
def shared_tmp() -> Iterator[Path]:
    """A temporary folder with the same path on every rank (created on rank 0, broadcast)."""
    comm = MPI.COMM_WORLD
    path = tempfile.mkdtemp(prefix="solver-test-") if comm.rank == 0 else None
    path = comm.bcast(path, root=0)
    yield Path(path)
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def mpi_env() -> dict[str, str]:
    """The MPI-as-root environment of ``mpi.env`` (the one place it is written)."""
    out = {}
    for line in (ROOT / "mpi.env").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def beam_scene(**sections: Any) -> dict[str, Any]:
    """A small cantilever scene as a TOML-like dict; keyword arguments replace sections."""
    data: dict[str, Any] = {
        "mesh": {"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.1},
        "material": {"model": "neo-hookean", "youngs_modulus": 5e5, "poisson_ratio": 0.35,
                     "density": 1000.0},
        "discretization": {"degree": 1, "mass": "consistent"},
        "time": {"integrator": "implicit-euler", "dt": 1.0 / 60.0, "steps": 5},
        "gravity": {"acceleration": [0.0, 0.0, -9.81]},
        "dirichlet": [{"group": "xmin"}],
        "output": {"xdmf": False, "probes": {"tip": [1.0, 0.05, 0.05]}},
    }
    for key, value in sections.items():
        if value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return data


def make_scene(**sections: Any) -> Scene:
    """:func:`beam_scene` validated into a :class:`solver.scene.Scene`."""
    return parse_scene(beam_scene(**sections), ROOT)


def make_problem(scene: Scene) -> Any:
    """The :class:`solver.problem.Problem` that the builder maps ``scene`` onto."""
    from solver import fem

    return fem.build(scene, MPI.COMM_WORLD, implicit=False, petsc_options={}).problem


def run_cli(*args: str, np: int = 1, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """Run ``python -m solver ARGS`` (under ``mpirun -n np`` if np > 1) and capture output."""
    cmd = [sys.executable, "-m", "solver", *args]
    if np > 1:
        cmd = ["mpirun", "-n", str(np), *cmd]
    env = dict(os.environ)
    env.update(mpi_env())
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env=env, cwd=ROOT, check=False
    )
