"""Scene parsing and validation: every error names its key."""

from __future__ import annotations

import pytest
from conftest import ROOT, beam_scene, make_scene

from solver.scene import (
    SceneError,
    load_scene,
    parse_scene,
    scene_problems,
    with_changes,
    with_overrides,
)
from solver.scene.records import InitialSpec


def parse(data):
    return parse_scene(data, ROOT)


def test_defaults_and_types():
    s = make_scene()
    assert s.time.steps == 5 and s.time.end == pytest.approx(5 / 60)
    assert s.discretization.quadrature_degree is None
    assert s.dirichlet[0].components == (0, 1, 2) and s.dirichlet[0].displacement == (0, 0, 0)
    assert s.traction == () and s.initial == InitialSpec()


def test_end_gives_the_number_of_steps_and_must_be_a_multiple_of_dt():
    s = make_scene(time={"integrator": "implicit-euler", "dt": 0.01, "end": 0.5})
    assert s.time.steps == 50
    with pytest.raises(SceneError, match=r"time\.end = 0\.505 is not a whole number"):
        make_scene(time={"dt": 0.01, "end": 0.505})
    with pytest.raises(SceneError, match=r"exactly one of time\.end and time\.steps"):
        make_scene(time={"dt": 0.01, "end": 0.5, "steps": 50})


def test_dirichlet_components():
    s = make_scene(dirichlet=[{"group": "xmin", "components": ["x", "z"],
                               "displacement": [0.1, -0.2]}])
    assert s.dirichlet[0].components == (0, 2)
    assert s.dirichlet[0].displacement == (0.1, 0.0, -0.2)
    with pytest.raises(SceneError, match=r"dirichlet\[0\].components"):
        make_scene(dirichlet=[{"group": "xmin", "components": ["w"]}])


@pytest.mark.parametrize(
    ("section", "value", "needle"),
    [
        ("material", {"model": "linear", "youngs_modulus": 1.0, "poisson_ratio": 0.3},
         "material.density is missing"),
        ("material", {"model": "linear", "youngs_modulus": "1e5", "poisson_ratio": 0.3,
                      "density": 1.0}, "material.youngs_modulus must be a number"),
        ("material", {"model": "linear", "youngs_modulus": 1.0, "poisson_ratio": 0.3,
                      "density": -1.0}, "material.density must be > 0"),
        ("material", {"model": "linear", "youngs_modulus": float("nan"), "poisson_ratio": 0.3,
                      "density": 1.0}, "material.youngs_modulus must be finite"),
        ("time", {"integrator": "rk4", "dt": 0.1, "steps": 1}, "time.integrator = 'rk4'"),
        ("time", {"dt": -0.1, "steps": 1}, "time.dt must be > 0"),
        ("discretization", {"degree": 3}, "discretization.degree must be 1 or 2"),
        ("discretization", {"mass": "diagonal"}, "discretization.mass = 'diagonal'"),
        ("gravity", {"acceleration": [0.0, -9.81]}, "gravity.acceleration must be a list of 3"),
        ("solver", {"preset": "magic"}, "solver.preset = 'magic' is not known"),
        ("output", {"every": 0}, "output.every must be >= 1"),
        ("mesh", {"generator": "box", "size": [1.0, -1.0, 1.0]}, "mesh.size must be positive"),
        ("mesh", {"generator": "sphere"}, "mesh.generator = 'sphere'"),
    ],
)
def test_invalid_values_name_their_key(section, value, needle):
    with pytest.raises(SceneError) as err:
        parse(beam_scene(**{section: value}))
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_unknown_sections_and_keys_are_errors():
    with pytest.raises(SceneError, match=r"unknown section \[materail\]"):
        parse({**beam_scene(), "materail": {}})
    with pytest.raises(SceneError, match=r"unknown key time\.stpes"):
        parse(beam_scene(time={"dt": 0.1, "stpes": 3}))


