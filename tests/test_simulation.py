"""The time loop: discrete recurrences, energy behaviour, the hard step, and quasi-statics."""

from __future__ import annotations

import re

import numpy as np
import pytest
from conftest import beam_scene, make_scene, run_cli, write_scene

from solver.simulation import run

G = np.array([0.0, 0.0, -9.81])


def column(rows, name):
    return np.array([r[name] for r in rows])


@pytest.mark.parametrize(("degree", "mass"), [(1, "consistent"), (1, "lumped"), (2, "lumped")])
def test_rigid_translation_follows_the_implicit_euler_recurrence(shared_tmp, degree, mass):
    h, v0 = 0.05, np.array([1.0, 0.5, 2.0])
    scene = make_scene(
        dirichlet=None,
        initial={"velocity": list(v0)},
        discretization={"degree": degree, "mass": mass},
        time={"integrator": "implicit-euler", "dt": h, "steps": 6},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    rows = result.rows
    x = np.array([0.5, 0.05, 0.05])  # centre of mass of the box at rest
    v = v0.copy()
    mass = 1000.0 * 1.0 * 0.1 * 0.1
    for n, row in enumerate(rows):
        if n > 0:
            v = v + h * G
            x = x + h * v
        com = np.array([row["com_x"], row["com_y"], row["com_z"]])
        momentum = np.array([row["momentum_x"], row["momentum_y"], row["momentum_z"]])
        assert np.allclose(com, x, rtol=0, atol=1e-12), f"step {n}: com {com - x}"
        err = np.max(np.abs(momentum - mass * v))
        assert err <= 1e-12 * mass * np.linalg.norm(v), f"step {n}: momentum off by {err:.2e}"
        assert abs(row["elastic"]) <= 1e-12 * max(row["kinetic"], 1.0), f"step {n}"
    assert rows[1]["newton_its"] == 1, "a translation is one exact Newton step"


@pytest.mark.parametrize("model", ["linear", "neo-hookean"])
def test_implicit_euler_energy_never_increases(shared_tmp, model):
    # linear: convex potential, guaranteed; neo-Hookean beam sagging from rest: expected
    scene = make_scene(
        material={"model": model, "youngs_modulus": 5e5, "poisson_ratio": 0.35,
                  "density": 1000.0},
        time={"integrator": "implicit-euler", "dt": 1.0 / 60.0, "steps": 20},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    energy = column(result.rows, "total_energy")
    scale = np.max(np.abs(column(result.rows, "potential")))
    increase = np.diff(energy)
    assert np.all(increase <= 1e-10 * scale), f"largest increase {increase.max():.3e}"
    assert energy[-1] < energy[0] - 1e-3 * scale, "the beam fell and dissipated energy"


def hard_step_scene():
    return make_scene(
        material={"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.35,
                  "density": 1000.0},
        time={"integrator": "implicit-euler", "dt": 0.5, "steps": 1, "max_cutbacks": 0},
        mesh={"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.05},
    )


def test_hard_step_converges_with_the_energy_objective(shared_tmp):
    result = run(hard_step_scene(), shared_tmp)
    assert result.status == "ok", result.summary["solver"]["reasons"]
    its = result.summary["newton_its"]["max"]
    assert its <= 20, f"{its} Newton iterations"
    assert result.summary["probes"]["tip"][2] < -0.5, "the tip fell a long way in one step"


def test_hard_step_fails_with_the_residual_merit_line_search(shared_tmp):
    result = run(hard_step_scene(), shared_tmp, merit="residual")
    assert result.status == "diverged:DIVERGED_MAX_IT", result.status


def test_quasi_static_linear_cantilever_matches_beam_theory(shared_tmp):
    # Euler-Bernoulli tip deflection q L^4 / (8 E I) with q = rho g A; P2 through the
    # thickness is within a few percent (shear deformation adds about 1-2% at L/h = 10).
    E, rho, L, b = 1e7, 1000.0, 1.0, 0.1
    scene = make_scene(
        material={"model": "linear", "youngs_modulus": E, "poisson_ratio": 0.0,
                  "density": rho},
        discretization={"degree": 2, "mass": "consistent"},
        time={"integrator": "quasi-static", "dt": 1.0, "steps": 2},
        mesh={"generator": "box", "size": [L, b, b], "resolution": 0.05},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    q = rho * 9.81 * b * b
    expected = q * L**4 / (8 * E * b**4 / 12)
    tip = -result.summary["probes"]["tip"][2]
    assert tip == pytest.approx(expected, rel=0.03), f"tip {tip:.5f} vs EB {expected:.5f}"
    half = -result.rows[1]["tip_uz"]
    assert half == pytest.approx(tip / 2, rel=1e-8), "linear: half the load, half the deflection"
    assert result.rows[-1]["kinetic"] == 0.0


def test_the_form_build_filter_is_scoped_and_survives_nesting():
    """No process-wide log filter outside form compilation; a nested block keeps the outer's."""
    import logging

    from solver.physics.fem_terms import _not_a_form_build, quiet_form_builds

    root = logging.getLogger()
    assert _not_a_form_build not in root.filters
    with quiet_form_builds():
        with quiet_form_builds():  # compiled() inside build()
            pass
        assert _not_a_form_build in root.filters, "the inner block removed the outer's filter"
    assert _not_a_form_build not in root.filters


def _live(tmp_path, scene, steps):
    """PETSc vectors and matrices created and not destroyed by the end of a run (``-log_view``)."""
    proc = run_cli("run", str(scene), "--out", str(tmp_path / f"o{steps}"), "--steps",
                   str(steps), "--quiet", "-log_view", timeout=300)
    assert proc.returncode == 0, proc.stderr
    counts = {kind: re.search(rf"^ +{kind} +(\d+) +(\d+)", proc.stdout, re.M).groups()
              for kind in ("Vector", "Matrix")}
    return {kind: int(made) - int(gone) for kind, (made, gone) in counts.items()}


@pytest.mark.serial  # it starts the command line
@pytest.mark.parametrize("degree", [1, 2])
def test_a_run_does_not_keep_the_vectors_of_its_past_steps(tmp_path, degree):
    # petsc4py defers destroying what Python drops; kept, it grew 2 vectors (15 kB) a step
    scene = write_scene(tmp_path / "s.toml", beam_scene(discretization={"degree": degree}))
    short, long = _live(tmp_path, scene, 4), _live(tmp_path, scene, 24)
    for kind in short:
        assert long[kind] - short[kind] <= 2, \
            f"{long[kind] - short[kind]} more {kind}s live after 20 more steps"
