"""The step solver: presets, the near-nullspace, and the reasons it reports."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_scene

from solver import meshes
from solver.materials import make_material
from solver.nonlinear import CONVERGED_ROUNDOFF, PRESETS, NonlinearSolver, reason_name
from solver.problem import Problem
from solver.simulation import run


def test_cg_gamg_preset_gives_the_lu_solution(shared_tmp):
    tips, ksp = {}, {}
    for preset in ("newton-lu", "newton-cg-gamg"):
        scene = make_scene(solver={"preset": preset},
                           time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 4})
        result = run(scene, shared_tmp / preset)
        assert result.status == "ok", preset
        tips[preset] = np.array(result.summary["probes"]["tip"])
        ksp[preset] = result.summary["ksp_its"]["total"]
    rel = np.linalg.norm(tips["newton-cg-gamg"] - tips["newton-lu"]) / np.linalg.norm(
        tips["newton-lu"])
    assert rel < 1e-7, f"CG+GAMG differs from LU by {rel:.2e}"
    assert ksp["newton-cg-gamg"] > ksp["newton-lu"], "CG iterates; LU is one solve per step"


def test_near_nullspace_is_attached_to_the_jacobian():
    scene = make_scene()
    p = Problem(scene, meshes.from_spec(scene.mesh), make_material("linear", 1e5, 0.3))
    NonlinearSolver(p)
    ns = p.J.getNearNullSpace()
    assert len(ns.getVecs()) == 6


def test_unknown_preset_lists_the_valid_names():
    scene = make_scene()
    p = Problem(scene, meshes.from_spec(scene.mesh), make_material("linear", 1e5, 0.3))
    with pytest.raises(ValueError, match="known presets: newton-lu, newton-cg-gamg"):
        NonlinearSolver(p, preset="fastest")
    assert set(PRESETS) == {"newton-lu", "newton-cg-gamg"}


def test_reason_names():
    assert reason_name(CONVERGED_ROUNDOFF) == "CONVERGED_ROUNDOFF"
    assert reason_name(-6) == "DIVERGED_LINE_SEARCH"
    assert reason_name(3) == "CONVERGED_FNORM_RELATIVE"