def test_file_errors(tmp_path):
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[mesh\n")
    with pytest.raises(SceneError, match="invalid TOML"):
        load_scene(bad)
    with pytest.raises(SceneError, match=r"mesh\.file: no such file"):
        parse(beam_scene(mesh={"file": "missing.msh"}))


def test_steps_override():
    s = with_overrides(make_scene(), 3)
    assert s.time.steps == 3
    with pytest.raises(SceneError, match="--steps must be >= 1"):
        with_overrides(s, 0)


def test_the_demo_scenes_are_valid():
    for path in sorted((ROOT / "demos" / "scenes").glob("*.toml")):
        assert load_scene(path).time.steps > 0


def test_the_documented_key_and_material_tables_are_the_code():
    import importlib.util

    spec = importlib.util.spec_from_file_location("scene_keys", ROOT / "scripts" / "scene_keys.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    for name, (page, _) in module.BLOCKS.items():
        text = page.read_text()
        assert module.replace(name, text) == text, f"{page.name}: {name} is stale: make keys"
    table = (ROOT / "docs" / "scenes.md").read_text()
    from solver.scene import SCHEMA

    for section in SCHEMA:
        for key in section.keys:
            assert f"] {key.name}` |" in table, f"{section.name}.{key.name} not documented"


def test_to_dict_round_trips_and_fills_the_defaults():
    scene = make_scene(time={"integrator": "bdf2", "dt": 0.01, "end": 0.05},
                       dirichlet=[{"group": "xmin", "components": ["z"], "displacement": [0.1]}])
    data = scene.to_dict()
    assert data["time"] == {"integrator": "bdf2", "dt": 0.01, "steps": 5, "max_cutbacks": 8}
    assert data["dirichlet"][0]["displacement"] == [0.0, 0.0, 0.1]
    assert data["discretization"]["mass"] == "consistent" and data["output"]["every"] == 1
    assert parse(data) == scene, "parse(to_dict(s)) is s"
    data["time"]["dt"] = 0.02
    assert scene.time.dt == 0.01, "to_dict returns a copy"


def test_with_changes_validates_and_updates_the_echo():
    scene = make_scene()
    changed = with_changes(scene, {"mesh.resolution": 0.025, "time.steps": 8})
    assert changed.mesh.resolution == 0.025 and changed.time.steps == 8
    assert changed.to_dict()["mesh"]["resolution"] == 0.025
    assert changed.to_dict()["time"]["steps"] == 8
    assert scene.time.steps == 5, "the original is unchanged"
    with pytest.raises(SceneError, match=r"time\.dt must be > 0"):
        with_changes(scene, {"time.dt": -1.0})
    with pytest.raises(SceneError, match=r"unknown key mesh\.resolutoin"):
        with_changes(scene, {"mesh.resolutoin": 0.1})
    ended = with_changes(scene, {"time.end": 0.5})
    assert ended.time.steps == 30, "end replaces steps"
    explicit = with_changes(scene, {"time.integrator": "explicit-euler",
                                    "discretization.mass": "lumped"})
    assert explicit.discretization.mass == "lumped"
    with pytest.raises(SceneError, match=r"needs discretization\.mass"):
        with_changes(scene, {"time.integrator": "explicit-euler"})
    assert with_changes(scene, {"dirichlet[0].group": "xmax"}).dirichlet[0].group == "xmax"
    assert with_changes(scene, {"gravity": None}).gravity is None


MOONEY = {"model": "mooney-rivlin", "c10": 2e4, "c01": 1e4, "bulk_modulus": 5e5,
          "density": 1e3}


def test_a_material_is_given_by_its_own_parameters():
    scene = make_scene(material=MOONEY)
    assert scene.material.parameters == {"c10": 2e4, "c01": 1e4, "bulk_modulus": 5e5}
    # the contact and spring rules read the small-strain E: 9 K mu / (3 K + mu), mu = 6e4
    assert scene.material.youngs_modulus == pytest.approx(9 * 5e5 * 6e4 / (3 * 5e5 + 6e4))
    assert scene.to_dict()["material"] == MOONEY


@pytest.mark.parametrize(("material", "message"), [
    ({**MOONEY, "youngs_modulus": 1e5}, "material.youngs_modulus does not apply to model "
                                        "'mooney-rivlin'"),
    ({k: v for k, v in MOONEY.items() if k != "c01"}, "material.c01 is missing (model "
                                                      "'mooney-rivlin' needs c10, c01"),
    ({**MOONEY, "c10": 0.0, "c01": 0.0}, "material.c10 + material.c01 must be > 0"),
    ({**MOONEY, "bulk_modulus": -1.0}, "material.bulk_modulus must be > 0"),
    ({"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3, "c10": 1.0,
      "density": 1.0}, "material.c10 does not apply to model 'neo-hookean'"),
])
def test_parameters_of_another_model_are_one_line(material, message):
    with pytest.raises(SceneError) as err:
        make_scene(material=material)
    assert message in str(err.value) and "\n" not in str(err.value)


def test_no_change_of_a_scene_leaves_its_echo_stale():
    import dataclasses

    scene = make_scene()
    with pytest.raises((TypeError, ValueError), match="time"):  # 3.13 TypeError, 3.11 Value
        dataclasses.replace(scene, time=None)  # a part alone cannot be replaced
    values = scene.to_dict()
    values["time"]["steps"] = 3
    changed = dataclasses.replace(scene, values=values)
    assert changed.time.steps == 3 == changed.to_dict()["time"]["steps"]
    assert with_changes(scene, {"time.steps": 4}).time.steps == 4
    assert scene.time.steps != 3, "the original is unchanged"


def test_defaults_come_from_the_schema_for_absent_sections():
    from solver.scene import SECTIONS

    scene = make_scene()
    friction_velocity = next(k.default for k in SECTIONS["contact"].keys
                             if k.name == "friction_velocity")
    assert "contact" not in scene.to_dict() and scene.contact.friction_velocity == \
        friction_velocity
    assert scene.solver.preset == next(k.default for k in SECTIONS["solver"].keys
                                       if k.name == "preset")


def test_a_bad_parameter_is_not_also_reported_missing():
    data = beam_scene(material={"model": "neo-hookean", "youngs_modulus": 1e5,
                                "poisson_ratio": 0.7, "density": 1.0})
    problems, _ = scene_problems(data, ROOT)
    assert [p for p in problems if "poisson_ratio" in p] == [
        "material.poisson_ratio must be in (-1, 0.5), got 0.7"]


def test_the_flat_sections_are_their_section_classes():
    """A flat section's keys are its typed record's fields: declared once, with their meaning."""
    import dataclasses

    from solver.scene import SECTIONS
    from solver.scene import sections as scene_types
    from solver.scene.schema import KEY, keys_of

    records = {"discretization": scene_types.Discretization, "solver": scene_types.SolverSpec,
               "contact": scene_types.ContactSpec, "damping": scene_types.DampingSpec,
               "output": scene_types.OutputSpec, "traction": scene_types.Traction}
    for section, record in records.items():
        assert SECTIONS[section].keys == keys_of(record), section
        assert [k.name for k in keys_of(record)] == [f.name for f in dataclasses.fields(record)]
        assert all(k.help for k in keys_of(record)), f"{section}: every key says what it is"
    time_keys = [k.name for k in SECTIONS["time"].keys if k.name != "end"]  # end becomes steps
    assert time_keys == [f.name for f in dataclasses.fields(scene_types.TimeSpec)]
    contact = make_scene().contact
    assert contact.friction_iterations == next(
        f.metadata[KEY].default for f in dataclasses.fields(scene_types.ContactSpec)
        if f.name == "friction_iterations"), "a default comes from the field's key"


def test_an_obstacle_is_a_union_by_its_shape_and_a_material_by_its_model():
    """Each table takes its case's keys, one line per problem.

    A key of another case names the case it is for; a missing one names its case's needs;
    while the tag itself is wrong, its case's keys are not judged.
    """
    plane = {"shape": "plane", "point": [0.0, 0.0, -1.0], "normal": [0.0, 0.0, 1.0]}
    data = beam_scene(obstacle=[
        {"shape": "sphere", "center": [0.0, 0.0, -1.0]},
        {**plane, "radius": 1.0, "file": "x.stl"},
        {**plane, "shape": "torus"},
        {"shape": "mesh", "file": "x.stl", "point": [0.0, 0.0, 0.0]},
    ], contact={"distance": 1e-3})
    data["material"] = {"model": "mooney-rivlin", "c10": 1e4, "c01": 1e3,
                        "youngs_modulus": 1e5, "density": 1.0}
    problems, _ = scene_problems(data, ROOT)
    about = {where: [p for p in problems if p.startswith(where)]
             for where in ("obstacle[0]", "obstacle[1]", "obstacle[2]", "obstacle[3]",
                           "material")}
    assert about["obstacle[0]"] == [
        "obstacle[0].radius is missing (shape 'sphere' needs center, radius)"]
    assert sorted(about["obstacle[1]"]) == [
        "obstacle[1].file does not apply to shape 'plane' (it is for shape = \"mesh\"; its "
        "keys: point, normal)",
        "obstacle[1].radius does not apply to shape 'plane' (it is for shape = \"sphere\"; "
        "its keys: point, normal)"]
    assert len(about["obstacle[2]"]) == 1 and "'torus' is not known" in about["obstacle[2]"][0]
    assert [p for p in about["obstacle[3]"] if "x.stl" not in p] == [
        "obstacle[3].point does not apply to shape 'mesh' (it is for shape = \"plane\"; its "
        "keys: file, rotation, translate, rotate, scale)"]
    assert sorted(about["material"]) == [
        "material.bulk_modulus is missing (model 'mooney-rivlin' needs c10, c01, bulk_modulus)",
        "material.youngs_modulus does not apply to model 'mooney-rivlin' (it is for model = "
        '"linear", "stvk", "neo-hookean", "stable-neo-hookean"; its keys: c10, c01, '
        "bulk_modulus)"]


def test_where_a_section_applies_is_declared_on_it_and_checked_once():
    """FEM-only and implicit-only are the sections' own declarations, shown in the key table."""
    from solver.scene import SCHEMA, key_table
    from solver.scene.rules import scope_problems
    from solver.scene.schema import Section

    assert {s.name for s in SCHEMA if s.fem_only} == {"body", "solver", "damping"}
    assert {s.name for s in SCHEMA if s.implicit_only} == {"obstacle", "damping"}
    table = key_table()
    assert "(FEM only; implicit integrators only) |" in table.split("`[damping]` |")[1]
    toy = (Section("probe", (), fem_only="why not"), Section("wall", (), array=True,
                                                             implicit_only="it is minimised"))
    values = {"probe": {}, "wall": [], "discretization": {"method": "mass-spring"},
              "time": {"integrator": "symplectic-euler"}}
    assert scope_problems(toy, values) == [
        '[probe] does not apply to discretization.method = "mass-spring": it is for the FEM '
        "(why not)",
        '[[wall]] needs an implicit integrator (it is minimised), got time.integrator = '
        '"symplectic-euler"']
    assert scope_problems(toy, {"probe": {}, "discretization": {"method": "fem"}}) == []
