"""Packaged like a library: ``pip install .`` (not editable) into a fresh virtual environment.

From another folder, that environment's ``python -m solver`` runs a scene and draws it: the
package carries what it needs (the meshing child, the pvpython scripts), nothing is found
through the source checkout.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import ROOT, beam_scene, write_scene

pytestmark = [pytest.mark.serial, pytest.mark.full]  # a pip install: make test-full


def test_an_installed_package_runs_and_draws_a_scene_from_another_folder(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.base_prefix + "/bin/python3", "-m", "venv", "--system-site-packages",
                    str(venv)], check=True, timeout=120)
    python = str(venv / "bin" / "python")
    pip = subprocess.run([python, "-m", "pip", "install", "-q", "--no-deps",
                          "--no-build-isolation", "--disable-pip-version-check", str(ROOT)],
                         capture_output=True, text=True, timeout=600, cwd=tmp_path)
    assert pip.returncode == 0, pip.stderr[-3000:]
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    where = subprocess.run([python, "-c", "import solver, sys; print(solver.__file__)"],
                           capture_output=True, text=True, cwd=tmp_path, env=env, check=True)
    assert str(venv) in where.stdout, "the installed copy, not the checkout"
    scene = write_scene(tmp_path / "scene.toml", beam_scene(
        mesh={"file": str(ROOT / "meshes" / "beam.geo"), "resolution": 0.1},
        output={"xdmf": True}))
    run = subprocess.run([python, "-m", "solver", "run", str(scene), "--out", "out",
                          "--steps", "2", "--quiet"], capture_output=True, text=True,
                         cwd=tmp_path, env=env, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["status"] == "ok"
    if shutil.which("pvpython") is None:
        return
    draw = subprocess.run([python, "-m", "solver", "render", "out"], capture_output=True,
                          text=True, cwd=tmp_path, env=env, timeout=600)
    assert draw.returncode == 0, draw.stderr[-3000:]
    assert (tmp_path / "out" / "render.png").read_bytes()[:4] == b"\x89PNG"
