"""Meshed obstacles (``[[obstacle]] shape = "mesh"``) and surfaces brought as ``[mesh] file``.

Closed forms: a block resting on a triangulated plane (the plane carries its weight), a block
sliding on it (``a = g (sin - mu cos)``), a cube landing on a sphere far smaller than its
cells (it rests on it instead of passing between the vertices), a ball brought as an ``.stl``
surface (its volume). Bad surfaces are one line.
"""

from __future__ import annotations

import itertools
import math

import meshio
import numpy as np
import pytest
from conftest import ROOT, run_cli, write_scene

from solver.scene import parse_scene
from solver.simulation import run
from solver.stepsize import HOLD_STEPS

RHO, G = 1000.0, 9.81
MATERIAL = {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
            "density": RHO}


def plane_file(folder, n=8):
    """A 2 x 2 m plane ``z = -0.01`` of ``2 n^2`` triangles under the block."""
    xs = np.linspace(-1.0, 1.0, n + 1)
    X, Y = np.meshgrid(xs, xs, indexing="ij")
    pts = np.c_[X.ravel() + 0.1, Y.ravel() + 0.1, np.full(X.size, -0.01)]
    tris = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            tris += [[a, a + n + 1, a + n + 2], [a, a + n + 2, a + 1]]
    path = folder / "plane.stl"
    meshio.write(path, meshio.Mesh(pts, [("triangle", np.array(tris))]))
    return path


def sphere_file(folder, radius, center, h, name):
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addSphere(*center, radius)
        gmsh.model.occ.synchronize()
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
        gmsh.model.mesh.generate(2)
        gmsh.write(str(folder / name))
    finally:
        gmsh.finalize()
    return folder / name


def on_rank0(comm, make):
    if comm.rank == 0:
        make()
    comm.barrier()


def block(obstacle, gravity=(0.0, 0.0, -G), steps=30, **extra):
    return {"mesh": {"generator": "box", "size": [0.2, 0.2, 0.2], "resolution": 0.1},
            "material": MATERIAL,
            "time": {"integrator": "implicit-euler", "dt": 0.02, "steps": steps},
            "gravity": {"acceleration": list(gravity)},
            "obstacle": [obstacle], "contact": {"distance": 1e-3},
            "output": {"xdmf": False}, **extra}


def test_a_block_rests_on_a_meshed_plane_with_its_weight(shared_tmp, comm):
    on_rank0(comm, lambda: plane_file(shared_tmp))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "plane.stl")},
                  damping={"mass": 5.0})
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    assert result.status == "ok"
    last = result.rows[-1]
    assert last["contact_force_z"] == pytest.approx(RHO * 0.008 * G, rel=1e-4)
    assert all(r["min_distance"] > 0 for r in result.rows)
    assert (shared_tmp / "out" / "obstacles.pvd").is_file()
    contact = result.summary["contact"]  # a scene of meshed obstacles only has its settings
    assert contact["distance"] == 1e-3 and contact["stiffness"] > 0
    assert contact["min_distance"] == min(r["min_distance"] for r in result.rows)
    assert [ob["shape"] for ob in contact["obstacles"]] == ["mesh"]


@pytest.mark.parametrize("degree", [1, 2])
def test_two_stacked_blocks_rest_on_a_meshed_plane_by_one_contact(shared_tmp, comm, degree):
    """``meshes/two_blocks.geo`` (self-contact) dropped 1 cm onto the triangulated plane."""
    on_rank0(comm, lambda: plane_file(shared_tmp))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "plane.stl")}, steps=40,
                  damping={"mass": 5.0}, discretization={"degree": degree})
    scene["mesh"] = {"file": "meshes/two_blocks.geo", "resolution": 0.05}
    scene["contact"] = {**scene["contact"], "self": True}
    scene["body"] = [{"group": "lower"}, {"group": "upper"}]
    result = run(parse_scene(scene, ROOT), shared_tmp / f"out{degree}")
    assert result.status == "ok", result.summary.get("error")
    weight = RHO * G * (0.2 * 0.2 * 0.1 + 0.16 * 0.14 * 0.1)
    last = result.rows[-1]
    assert last["contact_force_z"] == pytest.approx(weight, rel=1e-3), "the plane carries both"
    assert last["upper_contact_force_z"] == pytest.approx(RHO * G * 0.16 * 0.14 * 0.1, rel=1e-3)
    assert last["self_contacts"] > 0 and all(r["min_distance"] > 0 for r in result.rows)


