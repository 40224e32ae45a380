"""Scenes built from parts: ``[[body]]`` with its own mesh file, placed by a transform.

Closed forms and conservation laws: two balls placed from one ``.msh`` collide under gravity
(each body's momentum changes by its contact force and weight times ``dt``, the pair forces
are equal and opposite, the bodies' momenta add up to the run's); a block brought as an
``.stl`` rests on a block from a ``.msh`` that rests on the ground (the force between them is
the upper weight, the bodies' obstacle forces add up to ``contact_force_z``); two bars placed
side by side on P2 stress by their own materials. Overlapping placements and bad keys are one
line. Runs serially and under ``mpirun -n 2``.
"""

from __future__ import annotations

import itertools
import math

from mpi4py import MPI

import meshio
import numpy as np
import pytest
from conftest import ROOT, write_scene

from solver.cli import main
from solver.physics.motion import Placement
from solver.scene import parse_scene
from solver.simulation import run

RHO, G = 1000.0, 9.81
MATERIAL = {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
            "density": RHO}


def on_rank0(make):
    if MPI.COMM_WORLD.rank == 0:
        make()
    MPI.COMM_WORLD.barrier()


def ball_msh(path, radius=0.05, h=0.025):
    """A ball of ``radius`` about the origin, meshed into ``path`` (groups surface, ball)."""
    import gmsh

    gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.occ.addSphere(0.0, 0.0, 0.0, radius)
        gmsh.model.occ.synchronize()
        for dim, name in ((2, "surface"), (3, "ball")):
            tags = [t for _, t in gmsh.model.getEntities(dim)]
            gmsh.model.setPhysicalName(dim, gmsh.model.addPhysicalGroup(dim, tags), name)
        gmsh.option.setNumber("Mesh.CharacteristicLengthMax", h)
        gmsh.model.mesh.generate(3)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


def cube_stl(path, side):
    """The 12 triangles of the cube ``[0, side]^3``."""
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)]) * side
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    meshio.write(path, meshio.Mesh(corners.astype(float), [("triangle", np.array(tris))]))


def test_a_placement_scales_and_turns_about_the_centre_then_translates():
    points = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 2.0, 2.0]])  # centre (1, 1, 1)
    placed = Placement(translate=(10.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0), angle=90.0,
                       scale=0.5).apply(points)
    # scaled about (1, 1, 1): (0.5, 0.5, 0.5), (1.5, 0.5, 0.5), (1.5, 1.5, 1.5); turned by 90
    # degrees about z through (1, 1, 1): (x, y) -> (1 - (y - 1), 1 + (x - 1)); moved by 10 in x
    expected = np.array([[11.5, 0.5, 0.5], [11.5, 1.5, 0.5], [10.5, 1.5, 1.5]])
    assert np.allclose(placed, expected, atol=1e-14)
    about_origin = Placement(axis=(0.0, 0.0, 1.0), angle=180.0, center=(0.0, 0.0, 0.0))
    assert np.allclose(about_origin.apply(points)[1], [-2.0, 0.0, 0.0], atol=1e-14)


def two_balls(folder):
    on_rank0(lambda: ball_msh(folder / "ball.msh"))
    return {
        "material": MATERIAL,
        "body": [{"name": "left", "file": str(folder / "ball.msh"),
                  "translate": [-0.06, 0.0, 0.0], "velocity": [1.0, 0.0, 0.0]},
                 {"name": "right", "file": str(folder / "ball.msh"),
                  "translate": [0.06, 0.0, 0.0], "rotate": {"axis": [0.0, 1.0, 0.0], "angle": 90.0},
                  "velocity": [-1.0, 0.0, 0.0], "youngs_modulus": 3e5, "density": 2 * RHO}],
        "time": {"integrator": "implicit-euler", "dt": 0.002, "steps": 30},
        "gravity": {"acceleration": [0.0, 0.0, -G]},
        "contact": {"distance": 1e-3, "self": True},
        "output": {"xdmf": False},
    }


