"""The output contract: steps.csv, summary.json and XDMF that meshio reads back."""

from __future__ import annotations

import csv
import json

from mpi4py import MPI

import meshio
import numpy as np
import pytest
from conftest import make_scene

from solver.io.fields import Probes
from solver.io.output import STEP_COLUMNS, StepLog, parse_steps
from solver.simulation import run

CORNER = [1.0, 0.1, 0.1]


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    comm = MPI.COMM_WORLD
    out = str(tmp_path_factory.mktemp("out")) if comm.rank == 0 else None
    out = comm.bcast(out, root=0)
    scene = make_scene(
        output={"every": 2, "xdmf": True, "probes": {"tip": [1.0, 0.05, 0.05], "corner": CORNER}},
        discretization={"degree": 2, "mass": "consistent"},
        time={"integrator": "implicit-euler", "dt": 0.02, "steps": 5},
    )
    return run(scene, out), out


def test_steps_csv_has_the_contract_columns_and_one_row_per_step(result):
    res, out = result
    with open(f"{out}/steps.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0])[: len(STEP_COLUMNS)] == STEP_COLUMNS
    assert list(rows[0])[len(STEP_COLUMNS):] == [
        "tip_ux", "tip_uy", "tip_uz", "corner_ux", "corner_uy", "corner_uz",
        *(f"reaction_xmin_{a}" for a in "xyz"), *(f"reaction_moment_xmin_{a}" for a in "xyz"),
        "cutbacks"]
    assert [int(r["step"]) for r in rows] == list(range(6))
    assert float(rows[-1]["tip_uz"]) == pytest.approx(res.summary["probes"]["tip"][2], rel=1e-15)
    assert parse_steps(f"{out}/steps.csv")[-1]["t"] == pytest.approx(0.1)


def test_the_fixed_columns_are_the_contracts_in_its_order():
    """DESIGN.md's steps.csv: the step's columns, the energies, momentum, centre of mass."""
    assert STEP_COLUMNS == (
        "step", "t", "dt", "newton_its", "ksp_its", "kinetic", "elastic", "potential",
        "total_energy", "momentum_x", "momentum_y", "momentum_z", "com_x", "com_y", "com_z",
        "wall_s")


def test_a_value_for_a_column_the_header_lacks_is_an_error_not_dropped(tmp_path):
    log = StepLog(tmp_path / "steps.csv", MPI.COMM_SELF, ["tip_ux"])
    row = dict.fromkeys([*STEP_COLUMNS, "tip_ux", "cutbacks"], 0.0)
    log.append(row)
    with pytest.raises(ValueError, match=r"not in its header: \['gap'\]"):
        log.append({**row, "gap": 1.0})
    log.close()
    assert (tmp_path / "steps.csv").read_text().count("\n") == 2, "the header and one row"


def test_summary_json_has_the_contract_keys(result):
    _, out = result
    summary = json.loads(open(f"{out}/summary.json").read())
    for key in ("scene", "versions", "cells", "dofs", "status", "steps", "wall_s", "newton_its",
                "ksp_its", "probes"):
        assert key in summary, key
    assert summary["status"] == "ok" and summary["steps"] == 5
    assert set(summary["wall_s"]) >= {"mesh", "compile", "assemble", "solve", "output", "total"}
    assert summary["versions"]["mpi_ranks"] == MPI.COMM_WORLD.size
    assert summary["scene"]["material"]["model"] == "neo-hookean"
    rows = parse_steps(f"{out}/steps.csv")
    assert summary["newton_its"]["per_step"] == [r["newton_its"] for r in rows[1:]], \
        "summary.json and steps.csv count the same Newton iterations"
    assert summary["scene"]["time"]["steps"] == summary["steps"], "the echo is the scene run"


def test_xdmf_is_read_back_by_meshio(result):
    res, out = result
    if MPI.COMM_WORLD.rank != 0:
        return
    with meshio.xdmf.TimeSeriesReader(f"{out}/displacement.xdmf") as reader:
        points, cells = reader.read_points_cells()
        series = [reader.read_data(k) for k in range(reader.num_steps)]
    times = [t for t, _, _ in series]
    assert times == pytest.approx([0.0, 0.04, 0.08, 0.1]), "every 2 steps, and the last"
    assert cells[0].type == "tetra" and len(cells[0].data) == res.summary["cells"]
    u_last = series[-1][1]["displacement"]
    i = int(np.argmin(np.linalg.norm(points - CORNER, axis=1)))
    assert np.linalg.norm(points[i] - CORNER) < 1e-12
    assert u_last[i] == pytest.approx(res.summary["probes"]["corner"], rel=1e-12, abs=1e-14)


def test_probe_outside_the_mesh_is_an_error(result):
    res, _ = result
    mesh = res.displacement.function_space.mesh
    with pytest.raises(ValueError, match=r"far lie\(s\) outside the mesh"):
        Probes(mesh, {"far": [5.0, 0.0, 0.0]})


def test_p2_fields_go_to_vtx_where_dolfinx_has_adios2(result):
    from pathlib import Path

    from solver import _compat

    res, out = result
    files = res.summary["files"]
    assert files["xdmf"] == "displacement.xdmf"
    assert files["xdmf_fields"] == "P1 interpolants of the P2 fields"
    if _compat.has_adios2():
        assert files["vtx"] == "displacement.bp" and (Path(out) / "displacement.bp").exists()
    else:
        assert files["vtx"] is None and not (Path(out) / "displacement.bp").exists()


# -- the run's folder: links, --overwrite, source trees (rank 0 checks; serial) ----------------


def _prepare(out, overwrite=False):
    from solver.io.output import prepare_directory

    return prepare_directory(out, MPI.COMM_SELF, overwrite=overwrite)


@pytest.mark.parametrize("name", [".lock", "summary.json.tmp", "displacement.h5",
                                  "checkpoint/meta.json", "obstacles"])
def test_a_planted_link_in_the_run_folder_is_refused_and_its_target_untouched(name, tmp_path):
    from solver.io.output import OutputError

    out, target = tmp_path / "out", tmp_path / "victim"
    target.write_text("precious")
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    (out / name).symlink_to(target if name != "displacement.h5" else tmp_path / "dangling")
    with pytest.raises(OutputError, match=rf"{name.split('/')[0]}.* is a symbolic link"):
        _prepare(out, overwrite=True)
    assert target.read_text() == "precious"
    assert not (tmp_path / "dangling").exists()


def test_overwrite_removes_only_what_a_run_writes(tmp_path):
    from solver.io.output import OutputError

    out = tmp_path / "out"
    (out / "checkpoint").mkdir(parents=True)
    (out / "checkpoint" / "meta.json").write_text("{}")
    (out / "checkpoint" / "state4.npz").write_bytes(b"x")
    (out / "obstacles").mkdir()
    (out / "obstacles" / "0_00001.vtu").write_text("x")
    (out / "obstacles" / "notes.txt").write_text("mine")
    (out / "steps.csv").write_text("step\n")
    (out / "summary.json").write_text("{}")
    with pytest.raises(OutputError, match=r"obstacles holds files no run writes \(notes\.txt\)"):
        _prepare(out, overwrite=True)
    assert (out / "obstacles" / "notes.txt").read_text() == "mine"
    assert (out / "summary.json").is_file() and (out / "checkpoint" / "meta.json").is_file(), \
        "a refusal removes nothing"
    (out / "obstacles" / "notes.txt").unlink()
    _prepare(out, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == []


@pytest.mark.parametrize("marker", ["pyproject.toml", ".git"])
def test_a_source_tree_is_refused_as_the_run_folder(marker, tmp_path):
    from solver.io.output import OutputError

    (tmp_path / marker).mkdir() if marker == ".git" else (tmp_path / marker).write_text("")
    with pytest.raises(OutputError, match=f"is a source tree \\(it holds {marker}\\)"):
        _prepare(tmp_path)


def test_the_solver_package_is_refused_as_the_run_folder():
    """``--out solver/physics/my-run``: nothing is created inside the package.

    A run there would write into the installed package (and ``--overwrite`` remove its files).
    """
    from solver.io.output import PACKAGE, OutputError

    target = PACKAGE / "physics" / "my-run"
    with pytest.raises(OutputError, match="is inside the solver's own package"):
        _prepare(target)
    assert not target.exists()
