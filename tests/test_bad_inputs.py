"""Bad input from a stranger: every case is one ``error:`` line naming the key, exit 2.

The table covers types, ranges, missing and unknown keys, cross-key rules, meshes (missing,
truncated, 2D, without groups, garbage, refused ``.geo`` commands), PETSc options a scene may
not set, command-line values and restart folders. Each case runs the command line in this
process (``solver.cli.main``) and checks: exit code 2, exactly one line on stderr, starting with
``error:`` and containing the expected words, no traceback, and nothing written outside the
case's own folder. A subset runs under ``mpirun -n 2`` (one line, printed once, no hang).
"""

from __future__ import annotations

import copy

from mpi4py import MPI

import pytest
from conftest import ROOT, beam_scene, run_cli, write_gmsh_box, write_scene

from solver.cli import main


def changed(**paths):
    """The test beam with ``section__key=value`` changes.

    ``section__0__key`` for arrays; a value of ``DROP`` removes the key.
    """
    data = beam_scene()
    for dotted, value in paths.items():
        *parents, key = dotted.split("__")
        target = data
        for part in parents:
            target = target[int(part)] if part.isdigit() else target.setdefault(part, {})
        if value is DROP:
            target.pop(key, None)
        else:
            target[key] = value
    return data


DROP = object()
PLANE = {"shape": "plane", "point": [0.0, 0.0, -1.0], "normal": [0.0, 0.0, 1.0]}
SPHERE = {"shape": "sphere", "center": [0.0, 0.0, -2.0], "radius": 0.5}
SCENE_CASES = {
    # types
    "E string": (changed(material__youngs_modulus="1e5"), "material.youngs_modulus must be a number"),
    "E bool": (changed(material__youngs_modulus=True), "material.youngs_modulus must be a number"),
    "E list": (changed(material__youngs_modulus=[1.0]), "material.youngs_modulus must be a number"),
    "E table": (changed(material__youngs_modulus={"a": 1}), "material.youngs_modulus"),
    "nu string": (changed(material__poisson_ratio="0.3"), "material.poisson_ratio must be a number"),
    "rho string": (changed(material__density="heavy"), "material.density must be a number"),
    "dt string": (changed(time__dt="fast"), "time.dt must be a number"),
    "steps float": (changed(time__steps=2.5), "time.steps must be an integer"),
    "steps string": (changed(time__steps="3"), "time.steps must be an integer"),
    "steps bool": (changed(time__steps=True), "time.steps must be an integer"),
    "degree float": (changed(discretization__degree=1.0), "discretization.degree must be an integer"),
    "xdmf string": (changed(output__xdmf="yes"), "output.xdmf must be true or false"),
    "every float": (changed(output__every=1.5), "output.every must be an integer"),
    "gravity scalar": (changed(gravity__acceleration=-9.81), "gravity.acceleration must be a list"),
    "gravity strings": (changed(gravity__acceleration=["0", "0", "-9.81"]), "gravity.acceleration"),
    "gravity nested": (changed(gravity__acceleration=[[0.0], [0.0], [9.8]]), "gravity.acceleration"),
    "group number": (changed(dirichlet__0__group=5), "dirichlet[0].group must be a name"),
    "group empty": (changed(dirichlet__0__group=""), "dirichlet[0].group must be a name"),
    "components nested": (changed(dirichlet__0__components=[["x"], "y"]), "dirichlet[0].components"),
    "components unknown": (changed(dirichlet__0__components=["w"]), "dirichlet[0].components"),
    "components repeated": (changed(dirichlet__0__components=["x", "x"]), "dirichlet[0].components"),
    "components empty": (changed(dirichlet__0__components=[]), "dirichlet[0].components"),
    "displacement length": (changed(dirichlet__0__displacement=[0.0, 0.0]),
                            "dirichlet[0].displacement"),
    "displacement strings": (changed(dirichlet__0__displacement=["a", "b", "c"]),
                             "dirichlet[0].displacement"),
    "mesh.file number": ({**beam_scene(), "mesh": {"file": 5}}, "mesh.file must be a file name"),
    "mesh.file table": ({**beam_scene(), "mesh": {"file": {"a": 1}}}, "mesh.file"),
    "size strings": (changed(mesh__size=["1", "1", "1"]), "mesh.size"),
    "probe point short": (changed(output__probes={"tip": [1.0, 0.0]}), "output.probes.tip"),
    "probe name": (changed(output__probes={"a-b": [1.0, 0.0, 0.0]}), "output.probes: name"),
    "probes list": (changed(output__probes=[1.0, 0.0, 0.0]), "output.probes must be a table"),
    "options list": (changed(solver__options=["snes_rtol", "1"]), "solver.options must be a table"),
    "options nested": (changed(solver__options={"snes_rtol": [1]}), "solver.options must be a table"),
    # ranges
    "E zero": (changed(material__youngs_modulus=0.0), "material.youngs_modulus must be > 0"),
    "E negative": (changed(material__youngs_modulus=-1.0), "material.youngs_modulus must be > 0"),
    "E nan": (changed(material__youngs_modulus=float("nan")), "material.youngs_modulus must be finite"),
    "E inf": (changed(material__youngs_modulus=float("inf")), "material.youngs_modulus must be finite"),
    "E lambda overflow": (changed(material__youngs_modulus=1.7e308, material__poisson_ratio=0.49),
                          "material.youngs_modulus must be at most 1e+20 in magnitude"),
    "nu half": (changed(material__poisson_ratio=0.5), "material.poisson_ratio must be in"),
    "nu minus one": (changed(material__poisson_ratio=-1.0), "material.poisson_ratio must be in"),
    "rho zero": (changed(material__density=0.0), "material.density must be > 0"),
    "dt zero": (changed(time__dt=0.0), "time.dt must be > 0"),
    "dt negative": (changed(time__dt=-0.1), "time.dt must be > 0"),
    "dt tiny": (changed(time__dt=1e-300), "time.dt must be 0 or at least 1e-100 in magnitude"),
    "steps zero": (changed(time__steps=0), "time.steps must be in"),
    "steps huge": (changed(time__steps=10**18), "time.steps must be in"),
    "end huge": (changed(time__steps=DROP, time__end=1e300, time__dt=1e-10), "at most"),
    "end not whole": (changed(time__steps=DROP, time__end=0.0105, time__dt=0.01),
                      "not a whole number of steps"),
    "end zero": (changed(time__steps=DROP, time__end=0.0), "time.end must be > 0"),
    "cutbacks": (changed(time__max_cutbacks=41), "time.max_cutbacks must be in [0, 40]"),
    "cutbacks negative": (changed(time__max_cutbacks=-1), "time.max_cutbacks must be in"),
    "tolerance zero": (changed(time__tolerance=0.0), "time.tolerance must be in (0, 1)"),
    "tolerance one": (changed(time__tolerance=1.0), "time.tolerance must be in (0, 1)"),
    "tolerance text": (changed(time__tolerance="1e-3"), "time.tolerance must be a number"),
    "tolerance explicit": (changed(time__tolerance=1e-3, time__integrator="explicit-euler",
                                   discretization__mass="lumped"),
                           'time.tolerance needs an integrator with an error estimate '
                           '(implicit-euler, bdf2), got time.integrator = "explicit-euler"'),
    "tolerance quasi-static": (changed(time__tolerance=1e-3, time__integrator="quasi-static"),
                               "time.tolerance needs an integrator with an error estimate"),
    "degree 3": (changed(discretization__degree=3), "discretization.degree must be 1 or 2"),
    "quadrature 50": (changed(discretization__quadrature_degree=50),
                      "discretization.quadrature_degree must be in [0, 12]"),
    "quadrature negative": (changed(discretization__quadrature_degree=-1),
                            "discretization.quadrature_degree"),
    "every zero": (changed(output__every=0), "output.every must be >= 1"),
    "self explicit": (changed(contact={"self": True}, discretization__mass="lumped",
                              time__integrator="explicit-euler"),
                      "contact.self needs an implicit integrator"),
    "self friction alone": (changed(contact={"self_friction": 0.3}, obstacle=[PLANE]),
                            "contact.self_friction needs contact.self = true"),
    "self not bool": (changed(contact={"self": 1}), "contact.self must be true or false"),
    "body unknown group": (changed(body=[{"group": "blob"}]),
                           "body[0].group: the mesh has no volume group 'blob'"),
    "body facet group": (changed(body=[{"group": "xmin"}]),
                         "body[0].group: the mesh has no volume group 'xmin'"),
    "body no group": (changed(body=[{"youngs_modulus": 1e5}]), "body[0].group is missing"),
    "body twice": (changed(body=[{"group": "body"}, {"group": "body"}]),
                   "body[1].group = 'body' is named by an earlier [[body]] too"),
    "body E negative": (changed(body=[{"group": "body", "youngs_modulus": -1.0}]),
                        "body[0].youngs_modulus must be > 0"),
    "body c10": (changed(body=[{"group": "body", "c10": 1.0}]),
                 "body[0].c10 does not apply to model 'neo-hookean'"),
    "body model params": (changed(body=[{"group": "body", "model": "mooney-rivlin"}]),
                          "body[0].c10 is missing"),
    "body center alone": (changed(body=[{"group": "body", "center": [0.0, 0.0, 0.0]}]),
                          "body[0].center needs body[0].angular_velocity"),
    "body mass-spring": (changed(body=[{"group": "body"}], discretization__method="mass-spring",
                                 discretization__mass="lumped"),
                         "[[body]] does not apply to discretization.method"),
    "fields unknown": (changed(output__fields=["stress"]),
                       "output.fields must be a list of distinct names among displacement"),
    "fields empty": (changed(output__fields=[]), "output.fields must be a list of distinct"),
    "fields twice": (changed(output__fields=["J", "J"]), "output.fields must be a list"),
    "fields mass-spring": (changed(discretization__method="mass-spring", discretization__mass="lumped",
                                   output__fields=["displacement", "von_mises"]),
                           "output.fields: von_mises need the FEM"),
    "size negative": (changed(mesh__size=[1.0, -0.1, 0.1]), "mesh.size must be positive"),
    "resolution zero": (changed(mesh__resolution=0.0), "mesh.resolution must be > 0"),
    "resolution tiny": (changed(mesh__resolution=1e-4), "more than the limit"),
    "ramp negative": (changed(dirichlet__0__ramp=-1.0), "dirichlet[0].ramp must be >= 0"),
    "spring damping negative": (changed(discretization__spring_damping=-1.0),
                                "discretization.spring_damping"),
    "rotation axis zero": (changed(dirichlet__0__rotation={"axis": [0, 0, 0], "center": [0, 0, 0],
                                                            "rate": 1.0}), "rotation.axis"),
    "reflect normal zero": (changed(initial={"reflect": {"point": [0, 0, 0], "normal": [0, 0, 0]}}),
                            "initial.reflect.normal must not be zero"),
    # choices
    "model unknown": (changed(material__model="rubber"), "material.model = 'rubber' is not known"),
    "integrator unknown": (changed(time__integrator="rk4"), "time.integrator = 'rk4'"),
    "method unknown": (changed(discretization__method="sph"), "discretization.method = 'sph'"),
    "mass unknown": (changed(discretization__mass="diagonal"), "discretization.mass = 'diagonal'"),
    "preset unknown": (changed(solver__preset="magic"), "solver.preset = 'magic'"),
    "generator unknown": (changed(mesh__generator="sphere"), "mesh.generator = 'sphere'"),
    # missing and unknown
    "no material": (beam_scene(material=None), "[material] is missing"),
    "no time": (beam_scene(time=None), "[time] is missing"),
    "no mesh": (beam_scene(mesh=None), "[mesh] is missing"),
    "no density": (changed(material__density=DROP), "material.density is missing"),
    "no dt": (changed(time__dt=DROP), "time.dt is missing"),
    "no steps nor end": (changed(time__steps=DROP), "exactly one of time.end and time.steps"),
    "steps and end": (changed(time__end=1.0), "exactly one of time.end and time.steps"),
    "file and generator": (changed(mesh__file="x.msh"), "mesh"),
    "no group": (changed(dirichlet__0__group=DROP), "dirichlet[0].group is missing"),
    "traction no value": ({**beam_scene(), "traction": [{"group": "xmax"}]},
                          "traction[0].value is missing"),
    "unknown section": ({**beam_scene(), "materail": {}}, "unknown section [materail]"),
    "unknown key": (changed(time__stpes=3), "unknown key time.stpes"),
    "unknown rotation key": (changed(dirichlet__0__rotation={"axis": [1, 0, 0], "center": [0, 0, 0],
                                                              "rate": 1.0, "speed": 2}),
                             "unknown key dirichlet[0].rotation.speed"),
    "dirichlet table": ({**beam_scene(), "dirichlet": {"group": "xmin"}},
                        "[dirichlet] must be an array of tables"),
    "material array": ({**beam_scene(), "material": [{"model": "linear"}]},
                       "[material] must be a table"),
    # cross-key rules
    "explicit consistent": (changed(time__integrator="explicit-euler"),
                            'needs discretization.mass = "lumped"'),
    "mass-spring P2": (changed(discretization__method="mass-spring", discretization__degree=2,
                               discretization__mass="lumped"), "degree must be 1"),
    "mass-spring solver": (changed(discretization__method="mass-spring", discretization__mass="lumped",
                                   solver={"preset": "newton-lu"}), "[solver] does not apply"),
    "damping for fem": (changed(discretization__spring_damping=1.0), "mass-spring\" method only"),
    "rotation and displacement": (changed(dirichlet__0__displacement=[0, 0, 0],
                                          dirichlet__0__rotation={"axis": [1, 0, 0],
                                                                  "center": [0, 0, 0], "rate": 1}),
                                  "either rotation or displacement"),
    "msh with resolution": ({**beam_scene(), "mesh": {"file": str(ROOT / "meshes" /
                                                                  "cantilever_h0.05.msh"),
                                                      "resolution": 0.1}},
                            "mesh.resolution is for mesh.generator, a .geo or a surface file, not a .msh"),
    # PETSc options a scene may not set
    "monitor": (changed(solver__options={"snes_monitor": "ascii:/tmp/x"}),
                "solver.options.snes_monitor is not allowed"),
    "viewer": (changed(solver__options={"ksp_view_mat": "binary:/tmp/m"}),
               "solver.options.ksp_view_mat is not allowed"),
    "python pc": (changed(solver__options={"pc_type": "python", "pc_python_type": "x.py:X"}),
                  "solver.options.pc_type = 'python' is not known"),
    "python snes": (changed(solver__options={"snes_type": "python"}), "solver.options.snes_type"),
    "options file": (changed(solver__options={"options_file": "/etc/passwd"}),
                     "solver.options.options_file is not allowed"),
    "bogus ksp": (changed(solver__options={"ksp_type": "bogus"}), "solver.options.ksp_type"),
    "max_it text": (changed(solver__options={"snes_max_it": "abc"}),
                    "solver.options.snes_max_it must be an integer"),
    "rtol text": (changed(solver__options={"snes_rtol": "tight"}),
                  "solver.options.snes_rtol must be a number"),
    "qn memory": (changed(solver__options={"snes_qn_m": "999999999"}),
                  "solver.options.snes_qn_m must be an integer from 1 to 1000"),
    "gmres restart": (changed(solver__options={"ksp_gmres_restart": "100000000"}),
                      "solver.options.ksp_gmres_restart must be an integer from 1 to 1000"),
    "bjacobi blocks": (changed(solver__options={"pc_bjacobi_blocks": "1000000"}),
                       "solver.options.pc_bjacobi_blocks must be an integer from 1 to 4096"),
    # numbers checked before any arithmetic: no overflow, no subnormal divisor
    "E 400 digits": (changed(material__youngs_modulus=10**400),
                     "material.youngs_modulus must be at most 1e+20 in magnitude, got 10000"),
    "dt huge": (changed(time__dt=1e308), "time.dt must be at most 1e+20 in magnitude"),
    "resolution subnormal": (changed(mesh__resolution=1e-310),
                             "mesh.resolution must be 0 or at least 1e-100 in magnitude"),
    "velocity huge": (changed(initial={"velocity": [1e308, 1e308, 1e308]}),
                      "initial.velocity must be at most 1e+20 in magnitude"),
    # MUMPS controls: a Fortran unit writes fort.N in the working folder (outside --out)
    "mumps stream": (changed(solver__options={"mat_mumps_icntl_2": "78"}),
                     "solver.options.mat_mumps_icntl_2 is not allowed in a scene file"),
    "mumps stdin": (changed(solver__options={"mat_mumps_icntl_1": "5"}),
                    "solver.options.mat_mumps_icntl_1 is not allowed in a scene file"),
    "mumps out of core": (changed(solver__options={"mat_mumps_icntl_22": "1"}),
                          "solver.options.mat_mumps_icntl_22 is not allowed in a scene file"),
    "mumps ordering": (changed(solver__options={"mat_mumps_icntl_7": "99"}),
                       "solver.options.mat_mumps_icntl_7 must be an integer from 0 to 7"),
    "mumps cntl": (changed(solver__options={"mat_mumps_cntl_12": "1.0"}),
                   "solver.options.mat_mumps_cntl_12 is not allowed in a scene file"),
    # contact and damping
    "zero normal": (changed(obstacle=[{**PLANE, "normal": [0.0, 0.0, 0.0]}]),
                    "obstacle[0].normal must not be zero"),
    "radius zero": (changed(obstacle=[{**SPHERE, "radius": 0.0}]),
                    "obstacle[0].radius must be > 0"),
    "radius huge": (changed(obstacle=[{**SPHERE, "radius": 1e300}]),
                    "obstacle[0].radius must be at most 1e+20 in magnitude"),
    "friction velocity tiny": (changed(obstacle=[PLANE], contact={"friction_velocity": 1e-300}),
                               "contact.friction_velocity must be 0 or at least 1e-100"),
    "radius negative": (changed(obstacle=[PLANE, {**SPHERE, "radius": -1.0}]),
                        "obstacle[1].radius must be > 0"),
    "friction negative": (changed(obstacle=[{**PLANE, "friction": -0.1}]),
                          "obstacle[0].friction must be >= 0"),
    "unknown shape": (changed(obstacle=[{**PLANE, "shape": "torus"}]),
                      "obstacle[0].shape = 'torus' is not known"),
    "plane without normal": (changed(obstacle=[{"shape": "plane", "point": [0, 0, -1.0]}]),
                             "obstacle[0].normal is missing"),
    "plane with radius": (changed(obstacle=[{**PLANE, "radius": 1.0}]),
                          'obstacle[0].radius does not apply to shape \'plane\' (it is for shape = "sphere"'),
    "obstacle not array": (changed(obstacle=PLANE), "[obstacle] must be an array of tables"),
    "distance zero": (changed(obstacle=[PLANE], contact={"distance": 0.0}),
                      "contact.distance must be > 0"),
    "distance negative": (changed(obstacle=[PLANE], contact={"distance": -1e-3}),
                          "contact.distance must be > 0"),
    "distance across the body": (changed(obstacle=[PLANE], contact={"distance": 1e9}),
                                 "contact.distance must be at most 0.1 of the mesh's "
                                 "bounding-box diagonal"),
    "self distance across the body": (changed(contact={"self": True, "distance": 1e9}),
                                      "contact.distance must be at most 0.1"),
    "stiffness negative": (changed(obstacle=[PLANE], contact={"stiffness": -1.0}),
                           "contact.stiffness must be >= 0"),
    "groups string": (changed(obstacle=[PLANE], contact={"groups": "zmin"}),
                      "contact.groups must be a list"),
    "unknown group": (changed(obstacle=[PLANE], contact={"groups": ["floor"]}),
                      "contact.groups: the mesh has no facet group 'floor'"),
    "contact alone": (changed(contact={"distance": 1e-3}), "[contact] has no effect"),
    "explicit with obstacle": (changed(obstacle=[PLANE], time__integrator="explicit-euler",
                                       discretization={"mass": "lumped"}),
                               "[[obstacle]] needs an implicit integrator"),
    "explicit with damping": (changed(damping={"mass": 1.0}, time__integrator="symplectic-euler",
                                      discretization={"mass": "lumped"}),
                              "[damping] needs an implicit integrator"),
    "damping negative": (changed(damping={"stiffness": -0.01}), "damping.stiffness must be >= 0"),
    "starts inside": (changed(obstacle=[{**PLANE, "point": [0.0, 0.0, 0.05]}]),
                      "obstacle[0] (plane): the body starts inside it"),
}


