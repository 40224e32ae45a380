"""Shared fixtures. Tests run serially and under ``mpirun -n 2`` (each rank runs pytest)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]


def mpi_env() -> dict[str, str]:
    """The MPI-as-root environment of ``mpi.env`` (the one place it is written)."""
    out = {}
    for line in (ROOT / "mpi.env").read_text().splitlines():
        if "=" in line and not line.lstrip().startswith("#"):
            key, value = line.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def _forget_the_controllers_mpi() -> None:
    """Drop the MPI singleton's variables a pytest-xdist worker inherits from its controller.

    The controller imports this file, so MPI starts there as a singleton and writes its PMIx
    server's address into the environment the workers are started with. A worker that keeps
    them joins that singleton's job, and every ``mpirun`` it starts ends at once with exit 1
    and no output. The workers are never under ``mpirun`` themselves (the suite's MPI pass
    runs without xdist), so every such variable outside ``mpi.env`` is the controller's.
    """
    if "PYTEST_XDIST_WORKER" not in os.environ:
        return
    ours = set(mpi_env())
    leaked = [k for k in os.environ if k.startswith(("OMPI_", "PMIX_", "PRTE_"))]
    for key in set(leaked) - ours:
        del os.environ[key]


_forget_the_controllers_mpi()

# MPI starts at this import, in the environment set above
from mpi4py import MPI  # noqa: E402

import pytest  # noqa: E402

from solver.scene import Scene, parse_scene  # noqa: E402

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


SCENES = ROOT / "demos" / "scenes"
sys.path.insert(0, str(ROOT / "studies"))  # the studies' shared module, study_tools


def beam_scene(**sections: Any) -> dict[str, Any]:
    """The demo cantilever (``demos/scenes/cantilever.toml``, the beam typed once), small.

    Mesh size 0.1, 5 steps, no XDMF; keyword arguments replace (``None``: remove) sections.
    """
    with open(SCENES / "cantilever.toml", "rb") as f:
        data: dict[str, Any] = tomllib.load(f)
    data["mesh"]["resolution"] = 0.1
    data["time"] = {"integrator": "implicit-euler", "dt": 1.0 / 60.0, "steps": 5}
    data["output"] = {"xdmf": False, "probes": data["output"]["probes"]}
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


def run_script(script: str, out: Path, np: int = 1, *args: str, timeout: float = 600,
               extra_env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """Run ``python SCRIPT --out OUT ARGS`` as a user does (``mpirun -n np`` if np > 1).

    ``script`` is a path relative to the repository, e.g. ``demos/cantilever.py``;
    ``extra_env`` is added to the environment.
    """
    cmd = [sys.executable, str(ROOT / script), "--out", str(out), *args]
    if np > 1:
        cmd = ["mpirun", "-n", str(np), *cmd]
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT), **(extra_env or {})}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                          cwd=ROOT, check=False)


def write_scene(path: Path, data: dict[str, Any]) -> Path:
    """Write a TOML-like dict as a TOML file (the small subset the scenes use)."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        if isinstance(v, float) and v != v:
            return "nan"
        if isinstance(v, float) and abs(v) == float("inf"):
            return "inf" if v > 0 else "-inf"
        return repr(v)

    lines = []
    for section, content in data.items():
        tables = content if isinstance(content, list) else [content]
        for table in tables:
            lines.append(f"[[{section}]]" if isinstance(content, list) else f"[{section}]")
            lines += [f"{k} = {value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_gmsh_box(path: Path, hexahedra: bool, groups: bool) -> None:
    """Write a unit-cube .msh on rank 0: hexahedra or tetrahedra, with or without groups."""
    if MPI.COMM_WORLD.rank == 0:
        import gmsh

        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.add("cube")
            gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
            gmsh.model.occ.synchronize()
            if hexahedra:
                for _, tag in gmsh.model.getEntities(1):
                    gmsh.model.mesh.setTransfiniteCurve(tag, 3)
                for dim, tag in gmsh.model.getEntities(2):
                    gmsh.model.mesh.setTransfiniteSurface(tag)
                    gmsh.model.mesh.setRecombine(dim, tag)
                gmsh.model.mesh.setTransfiniteVolume(1)
                gmsh.model.mesh.setRecombine(3, 1)
            if groups:
                gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, [1]), "body")
            else:
                gmsh.option.setNumber("Mesh.SaveAll", 1)
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", 0.5)
            gmsh.model.mesh.generate(3)
            gmsh.write(str(path))
        finally:
            gmsh.finalize()
    MPI.COMM_WORLD.barrier()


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
