"""The meshing child's confinement (:mod:`solver.trust.confine`): what slips through still fails.

A ``.geo`` passed with ``--trust-scene`` (so past the allow-list) tries to run a program and to
write outside its folder: neither happens. A child meshing an endless loop dies with its
parent, and a SIGTERM to the solver while it meshes ends the run at once (exit 143, one line).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import ROOT, mpi_env

from solver.errors import MeshError
from solver.mesh.gmsh_sources import raw_from_spec
from solver.scene import parse_scene
from solver.trust.confine import landlock_abi
from solver.trust.policy import VOUCHED

pytestmark = pytest.mark.serial  # they start interpreters and signal them

BOX = 'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 1, 1, 1};\nPhysical Volume("body") = {1};\n'
ENDLESS = BOX + "For i In {1:1e15}\n  x = i;\nEndFor\n"


def _scene(geo: Path, tmp_path: Path, resolution: float | None = 0.5):
    mesh = {"file": str(geo)} | ({"resolution": resolution} if resolution else {})
    return parse_scene({"mesh": mesh,
                        "material": {"model": "linear", "youngs_modulus": 1e6,
                                     "poisson_ratio": 0.3, "density": 1000.0},
                        "time": {"integrator": "quasi-static", "dt": 1.0, "steps": 1}}, tmp_path)


@pytest.mark.skipif(not landlock_abi(), reason="the kernel has no Landlock")
def test_a_geo_that_slips_through_can_neither_run_a_program_nor_write_outside(monkeypatch,
                                                                              tmp_path):
    """The allow-list bypassed (as a flaw in it would): the child's confinement still holds."""
    import solver.mesh.gmsh_sources

    monkeypatch.setattr(solver.mesh.gmsh_sources, "check_geo", lambda path: None)
    owned, printed = tmp_path / "owned", tmp_path / "printed"
    geo = tmp_path / "slipped.geo"
    geo.write_text(BOX + f'SystemCall "touch {owned}";\n')
    with pytest.raises(MeshError, match="aborting system call"):
        raw_from_spec(_scene(geo, tmp_path).mesh)
    assert not owned.exists(), "SystemCall ran a program"
    geo.write_text(BOX + f'Printf("x") > "{printed}";\n')
    with pytest.raises(MeshError, match="Unable to open file"):
        raw_from_spec(_scene(geo, tmp_path).mesh)
    assert not printed.exists(), "Printf wrote outside the child's folder"
    geo.write_text(BOX)
    assert len(raw_from_spec(_scene(geo, tmp_path).mesh).tets) > 0
    # --trust-scene: the user vouches for the script, which may then run its commands
    geo.write_text(BOX + f'SystemCall "touch {owned}";\n')
    assert len(raw_from_spec(_scene(geo, tmp_path).mesh, trust=VOUCHED).tets) > 0
    assert owned.exists()


def _children(pid: int) -> list[int]:
    """The meshing children of ``pid`` (their script confines them), from ``/proc``."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (proc / "cmdline").read_bytes()
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid and b"solver.trust.geo_child" in cmdline:
            found.append(int(proc.name))
    return found


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def _meshing_child(parent: subprocess.Popen, seconds: float = 30.0) -> int:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        kids = _children(parent.pid)
        if kids:
            return kids[0]
        time.sleep(0.1)
    raise AssertionError("no meshing child started")


def _scene_file(tmp_path: Path, more: str = "") -> Path:
    """A scene whose ``.geo`` loops for ever (the allow-list passes it)."""
    geo = tmp_path / "endless.geo"
    geo.write_text(ENDLESS)
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[mesh]\nfile = "{geo}"\n[material]\nmodel = "linear"\n'
                     'youngs_modulus = 1e6\npoisson_ratio = 0.3\ndensity = 1000.0\n'
                     '[time]\nintegrator = "quasi-static"\ndt = 1.0\nsteps = 1\n' + more)
    return scene


def _start(tmp_path: Path) -> subprocess.Popen:
    """``python -m solver run`` on a scene whose ``.geo`` loops for ever."""
    scene = _scene_file(tmp_path)
    return subprocess.Popen([sys.executable, "-m", "solver", "run", str(scene), "--out",
                             str(tmp_path / "out")], cwd=ROOT, stderr=subprocess.PIPE,
                            text=True)


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (mpirun's ranks and their children too)."""
    parents: dict[int, int] = {}
    for proc in Path("/proc").iterdir():
        try:
            parents[int(proc.name)] = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
    found, todo = [], [pid]
    while todo:
        kids = [c for c, p in parents.items() if p == todo[-1]]
        todo.pop()
        found += kids
        todo += kids
    return found