def one_error_line(capsys, code, needle, comm=MPI.COMM_SELF):
    """Exit 2 on every rank of ``comm``, no traceback, one ``error:`` line in all naming ``needle``."""
    codes, lines, printed = _on_every_rank(comm, capsys, code)
    assert codes == [2] * comm.size, f"exit {codes}: {printed}"
    assert "Traceback" not in printed, printed
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    assert needle in lines[0], f"{needle!r} not in {lines[0]!r}"


def _on_every_rank(comm, capsys, code):
    """The exit codes of every rank, the stderr lines of all together, and all they printed."""
    out, err = capsys.readouterr()
    errs = comm.allgather(err)
    return (comm.allgather(code), [line for e in errs for line in e.splitlines() if line.strip()],
            "".join(comm.allgather(out)) + "".join(errs))


def one_line_on_every_rank(comm, capsys, argv, needle):
    """``main(argv)`` exits 2 on every rank, and one line in all is printed, naming ``needle``."""
    one_error_line(capsys, main(argv), needle, comm)


def on_rank_0(comm, write):
    """Run ``write()`` on rank 0 (files in a shared folder), then wait for it everywhere."""
    if comm.rank == 0:
        write()
    comm.barrier()


@pytest.mark.parametrize("case", list(SCENE_CASES))
def test_a_bad_scene_is_one_line_in_validate_and_run(case, shared_tmp, comm, capsys):
    """Serially and under ``mpirun -n 2``: exit 2 on every rank, one line printed once."""
    data, needle = SCENE_CASES[case]
    scene = shared_tmp / "scene.toml"
    on_rank_0(comm, lambda: write_scene(scene, copy.deepcopy(data)))
    codes, lines, printed = _on_every_rank(comm, capsys, main(["validate", str(scene)]))
    assert codes == [2] * comm.size and "Traceback" not in printed, printed
    assert any(needle in line for line in lines if line.startswith("error: ")), lines
    one_line_on_every_rank(comm, capsys, ["run", str(scene), "--out", str(shared_tmp / "out")],
                           needle)
    assert sorted(p.name for p in shared_tmp.iterdir()) in (["scene.toml"],
                                                            ["out", "scene.toml"])


