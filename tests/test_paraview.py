"""ParaView as a real client: pvpython opens the XDMF output and sees what the run wrote.

Needs Debian's ``paraview``, ``python3-paraview`` and ``xvfb`` (``.ci/run`` installs them and
sets ``SOLVER_REQUIRE_PARAVIEW=1``, which turns a missing ``pvpython`` into a failure).
"""

from __future__ import annotations

import json
import os
import shutil

import meshio
import numpy as np
import pytest
from conftest import ROOT, beam_scene, run_script, write_scene

from solver.io import render
from solver.io.output import parse_steps

PVPYTHON = shutil.which("pvpython")
if PVPYTHON is None and os.environ.get("SOLVER_REQUIRE_PARAVIEW") == "1":
    raise RuntimeError("SOLVER_REQUIRE_PARAVIEW=1 but pvpython is not installed "
                       "(apt-get install paraview python3-paraview xvfb)")
pytestmark = [pytest.mark.serial,
              pytest.mark.skipif(PVPYTHON is None, reason="ParaView (pvpython) not installed")]


def pvpython(script, *args):
    folder = ROOT / "solver" / "io" / "pvpython"
    proc = render.pvpython([str(folder / script), *map(str, args)], folder, 300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def last_displacement(xdmf):
    with meshio.xdmf.TimeSeriesReader(str(xdmf)) as reader:
        reader.read_points_cells()
        t, data = None, None
        for k in range(reader.num_steps):
            t, point_data, _ = reader.read_data(k)
            data = point_data["displacement"]
    return t, np.asarray(data)


def test_paraview_reads_the_demo_output(tmp_path):
    proc = run_script("demos/cantilever.py", tmp_path, 2, "--steps", "6")
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = json.loads(pvpython("pv_check.py", tmp_path / "displacement.xdmf").stdout)
    summary = json.loads((tmp_path / "summary.json").read_text())
    steps = parse_steps(tmp_path / "steps.csv")
    assert np.allclose(seen["times"], [r["t"] for r in steps], rtol=0, atol=1e-14)
    last = seen["frames"][-1]
    assert last["cells"] == summary["cells"]
    assert last["points"] == summary["dofs"] // 3, "P1: one point per vertex"
    assert "displacement" in last["arrays"]
    t, u = last_displacement(tmp_path / "displacement.xdmf")
    assert t == pytest.approx(summary["t"])
    # double precision: the file states Precision="8" (XDMF's default would be 4 bytes)
    assert last["array_type"] == "vtkTypeFloat64Array"
    for c in range(3):
        lo, hi = last["displacement_range"][c]
        assert lo == pytest.approx(u[:, c].min(), abs=1e-15)
        assert hi == pytest.approx(u[:, c].max(), abs=1e-15)
    # the tip probe lies inside the range ParaView reports, near its lower end
    tip_z = summary["probes"]["tip"][2]
    lo, hi = last["displacement_range"][2]
    assert lo <= tip_z <= hi and tip_z < 0.9 * lo, (lo, tip_z)
    assert seen["frames"][0]["magnitude_range"][1] == 0.0, "at rest at t = 0"


def test_p2_results_are_p1_interpolants_in_xdmf_and_say_so(tmp_path):
    scene = write_scene(tmp_path / "p2.toml", beam_scene(
        discretization={"degree": 2}, time={"integrator": "implicit-euler", "dt": 0.02,
                                            "steps": 3},
        output={"probes": {"tip": [1.0, 0.05, 0.05]}}))
    from conftest import run_cli

    out = tmp_path / "o"
    proc = run_cli("run", str(scene), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["files"]["xdmf_fields"] == "P1 interpolants of the P2 fields"
    text = (out / "displacement.xdmf").read_text()
    assert '<Information Name="solver" Value="displacement and velocity are the P1' in text
    seen = json.loads(pvpython("pv_check.py", out / "displacement.xdmf").stdout)
    assert len(seen["times"]) == 4 and seen["frames"][-1]["cells"] == summary["cells"]
    assert seen["frames"][-1]["points"] < summary["dofs"] // 3, "vertices, not P2 nodes"


def test_paraview_reads_the_cell_fields(tmp_path):
    from conftest import run_cli

    fields = ["displacement", "cauchy_stress", "von_mises", "J"]
    scene = write_scene(tmp_path / "s.toml", beam_scene(
        time={"integrator": "implicit-euler", "dt": 0.02, "steps": 3},
        output={"fields": fields, "probes": {}}))
    out = tmp_path / "o"
    proc = run_cli("run", str(scene), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    seen = json.loads(pvpython("pv_check.py", out / "displacement.xdmf").stdout)
    last = seen["frames"][-1]
    assert last["arrays"] == ["displacement"]
    cells = last["cell_arrays"]
    assert {k: v["components"] for k, v in cells.items()} == {
        "cauchy_stress": 9, "von_mises": 1, "J": 1}
    with meshio.xdmf.TimeSeriesReader(str(out / "displacement.xdmf")) as reader:
        reader.read_points_cells()
        _, _, data = reader.read_data(reader.num_steps - 1)
    for name in ("von_mises", "J"):
        values = np.asarray(data[name][0])
        assert cells[name]["range"] == pytest.approx([values.min(), values.max()], rel=1e-12)
    assert cells["von_mises"]["range"][1] > 1e3, "the sagging beam is stressed"


def _picture(path):
    import matplotlib.image

    rgb = matplotlib.image.imread(str(path))[..., :3]
    drawn = np.any(rgb < 0.97, axis=-1).mean()  # not the white background
    grey = (np.ptp(rgb, axis=-1) < 0.03) & (rgb[..., 0] > 0.6) & (rgb[..., 0] < 0.95)
    return rgb, drawn, grey.mean()


def test_render_draws_a_contact_run_frame_by_frame(tmp_path):
    from conftest import run_cli

    out = tmp_path / "drop"
    proc = run_cli("run", str(ROOT / "demos" / "scenes" / "drop.toml"), "--out", str(out),
                   "--steps", "24", "--set", "output.every=8")
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("render", str(out), "--frames", timeout=600)
    assert proc.returncode == 0, proc.stderr
    frames = sorted(out.glob("render_*.png"))
    assert len(frames) == 4, proc.stdout  # t = 0 and every 8 steps
    first, drawn, grey = _picture(frames[0])
    last, _, _ = _picture(frames[-1])
    assert drawn > 0.15, "the body and the ground fill the picture"
    assert grey > 0.05, "the ground plane of obstacles.pvd is drawn"
    assert np.abs(first - last).max() > 0.2, "the block moved between the frames"


def test_render_draws_the_demo_by_a_chosen_field(tmp_path):
    from conftest import run_cli

    proc = run_script("demos/cantilever.py", tmp_path, 1, "--steps", "3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    proc = run_cli("render", str(tmp_path), "--field", "displacement", "--component", "z")
    assert proc.returncode == 0, proc.stderr
    data = (tmp_path / "render.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    _, drawn, _ = _picture(tmp_path / "render.png")
    assert drawn > 0.05


def test_render_looks_along_the_chosen_axis_and_zooms(tmp_path):
    """Along z, x and zoomed in, and the colour bar's title.

    The cantilever (1 x 0.1 x 0.1 m along x) from +z fills a wide strip, from +x a square; a
    zoom of 2 fills more of the picture. The colour bar names the field and component.
    """
    from conftest import run_cli

    from solver.io.render import RenderRequest, command

    proc = run_script("demos/cantilever.py", tmp_path, 1, "--steps", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    drawn = {}
    for camera, zoom in (("z", "1"), ("x", "1"), ("z", "2")):
        png = tmp_path / f"{camera}{zoom}.png"
        proc = run_cli("render", str(tmp_path), "--camera", camera, "--zoom", zoom,
                       "--png", str(png))
        assert proc.returncode == 0, proc.stderr
        _, drawn[camera + zoom], _ = _picture(png)
    assert drawn["z1"] > 2 * drawn["x1"], drawn
    assert drawn["z2"] > 1.5 * drawn["z1"], drawn
    cmd = command(RenderRequest(tmp_path, field="displacement", component="z"))
    assert cmd[cmd.index("--title") + 1] == "displacement (z)"
    bad = run_cli("render", str(tmp_path), "--zoom", "0")
    assert bad.returncode == 2 and "--zoom must be in [0.001, 1000]" in bad.stderr


def test_render_replaces_a_planted_link_instead_of_writing_through_it(tmp_path):
    from conftest import run_cli

    proc = run_script("demos/cantilever.py", tmp_path, 1, "--steps", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    victim = tmp_path.parent / f"{tmp_path.name}-precious.png"
    victim.write_bytes(b"mine")
    (tmp_path / "render.png").symlink_to(victim)
    proc = run_cli("render", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert victim.read_bytes() == b"mine", "render wrote through the link"
    assert (tmp_path / "render.png").read_bytes()[:4] == b"\x89PNG"
    assert str(tmp_path / "render.png") in proc.stdout, proc.stdout
    assert not list(tmp_path.glob(".render-*")), "its temporary folder is gone"