def _status(pid: int, field: str) -> str:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return line.split(":", 1)[1].strip()
    raise AssertionError(f"no {field} in /proc/{pid}/status")


PATHS = {  # (command, discretization, ranks)
    "run fem": ("run", "fem", 1), "run mass-spring": ("run", "mass-spring", 1),
    "validate fem": ("validate", "fem", 1), "validate mass-spring": ("validate", "mass-spring", 1),
    "run fem, mpirun -n 2": ("run", "fem", 2), "validate fem, mpirun -n 2": ("validate", "fem", 2),
}


@pytest.mark.skipif(not landlock_abi(), reason="the kernel has no Landlock")
@pytest.mark.parametrize("path", list(PATHS))
def test_every_path_meshes_a_geo_in_a_confined_child(path, tmp_path):
    """No new privileges (Landlock's precondition, set only with it) and the CPU limit."""
    command, method, ranks = PATHS[path]
    scene = _scene_file(tmp_path, f'[discretization]\nmethod = "{method}"\n')
    cmd = [sys.executable, "-m", "solver", command, str(scene)]
    cmd += ["--out", str(tmp_path / "out")] if command == "run" else []
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **mpi_env()}, start_new_session=True)
    try:
        end, children = time.monotonic() + 60, []
        while not children and time.monotonic() < end and proc.poll() is None:
            time.sleep(0.2)
            children = [c for c in _descendants(proc.pid)
                        if b"solver.trust.geo_child" in _cmdline(c)]
        assert children, f"no meshing child started: {proc.poll()} {path}"
        for child in children:
            assert _confined(child, end), f"{path}: not under Landlock"
            limits = Path(f"/proc/{child}/limits").read_text()
            assert re.search(r"Max cpu time\s+600\s+600", limits), limits
    finally:
        # Open MPI 5 starts the ranks in process groups of their own: killed with mpirun's
        # group only, they stayed behind, orphans waiting on each other
        for pid in [proc.pid, *_descendants(proc.pid)]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        proc.communicate()


def _confined(child: int, end: float) -> bool:
    """Whether ``child`` sets no-new-privileges before ``end``.

    It does so after importing gmsh and before starting it, which takes a while on a loaded
    machine. The scene's ``.geo`` is endless, so the child lives until it is killed.
    """
    while _status(child, "NoNewPrivs") != "1" and time.monotonic() < end:
        time.sleep(0.1)
    return _status(child, "NoNewPrivs") == "1"


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return b""


def test_the_meshing_child_dies_with_its_parent(tmp_path):
    parent = _start(tmp_path)
    child = _meshing_child(parent)
    time.sleep(1.0)
    assert _alive(child), "the child meshes the endless loop"
    parent.kill()  # as a timeout or the OOM killer would
    parent.communicate()
    end = time.monotonic() + 10
    while _alive(child) and time.monotonic() < end:
        time.sleep(0.1)
    assert not _alive(child), "the meshing child outlived its parent"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_while_meshing_ends_the_run_at_once(sig, tmp_path):
    run = _start(tmp_path)
    child = _meshing_child(run)
    run.send_signal(sig)
    _, err = run.communicate(timeout=15)
    assert run.returncode == 128 + sig, err
    assert err.strip().splitlines() == [f"error: interrupted by {sig.name} while meshing"], err
    assert not _alive(child)


def test_a_geo_without_resolution_is_held_to_the_cell_limit(tmp_path):
    """Its own sizes (here ``Mesh.MeshSizeMax``) decide the cells: counted before the merge."""
    geo = tmp_path / "fine.geo"
    geo.write_text(BOX + "Mesh.MeshSizeMax = 0.2;\n")
    spec = _scene(geo, tmp_path, resolution=None).mesh
    cells = len(raw_from_spec(spec).tets)
    assert cells > 100
    with pytest.raises(MeshError, match=rf"gives {cells} cells, more than the limit of 100"):
        raw_from_spec(spec, max_cells=100)


def test_a_geo_too_fine_for_the_cell_limit_says_so(tmp_path):
    """Refused by the limit, not unreadable: the message names the resolution, not gmsh."""
    geo = tmp_path / "box.geo"
    geo.write_text(BOX)
    with pytest.raises(MeshError) as err:
        raw_from_spec(_scene(geo, tmp_path, resolution=0.01).mesh, max_cells=1000)
    assert str(err.value) == (f"{geo}: mesh.resolution gives about 6e+06 cells, more than the "
                              "limit of 1000; use a larger resolution or raise --max-cells")


