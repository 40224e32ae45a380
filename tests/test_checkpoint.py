"""Checkpoint and restart: a continued run matches an uninterrupted one row for row."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from mpi4py import MPI

import meshio
import pytest
from conftest import ROOT, beam_scene, make_scene, mpi_env, write_scene

from solver.io.output import parse_steps
from solver.scene import with_overrides
from solver.simulation import RestartError, run

COMPARED = ("step", "t", "dt", "newton_its", "kinetic", "elastic", "potential", "total_energy",
            "com_z", "tip_uz", "cutbacks")


def scene(steps=10):
    return make_scene(time={"integrator": "bdf2", "dt": 0.02, "steps": steps},
                      output={"xdmf": True, "every": 1, "probes": {"tip": [1.0, 0.05, 0.05]}})


def same_rows(a, b):
    """Assert that the rows agree to round-off.

    Serially the continued run repeats the same arithmetic; on several ranks the partition (and
    so the summation order) can differ between runs, so iterates agree to the solver tolerance
    and Newton may take another path to it (iteration counts are then not compared).
    """
    parallel = MPI.COMM_WORLD.size > 1
    rel = 1e-8 if parallel else 1e-12
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        for key in COMPARED:
            if parallel and key == "newton_its":
                continue
            assert ra[key] == pytest.approx(rb[key], rel=rel, abs=1e-12), (ra["step"], key)


def test_restart_continues_row_for_row(shared_tmp):
    full = run(scene(10), shared_tmp / "full")
    part = run(scene(10), shared_tmp / "part", checkpoint_every=4)  # checkpoints at 4 and 8
    assert part.status == "ok"
    # continue from the last checkpoint (step 8) into a new folder and into the same one
    for target in ("cont", "part"):
        cont = run(scene(10), shared_tmp / target, restart=shared_tmp / "part")
        assert cont.status == "ok" and cont.summary["steps"] == 10
        same_rows(parse_steps(shared_tmp / target / "steps.csv"), full.rows)
        assert cont.summary["newton_its"]["per_step"] == full.summary["newton_its"]["per_step"]


def test_restart_extends_a_finished_run(shared_tmp):
    run(scene(6), shared_tmp / "a", checkpoint_every=3)
    longer = run(with_overrides(scene(6), 10), shared_tmp / "a", restart=shared_tmp / "a")
    full = run(scene(10), shared_tmp / "b")
    same_rows(longer.rows, full.rows)
    if MPI.COMM_WORLD.rank == 0:
        with meshio.xdmf.TimeSeriesReader(str(shared_tmp / "a" / "displacement.xdmf")) as r:
            r.read_points_cells()
            times = [r.read_data(k)[0] for k in range(r.num_steps)]
        assert times == pytest.approx([0.02 * n for n in range(11)]), "no step twice"


def test_restart_of_another_scene_is_refused(shared_tmp):
    run(scene(4), shared_tmp / "a", checkpoint_every=2)
    other = make_scene(time={"integrator": "bdf2", "dt": 0.01, "steps": 4})
    with pytest.raises(RestartError, match="another scene"):
        run(other, shared_tmp / "b", restart=shared_tmp / "a")
    with pytest.raises(RestartError, match="no checkpoint"):
        run(scene(4), shared_tmp / "c", restart=shared_tmp / "nothing")


def _edit_state(folder):
    """Double ``u`` in the state file, as a hand edit would."""
    import numpy as np

    state = next((folder / "checkpoint").glob("state*.npz"))
    with np.load(state) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["u"] = 2 * arrays["u"]
    np.savez(state, **arrays)


def _edit_meta(folder, **values):
    path = folder / "checkpoint" / "meta.json"
    meta = json.loads(path.read_text())
    path.write_text(json.dumps({**meta, **values}))


EDITS = {
    "u doubled in the state file": (_edit_state, "SHA-256 differs"),
    "step = 10**15": (lambda f: _edit_meta(f, step=10**15), "belongs to another run"),
    "scale = 0": (lambda f: _edit_meta(f, scale=0), "scale = 0 must be a finite length > 0"),
    "h < 0": (lambda f: _edit_meta(f, h=-0.02), "h = -0.02 must be a finite step > 0"),
    "step not a number": (lambda f: _edit_meta(f, step="2"), "step = '2' must be a whole"),
    "no state digest": (lambda f: _edit_meta(f, state_sha256=None), "SHA-256 differs"),
}


@pytest.mark.parametrize("edit", list(EDITS))
def test_a_hand_edited_checkpoint_is_refused(edit, shared_tmp):
    """Each edit is one ``RestartError`` naming what is wrong.

    Before: a restart 3.3 m away, a hang, a scrambled state, time running backwards.
    """
    comm = MPI.COMM_WORLD
    folder = shared_tmp / edit.replace(" ", "_").replace("*", "")
    run(scene(4), folder / "a", checkpoint_every=2)
    change, message = EDITS[edit]
    if comm.rank == 0:
        change(folder / "a")
    comm.barrier()
    with pytest.raises(RestartError, match=message):
        run(scene(6), folder / "b", restart=folder / "a")


@pytest.mark.serial
def test_a_killed_run_keeps_valid_files_and_restarts(tmp_path):
    data = beam_scene(time={"integrator": "implicit-euler", "dt": 0.01, "steps": 60},
                      discretization={"degree": 2, "mass": "consistent"},
                      output={"xdmf": True, "probes": {"tip": [1.0, 0.05, 0.05]}})
    path = write_scene(tmp_path / "s.toml", data)
    out = tmp_path / "killed"
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "solver", "run", str(path), "--out", str(out),
                             "--checkpoint-every", "5"], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    meta = out / "checkpoint" / "meta.json"
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if meta.is_file() and json.loads(meta.read_text())["step"] >= 10:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = json.loads(meta.read_text())["step"]
    assert killed_at < 60, "the run was killed before it finished"
    rows = parse_steps(out / "steps.csv")
    assert len(rows) >= killed_at + 1
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "running" and summary["pid"] == proc.pid
    assert summary["steps"] <= len(rows) - 1, "a complete step"
    with meshio.xdmf.TimeSeriesReader(str(out / "displacement.xdmf")) as r:
        r.read_points_cells()
        assert r.num_steps >= killed_at + 1
        r.read_data(r.num_steps - 1)
    # the folder tells how its run ended: killed, with the checkpoint to continue from
    told = subprocess.run([sys.executable, "-m", "solver", "status", str(out)], env=env,
                          cwd=ROOT, capture_output=True, text=True)
    assert told.returncode == 1, told.stderr
    last = rows[-1]  # steps.csv has every complete step; the summary is at most 1 s older
    assert told.stdout == (f"{out}: killed after step {int(last['step'])} (t = "
                           f"{last['t']:g} s): its process {proc.pid} is gone; its last "
                           f"checkpoint is step {killed_at}: --restart {out} continues it\n")
    plotted = subprocess.run([sys.executable, "-m", "solver", "plot", str(out)], env=env,
                             cwd=ROOT, capture_output=True, text=True)
    assert plotted.returncode == 0 and f"note: {out}: killed after step" in plotted.stderr

    subprocess.run([sys.executable, "-m", "solver", "run", str(path), "--out", str(out),
                    "--restart", str(out)], env=env, cwd=ROOT, check=True,
                   capture_output=True)
    subprocess.run([sys.executable, "-m", "solver", "run", str(path), "--out",
                    str(tmp_path / "full")], env=env, cwd=ROOT, check=True, capture_output=True)
    same_rows(parse_steps(out / "steps.csv"), parse_steps(tmp_path / "full" / "steps.csv"))
    assert json.loads((out / "summary.json").read_text())["status"] == "ok"
    told = subprocess.run([sys.executable, "-m", "solver", "status", str(out)], env=env,
                          cwd=ROOT, capture_output=True, text=True)
    assert told.returncode == 0 and told.stdout == f"{out}: finished, 60 steps to t = 0.6 s\n"


def _fields_by_node(path):
    """``{t: displacement}`` of an XDMF file, the rows in the order of the nodes' coordinates."""
    import numpy as np

    from solver.mesh.gmsh_sources import node_grid

    with meshio.xdmf.TimeSeriesReader(str(path)) as reader:
        points, _ = reader.read_points_cells()
        order = np.lexsort(node_grid(points, 1.0).T[::-1])
        fields = {}
        for k in range(reader.num_steps):
            t, data, _ = reader.read_data(k)
            fields[round(t, 12)] = data["displacement"][order]
    return fields