def text_case(name, text, needle):
    return pytest.param(text, needle, id=name)


@pytest.mark.serial
@pytest.mark.parametrize(("text", "needle"), [
    text_case("toml syntax", "[mesh\n", "invalid TOML"),
    text_case("toml deep", "a = " + "[" * 100000 + "]" * 100000 + "\n", "invalid TOML"),
    text_case("not utf-8", "\udcff", "not a UTF-8"),
    text_case("empty", "", "[mesh] is missing"),
])
def test_an_unreadable_scene_file_is_one_line(text, needle, tmp_path, capsys):
    scene = tmp_path / "scene.toml"
    if text == "\udcff":
        scene.write_bytes(b"\xff\xfe[mesh]\n")
    else:
        scene.write_text(text)
    one_error_line(capsys, main(["run", str(scene), "--out", str(tmp_path / "o")]), needle)


@pytest.mark.parametrize(("kind", "needle"), [
    ("missing", "no such file"), ("garbage", "not a gmsh .msh file"),
    ("truncated", "gmsh could not read it"), ("2d", "no 3D cells"),
    ("no groups", "no volume physical group"), ("hexahedra", "only 4-node tetrahedra"),
    ("geo syscall", "the .geo command 'SystemCall' is refused"),
    ("geo merge outside", "is not a file in the .geo's folder"),
    ("wrong suffix", "must be a .msh, .geo, .stl, .obj file"),
    ("claims 1e12 nodes", "declares 1000000000000 nodes"),
])
def test_a_bad_mesh_is_one_line(kind, needle, shared_tmp, comm, capsys):
    """Serially and under ``mpirun -n 2``."""
    if kind in ("no groups", "hexahedra"):  # written on rank 0, with its own barrier
        write_gmsh_box(shared_tmp / "m.msh", hexahedra=kind == "hexahedra",
                       groups=kind == "hexahedra")
    else:
        on_rank_0(comm, lambda: _write_bad_mesh(kind, shared_tmp))
    data = beam_scene(mesh={"file": "m.vtk" if kind == "wrong suffix" else
                            "m.geo" if kind.startswith("geo") else "m.msh"})
    if kind == "missing":
        data["mesh"]["file"] = "nowhere.msh"
    scene = shared_tmp / "scene.toml"
    on_rank_0(comm, lambda: write_scene(scene, data))
    one_line_on_every_rank(comm, capsys, ["run", str(scene), "--out", str(shared_tmp / "o")],
                           needle)
    assert not (shared_tmp / "owned").exists()