def test_a_geo_meshes_under_the_limits_the_solver_already_has(tmp_path):
    """Limits are only ever lowered.

    Under ``ulimit -t``, ``-f`` and ``-v`` below the child's own (600 s, half the memory) the
    meshing child keeps the smaller ones and meshes.
    """
    from solver.trust.confine import lowered

    assert lowered((100, 200), 600) == (100, 200)
    assert lowered((-1, -1), 600) == (600, 600)  # RLIM_INFINITY is -1
    geo = tmp_path / "box.geo"
    geo.write_text(BOX)
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[mesh]\nfile = "{geo}"\nresolution = 0.5\n[material]\nmodel = "linear"\n'
                     'youngs_modulus = 1e6\npoisson_ratio = 0.3\ndensity = 1000.0\n'
                     '[time]\nintegrator = "quasi-static"\ndt = 1.0\nsteps = 1\n')
    limits = "ulimit -t 300; ulimit -f 1000000; ulimit -v 6000000"  # 6 GB < half of 24 GB
    proc = subprocess.run(["bash", "-c", f'{limits}; exec "$0" -m solver validate "$1"',
                           sys.executable, str(scene)], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "valid;" in proc.stdout


def test_an_endless_geo_is_stopped_once_its_reading_time_is_over(monkeypatch, tmp_path):
    """A script's loop runs while gmsh reads it: stopped after the reading time, not 600 s."""
    import solver.mesh.gmsh_sources

    monkeypatch.setattr(solver.mesh.gmsh_sources, "READ_TIMEOUT_S", 3.0)
    geo = tmp_path / "endless.geo"
    geo.write_text(ENDLESS)
    start = time.monotonic()
    with pytest.raises(MeshError, match=r"endless.geo: reading it took more than 3 s, before "
                                        r"any meshing \(a loop that does not end\?\)"):
        raw_from_spec(_scene(geo, tmp_path).mesh)
    assert time.monotonic() - start < 30


def _write_sphere(path: Path, rings: int) -> int:
    """A closed sphere of radius 1 with ``2 rings (rings - 1)`` triangles, as binary STL."""
    import meshio
    import numpy as np

    theta = np.linspace(0.0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, rings, endpoint=False)
    T, P = (a.ravel() for a in np.meshgrid(theta, phi, indexing="ij"))
    points = np.vstack([[0, 0, 1], np.c_[np.sin(T) * np.cos(P), np.sin(T) * np.sin(P),
                                         np.cos(T)], [0, 0, -1]])
    i, j = (a.ravel() for a in np.meshgrid(np.arange(rings - 2), np.arange(rings),
                                           indexing="ij"))

    def at(i, j):
        return 1 + i * rings + j % rings

    ring = np.arange(rings)
    triangles = np.vstack([np.c_[np.zeros(rings, int), at(0, ring), at(0, ring + 1)],
                           np.c_[np.full(rings, len(points) - 1), at(rings - 2, ring + 1),
                                 at(rings - 2, ring)],
                           np.c_[at(i, j), at(i + 1, j), at(i + 1, j + 1)],
                           np.c_[at(i, j), at(i + 1, j + 1), at(i, j + 1)]])
    meshio.write(path, meshio.Mesh(points, [("triangle", triangles)]), binary=True)
    return len(triangles)


@pytest.mark.skipif(not landlock_abi(), reason="the kernel has no Landlock")
def test_a_surface_is_meshed_in_a_confined_child_that_a_signal_stops(tmp_path):
    """A closed STL of 320 000 triangles takes gmsh many seconds: a confined child, stopped."""
    stl = tmp_path / "sphere.stl"
    assert _write_sphere(stl, 400) == 2 * 400 * 399
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[mesh]\nfile = "{stl}"\nresolution = 0.2\n[material]\nmodel = "linear"\n'
                     'youngs_modulus = 1e6\npoisson_ratio = 0.3\ndensity = 1000.0\n'
                     '[time]\nintegrator = "quasi-static"\ndt = 1.0\nsteps = 1\n')
    run = subprocess.Popen([sys.executable, "-m", "solver", "run", str(scene), "--out",
                            str(tmp_path / "out")], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        child = _meshing_child(run, 60.0)
        assert _confined(child, time.monotonic() + 30), "the surface's child is not confined"
        assert re.search(r"Max cpu time\s+600\s+600", Path(f"/proc/{child}/limits").read_text())
        run.send_signal(signal.SIGTERM)
        _, err = run.communicate(timeout=15)
    finally:
        run.kill()
    assert run.returncode == 143, err
    assert err.strip().splitlines() == ["error: interrupted by SIGTERM while meshing"], err
    assert not _alive(child)