def _cells_by_centre(path):
    """``{t: von_mises}`` of an XDMF file, the cells in the order of their centres."""
    import numpy as np

    from solver.mesh.gmsh_sources import node_grid

    with meshio.xdmf.TimeSeriesReader(str(path)) as reader:
        points, cells = reader.read_points_cells()
        centres = points[cells[0].data].mean(axis=1)
        order = np.lexsort(node_grid(centres, 1.0).T[::-1])
        fields = {}
        for k in range(reader.num_steps):
            t, _, data = reader.read_data(k)
            fields[round(t, 12)] = np.asarray(data["von_mises"][0])[order]
    return fields


@pytest.mark.serial
@pytest.mark.parametrize("first,then", [(2, 1), (1, 2), (2, 2)])
def test_a_restart_on_other_ranks_continues_rows_and_fields(first, then, tmp_path):
    """A checkpoint of ``first`` ranks restarted on ``then`` ranks continues the run.

    ``steps.csv`` and the XDMF fields equal the uninterrupted run's (to the solver tolerance;
    the fields compared node by node: the restart writes them in the order of the mesh stored
    in the file, whatever its own partition).
    """
    from conftest import run_cli

    data = beam_scene(time={"integrator": "bdf2", "dt": 0.02, "steps": 8})
    data["output"] = {**data["output"], "xdmf": True, "every": 1,
                      "fields": ["displacement", "velocity", "von_mises"]}
    path = write_scene(tmp_path / "s.toml", data)
    out = tmp_path / "two"
    proc = run_cli("run", str(path), "--out", str(out), "--steps", "4", "--checkpoint-every", "4",
                   np=first)
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("run", str(path), "--out", str(out), "--restart", str(out), np=then)
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("run", str(path), "--out", str(tmp_path / "full"))
    assert proc.returncode == 0, proc.stderr
    a, b = parse_steps(out / "steps.csv"), parse_steps(tmp_path / "full" / "steps.csv")
    assert len(a) == len(b) == 9
    for ra, rb in zip(a, b, strict=True):
        assert ra["tip_uz"] == pytest.approx(rb["tip_uz"], rel=1e-8, abs=1e-12), ra["step"]
    restarted = _fields_by_node(out / "displacement.xdmf")
    full = _fields_by_node(tmp_path / "full" / "displacement.xdmf")
    assert sorted(restarted) == sorted(full) and len(full) == 9
    scale = max(abs(u).max() for u in full.values())
    for t, u in full.items():
        assert abs(restarted[t] - u).max() <= 1e-7 * scale, t
    restarted, full = (_cells_by_centre(o / "displacement.xdmf") for o in (out, tmp_path / "full"))
    scale = max(abs(s).max() for s in full.values())
    for t, s in full.items():
        assert abs(restarted[t] - s).max() <= 1e-6 * scale, t


def test_a_restart_that_takes_no_step_reports_the_restored_probes(shared_tmp):
    first = run(scene(4), shared_tmp / "a", checkpoint_every=4)
    again = run(scene(4), shared_tmp / "a", restart=shared_tmp / "a")
    assert again.status == "ok" and again.summary["steps"] == 4
    tip = again.summary["probes"]["tip"]
    assert tip[2] == pytest.approx(first.rows[-1]["tip_uz"], rel=1e-12) and tip[2] != 0.0


def test_a_restart_with_another_preset_names_it(shared_tmp):
    run(scene(4), shared_tmp / "a", checkpoint_every=2)
    other = with_overrides(scene(6), 6, "newton-cg-jacobi")
    with pytest.raises(RestartError, match=r"differs in solver\.preset"):
        run(other, shared_tmp / "b", restart=shared_tmp / "a")