@pytest.mark.parametrize("mu", [0.2])
def test_a_block_slides_down_a_meshed_incline_at_g_sin_minus_mu_cos(shared_tmp, comm, mu):
    """Gravity tilted by 30 degrees against the plane's normal; the block's probe slides."""
    theta = math.pi / 6
    on_rank0(comm, lambda: plane_file(shared_tmp))
    g = [G * math.sin(theta), 0.0, -G * math.cos(theta)]
    scene = block({"shape": "mesh", "file": str(shared_tmp / "plane.stl"), "friction": mu},
                  gravity=g, steps=25)
    scene["material"] = {**MATERIAL, "youngs_modulus": 1e7}
    scene["output"] = {"xdmf": False, "probes": {"top": [0.1, 0.1, 0.2]}}
    rows = run(parse_scene(scene, ROOT), shared_tmp / "out").rows
    t = np.array([r["t"] for r in rows])
    v = np.diff([r["top_ux"] for r in rows]) / np.diff(t)
    a = np.polyfit(t[11:], v[10:], 1)[0]
    assert a == pytest.approx(G * (math.sin(theta) - mu * math.cos(theta)), rel=1e-2)


def test_a_cube_lands_on_a_sphere_smaller_than_its_cells(shared_tmp, comm):
    """A point-based contact would let the 1 cm sphere pass between the cube's vertices."""
    on_rank0(comm, lambda: sphere_file(shared_tmp, 0.01, (0.1, 0.1, -0.02), 0.004,
                                       "small.stl"))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "small.stl")}, steps=10)
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    assert result.status == "ok"
    assert all(r["min_distance"] > 0 for r in result.rows)
    assert result.rows[-1]["contact_force_z"] > 0, "the sphere holds the cube up"
    assert result.rows[-1]["com_z"] > 0.1 - 0.02, "it did not pass through"


