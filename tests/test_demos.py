"""Every demo in ``demos/`` runs as users run it, serially and under ``mpirun -n 2``.

The test is parametrised over the folder, so a new demo is tested without editing this file;
:data:`GOLDEN` adds the checks of a demo's own results.
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from conftest import ROOT, run_script

DEMOS = sorted(p.name for p in (ROOT / "demos").glob("*.py"))


def cantilever(out, stdout):
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["steps"] == 30
    # the tip at t = 0.5 s (the same scene agrees with NGSolve, scikit-fem and MFEM on the
    # reference mesh, tests/test_reference.py). On gmsh 4.8's mesh (Debian 12, 455 cells) it
    # is the same to 1e-8 (serially and on 2 ranks); other gmsh versions mesh the box
    # otherwise, and the tip agrees to the discretisation error. Until the round-off stop took
    # its last Newton step (residual 1e-5 -> 1e-12 at the end of each step) the tip was
    # [-0.7444953203, 8.5498086e-05, -0.9241244438]: u_y moved by 3.5e-9 m
    tip = np.array(summary["probes"]["tip"])
    golden = [-0.7444953177, 8.5494619e-05, -0.9241244385]
    if summary["cells"] == 455:
        assert np.allclose(tip, golden, rtol=1e-8, atol=1e-11), tip
    assert np.allclose(tip, golden, rtol=0, atol=0.02), tip
    assert summary["newton_its"]["max"] <= 3
    assert (out / "displacement.xdmf").is_file() and (out / "stepwise.xdmf").is_file()
    assert "stepwise    30 steps" in stdout and "status      ok" in stdout


def mass_spring(out, stdout):
    tips = dict(re.findall(r"^(fem|mass-spring)\s+ok, .* u_z\(0\.5 s\) = (\S+) m", stdout, re.M))
    assert set(tips) == {"fem", "mass-spring"}, stdout
    fem, ms = float(tips["fem"]), float(tips["mass-spring"])
    assert -1.0 < fem < -0.85 and -1.0 < ms < -0.85, "both fall about 0.9 m"
    gap = float(re.search(r"largest tip difference (\S+) m", stdout).group(1))
    assert 0.005 < gap < 0.1, f"a few percent apart: {gap}"
    assert json.loads((out / "mass-spring" / "summary.json").read_text())["computed_on"] == \
        "rank 0"


def manufactured(out, stdout):
    errors = {int(d): float(e) for d, e in re.findall(r"^P(\d): .* error at t = 1: (\S+)",
                                                     stdout, re.M)}
    assert set(errors) == {1, 2}, stdout
    assert errors[1] < 3e-3 and errors[2] < 1e-4, errors
    assert errors[1] / errors[2] > 20, "P2 is far more accurate on the same mesh"


def contact(out, stdout):
    ratio = float(re.search(r"resting force .* ratio (\S+)", stdout).group(1))
    assert abs(ratio - 1.0) < 0.01, "the ground carries the weight"
    assert float(re.search(r"smallest gap (\S+) m", stdout).group(1)) > 0, "no penetration"
    assert float(re.search(r"bounce (\S+) cm", stdout).group(1)) > 0.5, "it bounces"
    a, expected = map(float, re.search(r"acceleration (\S+) m/s\^2, g \(sin - mu cos\) = (\S+)",
                                       stdout).groups())
    assert a == pytest.approx(expected, rel=0.03)
    summary = json.loads((out / "drop" / "summary.json").read_text())
    assert summary["contact"]["stiffness_rule"] == "E / d_hat"
    assert (out / "drop" / "obstacles.pvd").is_file()


def collision(out, stdout):
    drift, p0 = (float(v) for v in re.search(
        r"momentum drift (\S+) kg m/s \(\|p_0\| = (\S+)\)", stdout).groups())
    assert drift < 1e-9 * p0, stdout
    assert float(re.search(r"smallest gap (\S+) m", stdout).group(1)) > 0
    push, unbalanced = (float(v) for v in re.search(
        r"largest push (\S+) N, the pair's forces differ by at most (\S+) N", stdout).groups())
    assert push > 1.0 and unbalanced < 1e-9 * push, stdout
    left, right, e = (float(v) for v in re.search(
        r"left (\S+) m/s, right (\S+) m/s, restitution (\S+)", stdout).groups())
    assert left < 0 and left < right and 0 < e < 1, stdout


def twist(out, stdout):
    assert "twist: ok" in stdout and "self-contact at t =" in stdout, stdout
    assert float(re.search(r"smallest gap (\S+) m", stdout).group(1)) > 0
    halfway = float(re.search(r"xmax: (\S+) N m halfway", stdout).group(1))
    assert halfway > 0, "the torque resists the twist"


GOLDEN = {"cantilever.py": cantilever, "mass_spring.py": mass_spring,
          "manufactured.py": manufactured, "contact.py": contact, "collision.py": collision,
          "twist.py": twist}


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
@pytest.mark.parametrize("demo", DEMOS)
def test_demo(demo, np_, tmp_path):
    # serially with an empty form cache (XDG_CACHE_HOME, as dolfinx reads it): every form is
    # compiled, as on a newcomer's first run, so a compiler log the demo lets through shows
    cold = {"XDG_CACHE_HOME": str(tmp_path / "cache")} if np_ == 1 else None
    proc = run_script(f"demos/{demo}", tmp_path, np_, extra_env=cold)
    assert proc.returncode == 0, proc.stderr[-3000:]
    output = proc.stdout + proc.stderr
    assert "Traceback" not in output
    assert "INFO:root" not in output and "libffcx" not in output, "the compiler log is shown"
    header = (ROOT / "demos" / demo).read_text().splitlines()[:8]
    assert header[0] == "# ---" and "format_name: light" in "\n".join(header), "jupytext light"
    if demo in GOLDEN:
        GOLDEN[demo](tmp_path, proc.stdout)