def test_two_balls_placed_from_one_msh_collide_by_their_own_forces(shared_tmp):
    result = run(parse_scene(two_balls(shared_tmp), ROOT), shared_tmp / "out")
    assert result.status == "ok"
    bodies = {b["name"]: b for b in result.summary["bodies"]}
    volume = 4 / 3 * math.pi * 0.05**3
    assert bodies["left"]["volume"] == pytest.approx(volume, rel=0.05)
    assert bodies["right"]["volume"] == pytest.approx(bodies["left"]["volume"], rel=1e-12)
    assert bodies["right"]["mass"] == pytest.approx(2 * bodies["left"]["mass"], rel=1e-12)
    assert bodies["right"]["material"]["youngs_modulus"] == 3e5
    rows = result.rows
    assert rows[0]["left_com_x"] == pytest.approx(-0.06, abs=1e-3)
    assert rows[0]["right_com_x"] == pytest.approx(0.06, abs=1e-3)
    forces = max(abs(r["left_contact_force_x"]) for r in rows)
    assert forces > 10.0, "the balls collide"
    dt = result.summary["dt"]
    for prev, row in itertools.pairwise(rows):
        assert row["min_distance"] > 0
        total = row["left_momentum_x"] + row["right_momentum_x"]
        assert total == pytest.approx(row["momentum_x"], rel=1e-12, abs=1e-12)
        for c in "xyz":
            assert row[f"left_contact_force_{c}"] == pytest.approx(
                -row[f"right_contact_force_{c}"], abs=1e-9 * forces)
        for name in ("left", "right"):
            weight = -bodies[name]["mass"] * G
            for c, w in (("x", 0.0), ("z", weight)):
                change = row[f"{name}_momentum_{c}"] - prev[f"{name}_momentum_{c}"]
                assert change == pytest.approx(dt * (row[f"{name}_contact_force_{c}"] + w),
                                               abs=1e-6 * forces * dt)
    v_left = rows[-1]["left_momentum_x"] / bodies["left"]["mass"]
    v_right = rows[-1]["right_momentum_x"] / bodies["right"]["mass"]
    assert v_right - v_left > 0.5, "they fly apart"


def test_a_block_from_an_stl_rests_on_a_block_from_a_msh(shared_tmp):
    """The force between them is the upper weight; the ground carries both."""
    import gmsh

    def lower():
        gmsh.initialize()
        try:
            gmsh.option.setNumber("General.Terminal", 0)
            gmsh.model.occ.addBox(0.0, 0.0, 0.0, 0.2, 0.2, 0.1)
            gmsh.model.occ.synchronize()
            gmsh.model.setPhysicalName(3, gmsh.model.addPhysicalGroup(3, [1]), "block")
            gmsh.option.setNumber("Mesh.CharacteristicLengthMax", 0.05)
            gmsh.model.mesh.generate(3)
            gmsh.write(str(shared_tmp / "lower.msh"))
        finally:
            gmsh.finalize()
        cube_stl(shared_tmp / "upper.stl", 0.1)

    on_rank0(lower)
    scene = {
        "material": MATERIAL,
        "body": [{"name": "lower", "file": str(shared_tmp / "lower.msh")},
                 {"name": "upper", "file": str(shared_tmp / "upper.stl"), "resolution": 0.05,
                  "translate": [0.05, 0.05, 0.1005]}],
        "time": {"integrator": "implicit-euler", "dt": 0.02, "steps": 40},
        "gravity": {"acceleration": [0.0, 0.0, -G]},
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -0.001], "normal": [0.0, 0.0, 1.0]}],
        "contact": {"distance": 1e-3, "self": True},
        "damping": {"mass": 5.0},
        "output": {"xdmf": False},
    }
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    assert result.status == "ok"
    mass = {b["name"]: b["mass"] for b in result.summary["bodies"]}
    assert mass["upper"] == pytest.approx(RHO * 0.1**3, rel=1e-6)  # a float32 .stl
    assert mass["lower"] == pytest.approx(RHO * 0.2 * 0.2 * 0.1, rel=1e-9)
    for row in result.rows:
        total = row["lower_obstacle_force_z"] + row["upper_obstacle_force_z"]
        assert total == pytest.approx(row["contact_force_z"], rel=1e-12, abs=1e-12)
        assert row["upper_contact_force_z"] == pytest.approx(-row["lower_contact_force_z"],
                                                             abs=1e-9)
    last = result.rows[-1]
    assert last["upper_contact_force_z"] == pytest.approx(mass["upper"] * G, rel=2e-3)
    assert last["upper_obstacle_force_z"] == 0.0
    assert last["lower_obstacle_force_z"] == pytest.approx((mass["upper"] + mass["lower"]) * G,
                                                           rel=2e-3)