@pytest.mark.serial
@pytest.mark.parametrize("suffix", [".stl", ".obj"])
def test_a_ball_brought_as_a_surface_has_its_volume(tmp_path, suffix):
    ball = sphere_file(tmp_path, 0.05, (0.0, 0.0, 0.0), 0.006, "ball.stl")
    if suffix == ".obj":
        m = meshio.read(ball)
        meshio.write(tmp_path / "ball.obj", meshio.Mesh(m.points, [("triangle",
                                                                    m.cells[0].data)]))
    data = {"mesh": {"file": f"ball{suffix}", "resolution": 0.01}, "material": MATERIAL,
            "time": {"dt": 0.01, "steps": 1}, "initial": {"velocity": [1.0, 0.0, 0.0]},
            "output": {"xdmf": False}}
    path = write_scene(tmp_path / "s.toml", data)
    proc = run_cli("run", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    from solver.io.output import parse_steps

    volume = parse_steps(tmp_path / "o" / "steps.csv")[0]["momentum_x"] / RHO
    # the facets of the 6 mm surface triangles, remeshed at 1 cm, cut 1.7% off the sphere
    assert volume == pytest.approx(4 / 3 * math.pi * 0.05**3, rel=0.03)
    assert volume < 4 / 3 * math.pi * 0.05**3, "a polyhedron inscribed in the sphere"


@pytest.mark.serial
def test_bad_surfaces_are_one_line(tmp_path):
    ball = sphere_file(tmp_path, 0.05, (0.0, 0.0, 0.0), 0.02, "ball.stl")
    m = meshio.read(ball)
    meshio.write(tmp_path / "open.stl", meshio.Mesh(m.points, [("triangle", m.cells[0].data[1:])]))
    other = sphere_file(tmp_path, 0.05, (0.03, 0.0, 0.0), 0.02, "other.stl")
    o = meshio.read(other)
    meshio.write(tmp_path / "twice.stl", meshio.Mesh(
        np.vstack([m.points, o.points]),
        [("triangle", np.vstack([m.cells[0].data, o.cells[0].data + len(m.points)]))]))
    (tmp_path / "garbage.stl").write_bytes(b"\x00\x01 not a surface" * 20)
    corners = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"  # four coplanar points, closed
    (tmp_path / "flat.obj").write_text(corners + "f 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    (tmp_path / "zero.obj").write_text(corners + "f 0 1 2\nf 1 2 3\n")
    (tmp_path / "huge.obj").write_text(corners + "f 1 2 99999999\n")
    cube = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * 0.05 + 0.075
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    meshio.write(tmp_path / "inner.stl", meshio.Mesh(cube.astype(float), [("triangle", np.array(
        [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]))]))
    count = 600_000  # a scan: binary STL, 50 bytes a triangle
    (tmp_path / "scan.stl").write_bytes(bytes(80) + count.to_bytes(4, "little") + bytes(50 * count))
    with open(tmp_path / "vast.stl", "wb") as f:  # sparse: no disk used
        f.truncate(300 * 2**20)
    cases = {
        ("mesh", "scan.stl"): "has 600000 triangles, more than the limit of 500000; decimate it",
        ("obstacle", "scan.stl"): "has 600000 triangles, more than the limit of 500000",
        ("mesh", "vast.stl"): "is larger than 256 MiB; decimate it to at most 500000 triangles",
        ("mesh", "open.stl"): "is not closed",
        ("mesh", "twice.stl"): "intersects itself",
        ("mesh", "garbage.stl"): "garbage.stl",
        ("mesh", "flat.obj"): "encloses no volume",
        ("mesh", "zero.obj"): "a face names a vertex it does not have (vertices are numbered 1 "
                              "to 4)",
        ("obstacle", "huge.obj"): "a face names a vertex it does not have",
        ("obstacle", "inner.stl"): "obstacle[0] lies inside the body at the start",
        ("obstacle", "missing.stl"): "obstacle[0].file: no such file",
        ("obstacle", "garbage.stl"): "obstacle[0].file: ",
    }
    for (where, name), message in cases.items():
        if where == "mesh":
            data = {"mesh": {"file": name, "resolution": 0.02}, "material": MATERIAL,
                    "time": {"dt": 0.01, "steps": 1}}
        else:
            data = block({"shape": "mesh", "file": name}, steps=1)
        path = write_scene(tmp_path / "s.toml", data)
        proc = run_cli("run", str(path), "--out", str(tmp_path / f"o_{name}"))
        assert proc.returncode == 2, (name, proc.stderr)
        assert proc.stderr.startswith("error: ") and proc.stderr.count("\n") == 1, proc.stderr
        assert message in proc.stderr, (name, proc.stderr)


@pytest.mark.serial
def test_validate_says_which_spheres_are_too_small_for_point_contact(tmp_path):
    small = block({"shape": "sphere", "center": [0.1, 0.1, -0.03], "radius": 0.01}, steps=1)
    large = block({"shape": "sphere", "center": [0.1, 0.1, -0.31], "radius": 0.3}, steps=1)
    for data, noted in ((small, True), (large, False)):
        path = write_scene(tmp_path / "s.toml", data)
        proc = run_cli("validate", str(path))
        assert proc.returncode == 0, proc.stderr
        assert ("can pass between the contact points" in proc.stdout) == noted, proc.stdout


def test_a_rising_meshed_plane_pushes_a_block_at_rest_without_passing_it(shared_tmp, comm):
    """The obstacle moves 1 cm per step towards a body at rest 1 cm away.

    The path from each step's start is checked: where no first guess of the body is safe the
    step is cut back, so the plane never tunnels through the block.
    """
    on_rank0(comm, lambda: plane_file(shared_tmp))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "plane.stl"),
                   "velocity": [0.0, 0.0, 0.5]}, gravity=(0.0, 0.0, 0.0), steps=10)
    rows = run(parse_scene(scene, ROOT), shared_tmp / "out").rows
    assert all(r["min_distance"] > 0 for r in rows)
    # the plane rose 10 cm; the block was pushed above it (its bottom 0.1 m below its centre)
    assert rows[-1]["com_z"] > 0.1 + 0.1 - 0.01 - 0.005
    assert rows[-1]["contact_force_z"] >= 0


def _refailed(rows, steps):
    """The step sizes that failed again fewer than ``steps`` steps after failing.

    A row of ``dt`` with ``c`` cutbacks failed at ``2 dt, ..., 2^c dt``.
    """
    failed_at, found = {}, []
    for k, r in enumerate(rows[1:]):
        for size in (r["dt"] * 2**j for j in range(1, int(r["cutbacks"]) + 1)):
            if size in failed_at and k - failed_at[size] < steps:
                found.append((r["t"], size))
            failed_at[size] = k
    return found