def _write_bad_mesh(kind, tmp_path):
    mesh = tmp_path / ("m.geo" if kind.startswith("geo") else "m.msh")
    reference = (ROOT / "meshes" / "cantilever_h0.05.msh").read_text()
    if kind == "garbage":
        mesh.write_text("this is not a mesh\n")
    elif kind == "truncated":
        mesh.write_text(reference[: len(reference) // 3])
    elif kind == "2d":
        mesh.write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 3 1 3\n2 1 0 3\n1\n2\n3\n"
                        "0 0 0\n1 0 0\n0 1 0\n$EndNodes\n$Elements\n1 1 1 1\n2 1 2 1\n1 1 2 3\n"
                        "$EndElements\n")
    elif kind == "geo syscall":
        mesh.write_text('SystemCall "touch owned";\n')
    elif kind == "geo merge outside":
        mesh.write_text('Merge "/etc/hostname";\n')
    elif kind == "claims 1e12 nodes":
        mesh.write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 1000000000000 1 "
                        "1000000000000\n")
    elif kind == "wrong suffix":
        mesh = tmp_path / "m.vtk"
        mesh.write_text("solid x\n")


@pytest.mark.parametrize(("args", "needle"), [
    (["--steps", "0"], "--steps must be >= 1"),
    (["--steps", str(10**30)], "--steps must be at most"),
    (["--preset", "fastest"], "--preset 'fastest' is not known"),
    (["--checkpoint-every", "-1"], "--checkpoint-every must be >= 0"),
    (["-ksp_type", "bogus"], "PETSc refused the solver options"),
    (["-snes_max_it", "abc"], "PETSc refused the solver options"),
    (["--max-cells", "10"], "more than the limit of 10"),
    (["--restart", "nowhere"], "no checkpoint/meta.json"),
    (["stray"], "unexpected argument 'stray'"),
])
def test_bad_command_line_values_are_one_line(args, needle, shared_tmp, comm, capsys):
    """Serially and under ``mpirun -n 2``."""
    scene = shared_tmp / "scene.toml"
    on_rank_0(comm, lambda: write_scene(scene, beam_scene()))
    one_line_on_every_rank(comm, capsys, ["run", str(scene), "--out", str(shared_tmp / "o"),
                                          *args], needle)