def test_bars_placed_side_by_side_on_p2_stress_by_their_own_materials(shared_tmp):
    """Two boxes 5 cm apart, stretched 1% along x: each one's reaction is ``E_i eps A``."""
    eps, E = 1e-2, {"soft": 1e6, "stiff": 3e6}
    bar = {"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.1}
    scene = {
        "material": {"model": "linear", "youngs_modulus": E["soft"], "poisson_ratio": 0.0,
                     "density": RHO},
        "body": [{"name": "soft", **bar},
                 {"name": "stiff", **bar, "translate": [0.0, 0.15, 0.0],
                  "youngs_modulus": E["stiff"]}],
        "discretization": {"degree": 2},
        "time": {"integrator": "quasi-static", "dt": 1.0, "steps": 1},
        "dirichlet": [d for n in E for d in (
            {"group": f"{n}.xmin", "components": ["x"]},
            {"group": f"{n}.ymin", "components": ["y"]},
            {"group": f"{n}.zmin", "components": ["z"]},
            {"group": f"{n}.xmax", "displacement": [eps, 0.0, 0.0], "components": ["x"]})],
        "output": {"xdmf": False},
    }
    result = run(parse_scene(scene, ROOT), shared_tmp / "out")
    for name, modulus in E.items():
        assert result.rows[-1][f"reaction_{name}.xmax_x"] == pytest.approx(
            modulus * eps * 0.01, rel=1e-9)


def _one_line(capsys, code):
    """The one ``error:`` line of a command (``validate`` adds its count of problems)."""
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert code == 2 and len(lines) == 1, (code, err, out)
    assert "Traceback" not in out + err
    return lines[0]


BOX = {"generator": "box", "size": [0.1, 0.1, 0.1], "resolution": 0.05}


def placed(*bodies, **extra):
    return {"material": MATERIAL, "body": list(bodies),
            "time": {"integrator": "implicit-euler", "dt": 0.01, "steps": 1}, **extra}


BAD = {
    "overlapping": (placed({"name": "a", **BOX}, {"name": "b", **BOX, "translate": [0.05, 0, 0]}),
                    "the bodies 'a' and 'b' overlap at the start (their surfaces intersect)"),
    "inside": (placed({"name": "big", **BOX, "size": [1.0, 1.0, 1.0], "resolution": 0.5},
                      {"name": "small", **BOX, "translate": [0.4, 0.4, 0.4]}),
               "the bodies 'big' and 'small' overlap at the start (one lies inside the other)"),
    "same name": (placed({"name": "a", **BOX}, {"name": "a", **BOX, "translate": [1, 0, 0]}),
                  "body[1].name = 'a' is the name of an earlier [[body]] too"),
    "default names": (placed({**BOX}, {**BOX, "translate": [0.05, 0, 0]}),
                      "the bodies 'body1' and 'body2' overlap"),
    "dot in name": (placed({"name": "a.b", **BOX}), "body[0].name = 'a.b' must be a letter"),
    "group and file": (placed({"group": "g", **BOX}), "body[0].group names a [mesh] volume"),
    "file and generator": (placed({"generator": "box", "file": str(ROOT / "meshes" / "ball.geo")}),
                           "body[0] needs exactly one of body[0].file and body[0].generator"),
    "mesh and parts": (placed({**BOX}, mesh={"generator": "box"}),
                       "[[body]] with their own meshes and [mesh]"),
    "mixed kinds": ({**placed({**BOX}, {"group": "body"})},
                    "either every body is a [mesh] group"),
    "translate on a group": ({**placed({"group": "body", "translate": [1.0, 0.0, 0.0]}),
                              "mesh": {"generator": "box"}},
                             "body[0].translate is for a body with its own mesh"),
    "no mesh at all": (placed(), "[mesh] is missing"),
    "missing file": (placed({"file": "nowhere.msh"}), "body[0].file: no such file"),
    "scale zero": (placed({**BOX, "scale": 0.0}), "body[0].scale must be in [1e-6, 1e6]"),
    "rotate without angle": (placed({**BOX, "rotate": {"axis": [0.0, 0.0, 1.0]}}),
                             "body[0].rotate.angle is missing"),
    "msh with resolution": (placed({"file": str(ROOT / "meshes" / "cantilever_h0.05.msh"),
                                    "resolution": 0.1}),
                            "body[0].resolution is for body[0].generator, a .geo or a surface"),
}


@pytest.mark.serial  # the command line, in this process
@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_placement_is_one_line(case, tmp_path, capsys):
    data, needle = BAD[case]
    path = write_scene(tmp_path / "scene.toml", data)
    line = _one_line(capsys, main(["validate", str(path)]))
    assert needle in line, line
    line = _one_line(capsys, main(["run", str(path), "--out", str(tmp_path / "out")]))
    assert needle in line, line
    assert not (tmp_path / "out" / "steps.csv").exists()


@pytest.mark.serial
def test_validate_prints_each_body(tmp_path, capsys):
    path = write_scene(tmp_path / "scene.toml", placed(
        {"name": "a", **BOX}, {"name": "b", **BOX, "translate": [0.2, 0.0, 0.0],
                               "density": 2 * RHO}))
    assert main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    cells = int(out.split("valid; ")[1].split()[0])
    assert f"body a: {cells // 2} cells, volume 0.001 m^3, mass 1 kg, neo-hookean" in out, out
    assert f"body b: {cells // 2} cells, volume 0.001 m^3, mass 2 kg" in out, out
    assert "groups: a, a.xmax" in out


def test_a_meshed_obstacle_is_placed_like_a_part(tmp_path):
    cube_stl(tmp_path / "cube.stl", 1.0)
    scene = parse_scene({**placed({**BOX, "translate": [0.0, 0.0, 2.0]}),
                         "obstacle": [{"shape": "mesh", "file": str(tmp_path / "cube.stl"),
                                       "scale": 2.0, "translate": [0.0, 0.0, -1.0]}]}, ROOT)
    points, _ = scene.obstacles[0].surface()
    assert np.allclose(points.min(axis=0), [-0.5, -0.5, -1.5])
    assert np.allclose(points.max(axis=0), [1.5, 1.5, 0.5])