def test_a_paddle_striking_a_block_cuts_back_grows_back_and_keeps_the_output_times(shared_tmp,
                                                                                  comm):
    """A paddle turning at 8.7 rad/s strikes a block at rest: many cutbacks.

    Each step is at most twice the one before, no size fails again within the next few
    steps (no sawtooth), and the XDMF frames are at the scene's output times, every 2 dt,
    whatever the steps between them.
    """
    on_rank0(comm, lambda: paddle_file(shared_tmp))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "paddle.stl"),
                   "rotation": {"axis": [0.0, 0.0, 1.0], "center": [0.1, -0.35, 0.0],
                                "rate": 8.7}},
                  gravity=(0.0, 0.0, 0.0), steps=20)
    scene["output"] = {"every": 2}
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    rows, summary = result.rows, result.summary
    assert result.status == "ok" and summary["cutbacks"] > 10
    assert max(abs(r["contact_force_x"]) for r in rows) > 100, "the paddle struck the block"
    dts = [r["dt"] for r in rows[1:]]
    assert all(b <= 2 * a for a, b in itertools.pairwise(dts))
    assert _refailed(rows, HOLD_STEPS) == []
    assert summary["steps"] == len(dts) and summary["smallest_dt"] == min(dts) < 0.02 / 16
    with meshio.xdmf.TimeSeriesReader(str(shared_tmp / "out" / "displacement.xdmf")) as reader:
        reader.read_points_cells()
        times = [reader.read_data(k)[0] for k in range(reader.num_steps)]
    assert times == pytest.approx([0.04 * k for k in range(11)], abs=1e-12)
    assert all(r["min_distance"] > 0 for r in rows)


def test_a_block_carried_by_a_rising_plane_is_not_cut_back(shared_tmp, comm):
    """The block moves up with the plane (0.5 m/s, 1 cm per step, 1 cm below it).

    At rest it would be crossed within every step, but its own path (the predictor) is free,
    so no step is cut back (each was, when the body at rest decided), and it keeps the
    plane's speed.
    """
    on_rank0(comm, lambda: plane_file(shared_tmp))
    scene = block({"shape": "mesh", "file": str(shared_tmp / "plane.stl"),
                   "velocity": [0.0, 0.0, 0.5]}, gravity=(0.0, 0.0, 0.0), steps=8,
                  initial={"velocity": [0.0, 0.0, 0.5]})
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    assert result.rows[-1]["com_z"] == pytest.approx(0.1 + 0.5 * 8 * 0.02, rel=1e-3)
    assert all(r["min_distance"] > 0 for r in result.rows)


def test_a_meshed_obstacle_turns_about_its_axis():
    from solver.contact.obstacles import MeshObstacle

    ob = MeshObstacle("unused.stl", velocity=(0.0, 0.0, 1.0),
                      rotation=((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), math.pi / 2))
    X = np.array([[2.0, 0.0, 0.0], [1.0, 0.0, 3.0]])
    # a quarter turn about the z axis through (1, 0, 0) after 1 s, and 1 m up
    assert np.allclose(ob.positions(X, 1.0), [[1.0, 1.0, 1.0], [1.0, 0.0, 4.0]])
    assert ob.moves


def paddle_file(folder):
    """A plate 0.8 x 0.1 m in the plane x = 0.1, from y = -0.35 to y = -1.15, z in [0.05, 0.15]."""
    pts = np.array([[0.1, -0.35, 0.05], [0.1, -1.15, 0.05], [0.1, -1.15, 0.15],
                    [0.1, -0.35, 0.15]])
    meshio.write(folder / "paddle.stl", meshio.Mesh(pts, [("triangle",
                                                           np.array([[0, 1, 2], [0, 2, 3]]))]))
    return folder / "paddle.stl"


def test_a_paddle_turning_a_full_turn_per_step_does_not_pass_through_the_block(shared_tmp, comm):
    """Its path is checked in pieces of at most 22.5 degrees, not from start to end.

    A full turn per step about z through (0.1, -0.35, 0) sweeps the paddle through the block
    at rest and brings it back where it started: checked from start to end it moved not at all
    and passed through (status ok, no force). Now the step is cut back where the sweep meets
    the block: the run either strikes the block (a force) or says it cannot (not ok), and no
    gap ever closes.
    """
    on_rank0(comm, lambda: paddle_file(shared_tmp))
    dt = 0.02
    scene = block({"shape": "mesh", "file": str(shared_tmp / "paddle.stl"),
                   "rotation": {"axis": [0.0, 0.0, 1.0], "center": [0.1, -0.35, 0.0],
                                "rate": 2 * math.pi / dt}},
                  gravity=(0.0, 0.0, 0.0), steps=1)
    scene["time"]["dt"] = dt
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    struck = max(math.hypot(r["contact_force_x"], r["contact_force_y"]) for r in result.rows)
    assert result.status != "ok" or struck > 0, "the paddle passed through the block"
    assert result.summary["cutbacks"] > 0
    assert all(r["min_distance"] > 0 for r in result.rows)