@pytest.mark.serial
def test_bad_output_folders_are_one_line(tmp_path, capsys):
    scene = write_scene(tmp_path / "scene.toml", beam_scene())
    one_error_line(capsys, main(["run", str(scene), "--out", ""]), "--out must name a folder")
    blocker = tmp_path / "file"
    blocker.write_text("")
    one_error_line(capsys, main(["run", str(scene), "--out", str(blocker / "o")]),
                   "cannot be written")
    assert main(["run", str(scene), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    capsys.readouterr()
    one_error_line(capsys, main(["run", str(scene), "--out", str(tmp_path / "o")]),
                   "holds the files of an earlier run")
    assert main(["run", str(scene), "--out", str(tmp_path / "o"), "--quiet", "--overwrite"]) == 0


@pytest.mark.serial
@pytest.mark.parametrize("damage", ["no steps.csv", "no h5", "no state", "meta lacks a key",
                                    "corrupt meta", "step of 1e-300 s", "past the end"])
def test_a_damaged_restart_folder_is_one_line(damage, tmp_path, capsys):
    import json

    scene = write_scene(tmp_path / "scene.toml", beam_scene(output={"xdmf": True}))
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--checkpoint-every", "2", "--quiet"]) == 0
    capsys.readouterr()
    meta = out / "checkpoint" / "meta.json"
    if damage == "no steps.csv":
        (out / "steps.csv").unlink()
        needle = "steps.csv is missing"
    elif damage == "no h5":
        (out / "displacement.h5").unlink()
        needle = "displacement.h5 is missing"
    elif damage == "no state":
        for f in (out / "checkpoint").glob("state*.npz"):
            f.unlink()
        needle = "is missing or is not the state meta.json describes"
    elif damage == "meta lacks a key":
        data = json.loads(meta.read_text())
        del data["h_prev"]
        meta.write_text(json.dumps(data))
        needle = "lacks h_prev"
    elif damage == "step of 1e-300 s":
        data = json.loads(meta.read_text())
        data["h"] = data["control"]["h"] = 1e-300  # it ran for ever in steps of 0
        meta.write_text(json.dumps(data))
        needle = "h = 1e-300 is not a step of this scene"
    elif damage == "past the end":
        needle = "past the end t = 0.0333333 s; give --steps more than 4"
    else:
        meta.write_text("{ not json")
        needle = "not a checkpoint's meta.json"
    steps = "2" if damage == "past the end" else "8"
    one_error_line(capsys, main(["run", str(scene), "--out", str(tmp_path / "r"), "--restart",
                                 str(out), "--steps", steps]), needle)


@pytest.mark.serial
@pytest.mark.parametrize("case", ["E zero", "monitor", "unknown key", "resolution tiny",
                                  "explicit consistent"])
def test_under_mpirun_the_line_is_printed_once(case, tmp_path):
    data, needle = SCENE_CASES[case]
    scene = write_scene(tmp_path / "scene.toml", copy.deepcopy(data))
    for command in (["validate", str(scene)], ["run", str(scene), "--out", str(tmp_path / "o")]):
        proc = run_cli(*command, np=2, timeout=120)
        lines = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert len(lines) >= 1 and sum(needle in line for line in lines) == 1, proc.stderr


@pytest.mark.serial
def test_plot_of_a_torn_steps_csv_is_one_line(tmp_path, capsys):
    (tmp_path / "steps.csv").write_text("step,t,dt\n0,0.0,0.0\n1,0.1\n2,0.2,0.1\n")
    one_error_line(capsys, main(["plot", str(tmp_path)]), "line 3 is torn")
    (tmp_path / "steps.csv").write_text("garbage\n")
    one_error_line(capsys, main(["plot", str(tmp_path)]), "not a steps.csv file")


@pytest.mark.serial
def test_a_misspelt_petsc_option_is_named_and_not_listed_as_in_effect(tmp_path, capsys):
    import json

    scene = write_scene(tmp_path / "scene.toml", beam_scene())
    out = tmp_path / "o"
    assert main(["run", str(scene), "--out", str(out), "--steps", "2", "--quiet",
                 "-snes_rtoll", "1e-8", "-snes_rtol", "1e-10"]) == 0
    err = capsys.readouterr().err
    assert "warning: PETSc did not read -elasto_snes_rtoll" in err, err
    solver = json.loads((out / "summary.json").read_text())["solver"]
    assert solver["unread_options"] == ["snes_rtoll"]
    assert "snes_rtoll" not in solver["options"] and solver["options"]["snes_rtol"] == "1e-10"
