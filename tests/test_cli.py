"""The command line: exit codes, one-line errors (also under mpirun), rank parity, options."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest
from conftest import ROOT, SCENES, beam_scene, run_cli, write_scene

from solver.cli import split_petsc_options
from solver.nonlinear.presets import parse_petsc_args


def bad(**changes):
    data = beam_scene()
    for dotted, v in changes.items():
        section, key = dotted.split("__")
        target = data[section][0] if isinstance(data[section], list) else data[section]
        target[key] = v
    return data


BAD_INPUTS = {
    "poisson_ratio": (bad(material__poisson_ratio=0.5), "material.poisson_ratio"),
    "youngs_modulus_zero": (bad(material__youngs_modulus=0.0), "material.youngs_modulus"),
    "youngs_modulus_negative": (bad(material__youngs_modulus=-5.0), "material.youngs_modulus"),
    "dt": (bad(time__dt=0.0), "time.dt"),
    "material": (bad(material__model="rubber"), "material.model = 'rubber'"),
    "group": (bad(dirichlet__group="left"), "no facet group 'left'; its groups are: body"),
    "mesh_file": ({**beam_scene(), "mesh": {"file": "nowhere.msh"}}, "nowhere.msh"),
}


@pytest.mark.serial
@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_a_one_line_error(tmp_path, case):
    data, needle = BAD_INPUTS[case]
    scene = write_scene(tmp_path / "bad.toml", data)
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "out"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    assert needle in lines[0], lines[0]
    assert "Traceback" not in proc.stderr


@pytest.mark.serial
@pytest.mark.parametrize("case", ["poisson_ratio", "group", "mesh_file"])
def test_bad_input_under_mpirun_neither_hangs_nor_repeats(tmp_path, case):
    data, needle = BAD_INPUTS[case]
    scene = write_scene(tmp_path / "bad.toml", data)
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "out"), np=2, timeout=120)
    assert proc.returncode != 0
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1 and needle in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.serial
@pytest.mark.parametrize(
    ("case", "needle"),
    [("hex", "only 4-node tetrahedra"), ("nogroups", "no volume physical group")],
)
def test_unusable_meshes_are_one_line_errors_on_two_ranks(tmp_path, case, needle):
    from conftest import write_gmsh_box

    mesh = tmp_path / f"{case}.msh"
    write_gmsh_box(mesh, hexahedra=case == "hex", groups=case == "hex")
    scene = write_scene(tmp_path / "s.toml", {**beam_scene(dirichlet=None),
                                              "mesh": {"file": str(mesh)}})
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "o"), np=2, timeout=120)
    errors = [line for line in proc.stderr.splitlines() if line.startswith("error: ")]
    assert proc.returncode == 2 and len(errors) == 1 and needle in errors[0], proc.stderr


@pytest.mark.serial
def test_contradictory_and_non_finite_values(tmp_path):
    for data, needle in (
        (bad(time__end=1.0), "exactly one of time.end and time.steps"),
        (bad(material__youngs_modulus=float("nan")), "material.youngs_modulus must be finite"),
        (bad(material__density=float("inf")), "material.density must be finite"),
    ):
        scene = write_scene(tmp_path / "s.toml", data)
        proc = run_cli("run", str(scene), "--out", str(tmp_path / "o"))
        assert proc.returncode == 2 and needle in proc.stderr, proc.stderr


@pytest.mark.serial
def test_missing_scene_file_and_unwritable_out(tmp_path):
    proc = run_cli("run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2 and "none.toml" in proc.stderr
    blocker = tmp_path / "file"
    blocker.write_text("")
    scene = write_scene(tmp_path / "s.toml", beam_scene())
    proc = run_cli("run", str(scene), "--out", str(blocker / "sub"))
    assert proc.returncode == 2 and "cannot be written" in proc.stderr, proc.stderr
    proc = run_cli("run", str(scene), "--out", str(tmp_path / ("x" * 300)))
    assert proc.returncode == 2 and "File name too long" in proc.stderr, proc.stderr
    (tmp_path / "locked" / ".lock").mkdir(parents=True)
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "locked"))
    assert proc.returncode == 2 and ".lock cannot be the run's lock file" in proc.stderr, \
        proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.serial
def test_one_and_two_ranks_give_the_same_summary(tmp_path):
    scene = SCENES / "reference_cantilever.toml"
    summaries = []
    for np_ in (1, 2):
        out = tmp_path / f"np{np_}"
        proc = run_cli("run", str(scene), "--out", str(out), "--steps", "8", np=np_)
        assert proc.returncode == 0, proc.stderr
        summaries.append(json.loads((out / "summary.json").read_text()))
        assert summaries[-1]["versions"]["mpi_ranks"] == np_
    one, two = summaries
    assert one["cells"] == two["cells"] and one["dofs"] == two["dofs"]
    assert one["newton_its"]["per_step"] == two["newton_its"]["per_step"]
    tip1, tip2 = np.array(one["probes"]["tip"]), np.array(two["probes"]["tip"])
    rel = np.linalg.norm(tip2 - tip1) / np.linalg.norm(tip1)
    assert rel < 1e-8, f"tip displacement differs by {rel:.2e} (relative)"
    rows = [(tmp_path / f"np{n}" / "steps.csv").read_text().splitlines() for n in (1, 2)]
    last = [dict(zip(r[0].split(","), map(float, r[-1].split(",")), strict=True)) for r in rows]
    for key in ("kinetic", "elastic", "potential", "total_energy", "com_z", "momentum_z"):
        assert last[1][key] == pytest.approx(last[0][key], rel=1e-8, abs=1e-12), key


@pytest.mark.serial
def test_petsc_options_reach_the_step_solver(tmp_path):
    scene = SCENES / "reference_cantilever.toml"
    out = tmp_path / "o"
    proc = run_cli("run", str(scene), "--out", str(out), "--steps", "2",
                   "-elasto_snes_max_it", "1", "-snes_rtol", "1e-3")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solver"]["options"]["snes_max_it"] == "1"
    assert summary["solver"]["options"]["snes_rtol"] == "1e-3"
    # one Newton iteration per attempt: steps fail with DIVERGED_MAX_IT and are cut back
    assert summary["solver"]["reasons"].get("DIVERGED_MAX_IT", 0) >= 1, summary["solver"]
    assert summary["cutbacks"] >= 1
    assert set(summary["newton_its"]["per_step"]) <= {1}
    assert proc.returncode == (0 if summary["status"] == "ok" else 1)


@pytest.mark.serial
def test_preset_on_the_command_line(tmp_path):
    scene = write_scene(tmp_path / "s.toml", beam_scene())
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "x"), "--preset", "fastest")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --preset 'fastest' is not known; choose one of auto, newton-lu, newton-cg-gamg, "
        "newton-cg-jacobi, newton-gmres-sor, lbfgs, newton-lu-reuse, newton-cg-gamg-reuse, "
        "lbfgs-reuse, lbfgs-gamg-reuse, ncg"]
    out = tmp_path / "o"
    proc = run_cli("run", str(scene), "--out", str(out), "--steps", "2", "--preset", "lbfgs",
                   "-snes_qn_m", "5")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solver"]["preset"] == "lbfgs"
    opts = summary["solver"]["options"]
    assert opts["snes_type"] == "qn" and opts["snes_qn_m"] == "5", "raw options over preset"


def test_parse_petsc_args():
    assert parse_petsc_args(["-a", "1", "-b", "-c", "-1e-3", "-d"]) == {
        "a": "1", "b": "", "c": "-1e-3", "d": ""}
    with pytest.raises(ValueError, match="unexpected argument 'x'"):
        parse_petsc_args(["x"])
    solver_opts, global_opts = split_petsc_options(["-elasto_ksp_type", "cg", "-pc_type", "gamg",
                                                    "-log_view"])
    assert solver_opts == {"ksp_type": "cg", "pc_type": "gamg"}
    assert global_opts == {"log_view": ""}


def test_root_is_the_repository():
    assert (ROOT / "pyproject.toml").is_file()


@pytest.mark.serial
def test_info_reports_versions_and_external_packages():
    proc = run_cli("info", "--json")
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    from petsc4py import PETSc

    import dolfinx

    assert report["dolfinx"] == dolfinx.__version__
    assert report["petsc"] == ".".join(str(p) for p in PETSc.Sys.getVersion())
    assert report["external_packages"]["mumps"] is True, "the default preset needs MUMPS"
    assert set(report["external_packages"]) >= {"mumps", "hypre", "hdf5"}
    assert report["presets"][0] == "auto" and "lbfgs" in report["presets"]
    text = run_cli("info")
    assert text.returncode == 0 and "mumps yes" in text.stdout and "dolfinx" in text.stdout


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_validate_reports_every_problem_at_once(tmp_path, np_):
    bad = beam_scene(
        mesh={"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.1, "colour": "red"},
        material={"model": "neo-hookean", "youngs_modulus": 5e5, "poisson_ratio": 0.7,
                  "density": 1000.0},
        time={"integrator": "leapfrog", "dt": 0.01, "steps": 3},
        dirichlet=[{"group": "left"}],
        traction=[{"group": "xmax", "value": [0.0, 0.0, "down"]}],
        output={"probes": {"tip": [5.0, 0.05, 0.05]}},
        solver={"preset": "fastest"},
    )
    bad["bogus"] = {"x": 1}
    proc = run_cli("validate", str(write_scene(tmp_path / "bad.toml", bad)), np=np_)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.strip().splitlines()
    for needle in ("unknown section [bogus]", "unknown key mesh.colour",
                   "material.poisson_ratio", "time.integrator = 'leapfrog'",
                   "traction[0].value", "solver.preset = 'fastest'",
                   "dirichlet[0]: the mesh has no facet group 'left'",
                   "output.probes: tip"):
        assert sum(needle in line for line in lines) == 1, f"{needle!r} not once in {lines}"
    assert next(line for line in lines if "problem(s)" in line).endswith(": 8 problem(s)")
    assert sum(line.startswith("error: ") for line in lines) == 8, "printed once (rank 0)"
    good = run_cli("validate", str(ROOT / "demos" / "scenes" / "cantilever.toml"), np=np_)
    assert good.returncode == 0, good.stderr
    assert "valid" in good.stdout and "groups: body, xmax, xmin" in good.stdout


@pytest.mark.serial
def test_plot_writes_a_png_and_the_progress_bar_stays_out_of_pipes(tmp_path):
    scene = write_scene(tmp_path / "s.toml", beam_scene())
    out = tmp_path / "o"
    proc = run_cli("run", str(scene), "--out", str(out), "--steps", "3",
                   "--set", "output.xdmf=true")
    assert proc.returncode == 0, proc.stderr
    # (captured as text, the bar's carriage returns read as newlines)
    assert "eta" not in proc.stdout and "[#" not in proc.stdout, "no bar without a terminal"
    forced = run_cli("run", str(scene), "--out", str(tmp_path / "p"), "--steps", "3",
                     "--progress", "on")
    assert "[###" in forced.stdout and "] 100.0%  t = 0.05 / 0.05 s" in forced.stdout, \
        forced.stdout
    plot = run_cli("plot", str(out))
    assert plot.returncode == 0, plot.stderr
    png = out / "steps.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    missing = run_cli("plot", str(tmp_path))
    assert missing.returncode == 2 and "no steps.csv" in missing.stderr
    # render checks its arguments against the run before it starts ParaView
    helped = run_cli("render", "--help")
    assert helped.returncode == 0 and "--frames" in helped.stdout, helped.stderr
    bad = {("render", str(tmp_path)): "no displacement.xdmf in",
           ("render", str(out), "--field", "stress"): "--field 'stress' is not in "
           "displacement.xdmf; it has displacement, velocity",
           ("render", str(out), "--time", "7"): "--time 7 is outside the stored times [0, 0.05]",
           ("render", str(out), "--size", "5", "5"): "--size must be two numbers of pixels"}
    for args, message in bad.items():
        proc = run_cli(*args)
        assert proc.returncode == 2, (args, proc.stderr)
        assert proc.stderr.startswith(f"error: {message}") and proc.stderr.count("\n") == 1, \
            proc.stderr


@pytest.mark.serial
def test_form_compilation_does_not_flood_the_terminal(tmp_path):
    import os

    # a Young's modulus never used before: its forms are compiled (FFCx JIT) in this run
    E = 1.0e6 + os.getpid() + 0.123
    scene = write_scene(tmp_path / "s.toml", beam_scene(
        material={"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": 0.3,
                  "density": 1000.0}))
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "o"), "--steps", "1")
    assert proc.returncode == 0, proc.stderr
    assert "INFO:" not in proc.stderr and "build_ext" not in proc.stderr, proc.stderr[:500]


@pytest.mark.serial
def test_a_scene_meshed_from_a_geo_source_runs_on_one_and_two_ranks(tmp_path):
    scene = ROOT / "demos" / "scenes" / "cook.toml"
    corners = []
    for np_ in (1, 2):
        out = tmp_path / f"np{np_}"
        proc = run_cli("run", str(scene), "--out", str(out), "--steps", "2", np=np_)
        assert proc.returncode == 0, proc.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] == "ok" and summary["cells"] == 1343
        assert summary["scene"]["mesh"]["file"].endswith("meshes/cook.geo")
        corners.append(np.array(summary["probes"]["corner"]))
    assert corners[0][1] > 1e-3, "the sheared corner moved up"
    assert np.allclose(corners[0], corners[1], rtol=1e-8, atol=1e-12), "1 and 2 ranks agree"


@pytest.mark.serial
def test_steps_override_a_scene_named_by_a_relative_path_with_a_relative_mesh(tmp_path):
    """--steps re-validates the scene: its mesh path is not joined to the scene folder twice."""
    proc = run_cli("run", "demos/scenes/cook.toml", "--out", str(tmp_path / "o"), "--steps",
                   "1")  # from the project root, as the README's commands run
    assert proc.returncode == 0, proc.stderr
    assert "demos/scenes/demos" not in proc.stderr


@pytest.mark.serial
def test_the_summary_echoes_the_scene_that_ran(tmp_path):
    scene = write_scene(tmp_path / "s.toml", beam_scene())
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "o"), "--steps", "3",
                   "--preset", "lbfgs")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["scene"]["time"]["steps"] == 3, "not the file's 5"
    assert summary["scene"]["solver"]["preset"] == "lbfgs"
    assert summary["scene"]["mesh"]["resolution"] == 0.1


@pytest.mark.serial
def test_a_geo_that_runs_a_command_is_refused_unless_trusted(tmp_path):
    marker = tmp_path / "owned"
    geo = tmp_path / "evil.geo"
    geo.write_text((ROOT / "meshes" / "beam.geo").read_text()
                   + f'SystemCall "touch {marker}";\n')
    scene = write_scene(tmp_path / "s.toml", beam_scene(mesh={"file": "evil.geo",
                                                              "resolution": 0.1}))
    for command in (["validate", str(scene)], ["run", str(scene), "--out", str(tmp_path / "o")]):
        proc = run_cli(*command)
        assert proc.returncode == 2 and "--trust-scene" in proc.stderr, proc.stderr
        assert "Traceback" not in proc.stderr and not marker.exists(), "nothing ran"
    trusted = run_cli("run", str(scene), "--out", str(tmp_path / "t"), "--steps", "1",
                      "--trust-scene")
    assert trusted.returncode == 0, trusted.stderr
    assert marker.exists(), "the user vouched for the scene"


@pytest.mark.serial
def test_a_reader_that_goes_away_does_not_end_the_run(tmp_path):
    """``run --log | head -1``: the pipe closes after the first line; the run still finishes.

    (PETSc's handler turned the SIGPIPE into MPI_Abort: exit 59, no summary.json.)
    """
    import json
    import subprocess
    import sys

    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-m", "solver", "run",
                             str(ROOT / "demos" / "scenes" / "drop.toml"), "--out", str(out),
                             "--steps", "20", "--log"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    assert proc.stdout is not None
    assert proc.stdout.readline().startswith(b"step")
    proc.stdout.close()  # as head does
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err.decode()
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"


@pytest.mark.serial
def test_a_mumps_option_of_a_scene_reaches_mumps(tmp_path):
    """``mat_mumps_*`` are read when MUMPS factorises, after the solver's set-up.

    They are kept for it (before: removed first, never read, yet listed as in effect).
    ICNTL(4) = 2 makes MUMPS print its statistics.
    """
    data = beam_scene(solver={"preset": "newton-lu", "options": {"mat_mumps_icntl_4": "2"}})
    scene = write_scene(tmp_path / "s.toml", data)
    proc = run_cli("run", str(scene), "--out", str(tmp_path / "o"), "--steps", "1")
    assert proc.returncode == 0, proc.stderr
    assert "MUMPS" in proc.stdout, proc.stdout[-2000:]
    quiet = run_cli("run", str(write_scene(tmp_path / "q.toml", beam_scene())), "--out",
                    str(tmp_path / "q"), "--steps", "1")
    assert "MUMPS" not in quiet.stdout


@pytest.mark.serial
def test_set_changes_scene_keys_and_the_summary_echoes_them(tmp_path):
    out = tmp_path / "o"
    proc = run_cli("run", str(SCENES / "drop.toml"), "--out", str(out), "--steps", "2",
                   "--set", "time.dt=0.005", "--set", "material.youngs_modulus=2e6",
                   "--set", "material.model=stvk", "--set", "obstacle[0].friction=0.25")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dt"] == 0.005 and summary["scene"]["time"]["dt"] == 0.005
    assert summary["scene"]["material"]["youngs_modulus"] == 2e6
    assert summary["scene"]["material"]["model"] == "stvk"
    assert summary["scene"]["obstacle"][0]["friction"] == 0.25
    rows = (out / "steps.csv").read_text().splitlines()
    assert len(rows) == 4 and rows[-1].split(",")[1] == "0.01", "two steps of 0.005 s"


@pytest.mark.parametrize(("item", "message"), [
    ("material.youngs_modulu=2e6", "unknown key material.youngs_modulu"),
    ("time.dt=abc", "time.dt must be a number, got 'abc'"),
    ("time.dt=-1", "time.dt must be > 0"),
    ("dt", "--set 'dt': expected KEY=VALUE"),
    ("obstacle[3].friction=0.2", r"obstacle\[3\]\.friction: \[\[obstacle\]\] has 1 entries"),
])
@pytest.mark.serial  # the message is printed by rank 0 only
def test_a_bad_set_is_one_line_naming_it(item, message, capsys):
    from solver.cli import main

    for command in ("validate", "run"):
        args = [command, str(SCENES / "drop.toml"), "--set", item]
        code = main(args if command == "validate" else [*args, "--out", "/nonexistent/x"])
        err = capsys.readouterr().err
        assert code == 2, (command, err)
        assert re.search(message, err.splitlines()[0]), err


@pytest.mark.serial  # the command line, in this process
def test_set_time_dt_keeps_the_end_a_scene_gives_and_says_when_it_keeps_the_steps(tmp_path,
                                                                                  capsys):
    from solver.cli import main

    ends = beam_scene(time={"integrator": "implicit-euler", "dt": 0.02, "end": 0.06})
    assert main(["run", str(write_scene(tmp_path / "end.toml", ends)), "--out",
                 str(tmp_path / "a"), "--quiet", "--set", "time.dt=0.01"]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["t"] == pytest.approx(0.06), "the end is kept"
    assert "note:" not in capsys.readouterr().err
    steps = beam_scene(time={"integrator": "implicit-euler", "dt": 0.02, "steps": 3})
    assert main(["run", str(write_scene(tmp_path / "steps.toml", steps)), "--out",
                 str(tmp_path / "b"), "--quiet", "--set", "time.dt=0.01"]) == 0
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["t"] == pytest.approx(0.03)
    assert capsys.readouterr().err == ("note: time.steps = 3 kept: with time.dt = 0.01 the run "
                                       "ends at t = 0.03 s, not 0.06 s (--set time.end=... "
                                       "keeps the end instead)\n")


@pytest.mark.serial  # it starts the command line
def test_plot_draws_the_forces_and_gaps_a_run_has(tmp_path):
    """A panel each: energies; contact and reaction forces (not zero); the gap (log scale)."""
    import matplotlib.image

    from solver.io.plot import plot_steps

    out = tmp_path / "drop"
    proc = run_cli("run", str(SCENES / "drop.toml"), "--out", str(out), "--steps", "30",
                   "--set", "output.xdmf=false")
    assert proc.returncode == 0, proc.stderr
    height = matplotlib.image.imread(str(plot_steps(out / "steps.csv", tmp_path / "a.png")))
    assert height.shape[0] == 4 * 320, "energies, the probe, forces, gap"
    plain = run_cli("run", str(write_scene(tmp_path / "s.toml", beam_scene())), "--out",
                    str(tmp_path / "beam"), "--steps", "2")
    assert plain.returncode == 0, plain.stderr
    image = matplotlib.image.imread(str(plot_steps(tmp_path / "beam" / "steps.csv",
                                                   tmp_path / "b.png")))
    assert image.shape[0] == 3 * 320, "energies, the tip probe, the clamp's reaction"


@pytest.mark.serial  # the command line, in this process
def test_validate_reports_the_probes_whatever_else_output_gets_wrong(tmp_path, capsys):
    from solver.cli import main

    scene = beam_scene(output={"every": 0, "probes": {"out": [5.0, 0.0, 0.0],
                                                      "in": [0.5, 0.05, 0.05]}})
    assert main(["validate", str(write_scene(tmp_path / "s.toml", scene))]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error")]
    assert errors == ["error: output.every must be >= 1, got 0",
                      "error: output.probes: out lie(s) outside the mesh (at [[5.0, 0.0, 0.0]])"]


@pytest.mark.serial  # it starts the command line
def test_plot_replaces_a_planted_link_instead_of_writing_through_it(tmp_path):
    out = tmp_path / "o"
    proc = run_cli("run", str(write_scene(tmp_path / "s.toml", beam_scene())), "--out",
                   str(out), "--steps", "2")
    assert proc.returncode == 0, proc.stderr
    victim = tmp_path / "precious.png"
    victim.write_bytes(b"mine")
    (out / "steps.png").symlink_to(victim)
    assert run_cli("plot", str(out)).returncode == 0
    assert victim.read_bytes() == b"mine", "plot wrote through the link"
    assert not (out / "steps.png").is_symlink()
    assert (out / "steps.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.serial  # the command line, in this process
def test_a_set_into_a_section_that_is_no_table_is_one_line(tmp_path, capsys):
    from solver.cli import main

    path = tmp_path / "s.toml"
    path.write_text('time = 5\n[mesh]\ngenerator = "box"\n[material]\nmodel = "linear"\n'
                    "youngs_modulus = 1e6\npoisson_ratio = 0.3\ndensity = 1.0\n")
    for args in (["validate", str(path)], ["run", str(path), "--out", str(tmp_path / "o")]):
        assert main([*args, "--set", "time.dt=1"]) == 2
        err = capsys.readouterr().err
        lines = [line for line in err.splitlines() if line.startswith("error: ")]
        assert len(lines) == 1 and "[time] must be a table" in lines[0], err
        assert "Traceback" not in err


@pytest.mark.serial  # it starts the command line
def test_render_of_a_file_whose_time_is_no_number_is_one_line(tmp_path):
    out = tmp_path / "o"
    proc = run_cli("run", str(write_scene(tmp_path / "s.toml", beam_scene())), "--out",
                   str(out), "--steps", "1", "--set", "output.xdmf=true")
    assert proc.returncode == 0, proc.stderr
    xdmf = out / "displacement.xdmf"
    xdmf.write_text(re.sub(r'<Time Value="[^"]*"', '<Time Value="soon"', xdmf.read_text(),
                           count=1))
    proc = run_cli("render", str(out))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr == f"error: {xdmf}: a time value is not a number; not a run's file\n"


FAKE_PVPYTHON = """#!/bin/sh
# aborts like VTK without an X connection until it has been started $1 times
n=$(($(cat count 2>/dev/null || echo 0) + 1)); echo $n > count
if [ $n -lt "$1" ]; then echo "bad X server connection. DISPLAY=:99. Aborting." >&2; exit 134; fi
if [ "$2" = fail ]; then echo "no such file" >&2; exit 1; fi
echo drawn
"""


@pytest.mark.serial  # it starts a program
@pytest.mark.parametrize(("aborts", "then", "started", "rc"),
                         [(2, "draw", 3, 0), (0, "fail", 1, 1), (9, "draw", 4, 134)])
def test_pvpython_is_started_again_only_when_it_could_not_connect_to_x(
        tmp_path, monkeypatch, aborts, then, started, rc):
    from solver.io import render
    fake = tmp_path / "pvpython"
    fake.write_text(FAKE_PVPYTHON)
    fake.chmod(0o755)
    monkeypatch.setenv("PATH", f"{tmp_path}:{os.environ['PATH']}")
    monkeypatch.setenv("DISPLAY", ":99")  # no xvfb-run around the fake
    proc = render.pvpython([str(aborts + 1), then], tmp_path, 30)
    assert render.X_CONNECT_TRIES == 4
    assert int((tmp_path / "count").read_text()) == started
    assert proc.returncode == rc, proc.stderr


@pytest.mark.serial  # it starts the command line
def test_a_global_petsc_option_nobody_reads_is_named(tmp_path):
    proc = run_cli("run", str(write_scene(tmp_path / "s.toml", beam_scene())), "--out",
                   str(tmp_path / "o"), "--steps", "1", "--quiet", "-foo", "bar")
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ("warning: PETSc did not read -foo (misspelt, or for another solver "
                           "type)\n"), proc.stderr
