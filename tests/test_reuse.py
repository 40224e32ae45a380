"""Preconditioner reuse: the refresh rule's decisions and what a reused one converges to.

A reused factorisation changes the cost of a step, not its answer.
"""

from __future__ import annotations

from mpi4py import MPI

import numpy as np
import pytest
from conftest import make_scene

from solver.nonlinear.reuse import RefreshRule
from solver.scene import with_changes
from solver.simulation import run


def test_the_rule_rebuilds_first_then_on_aging_on_a_new_dt_and_after_failures():
    rule = RefreshRule(max_krylov=30, growth=4.0, floor=12)
    assert rule.rebuild_now()  # the first Jacobian
    assert not rule.rebuild_now()
    rule.linear_solve(1, True)  # fresh factorisation: one iteration
    rule.linear_solve(6, True)
    assert not rule.rebuild_now()  # aged a little: kept
    rule.linear_solve(13, True)  # above max(4 * 1, 12)
    assert rule.rebuild_now() and not rule.rebuild_now()
    rule.linear_solve(2, True)
    rule.linear_solve(31, True)  # above max_krylov, whatever the growth
    assert rule.rebuild_now()
    rule.step_size(0.01)
    assert not rule.rebuild_now()
    rule.step_size(0.005)  # a cutback
    assert rule.rebuild_now()
    rule.linear_solve(3, False)  # a Krylov solve that failed
    assert rule.rebuild_now()
    assert rule.reasons == {"first": 1, "growth": 1, "iterations": 1, "dt": 1, "diverged": 1}


def test_the_rule_rebuilds_once_the_aged_preconditioner_has_cost_a_rebuild():
    rule = RefreshRule(max_krylov=100, growth=100.0, floor=100)
    rule.rebuild_now()
    rule.rebuild_s = 0.9  # the factorisation took 0.9 s
    rule.linear_solve(2, True, seconds=0.02)  # 10 ms per iteration, the baseline
    for _ in range(4):
        rule.linear_solve(22, True, seconds=0.22)  # 20 extra iterations: 0.2 s each time
        assert not rule.rebuild_now()
    rule.linear_solve(22, True, seconds=0.22)  # 1.0 s lost in all: more than a rebuild
    assert rule.rebuild_now() and rule.reasons["cost"] == 1


@pytest.mark.parametrize("preset", ["newton-lu-reuse", "newton-cg-gamg-reuse", "lbfgs-reuse",
                                    "lbfgs-gamg-reuse"])
def test_reuse_converges_to_the_same_state_as_newton_lu(preset, tmp_path):
    base = with_changes(make_scene(), {"time.steps": 10})
    reference = run(with_changes(base, {"solver.preset": "newton-lu"}), tmp_path / "lu",
                    MPI.COMM_WORLD)
    reused = run(with_changes(base, {"solver.preset": preset}), tmp_path / "reuse",
                 MPI.COMM_WORLD)
    tip = np.array(reference.summary["probes"]["tip"])
    # the same state to the SNES tolerance (L-BFGS converges to it along another path, and
    # finishes with residual steps on its kept factorisation)
    assert np.abs(np.array(reused.summary["probes"]["tip"]) - tip).max() < 1e-8 * abs(tip).max()
    counts = reused.summary["solver"]["reuse"]
    if preset.startswith("newton"):  # Newton's iterations are unchanged, its factorisations not
        assert reused.summary["newton_its"]["total"] == reference.summary["newton_its"]["total"]
        assert 1 <= counts["rebuilds"] < reused.summary["newton_its"]["total"]
    else:
        assert 1 <= counts["rebuilds"] < reused.summary["steps"]


def test_reuse_survives_a_one_second_step(tmp_path):
    """One-second steps on the soft beam converge with reuse to newton-lu's state.

    The factorisation ages fast (large deformation) and is rebuilt by the rule; no cutbacks.
    """
    scene = with_changes(make_scene(), {"time.dt": 1.0, "time.steps": 2,
                                        "material.youngs_modulus": 1e5,
                                        "solver.preset": "newton-lu-reuse"})
    result = run(scene, tmp_path / "out", MPI.COMM_WORLD)
    assert result.status == "ok"
    reference = run(with_changes(scene, {"solver.preset": "newton-lu"}), tmp_path / "lu",
                    MPI.COMM_WORLD)
    # the same minimiser to the SNES tolerance (rtol 1e-9 of a residual that starts huge)
    assert np.allclose(result.summary["probes"]["tip"], reference.summary["probes"]["tip"],
                       rtol=1e-5, atol=1e-7)
    assert result.summary["cutbacks"] == reference.summary["cutbacks"] == 0


def test_a_step_the_kept_factorisation_fails_is_retried_fresh_before_any_cutback(tmp_path):
    """A starved solve with an aged factorisation fails; fresh factorisations rescue it.

    One CG iteration on an aged factorisation is not a Newton step: three iterations do not
    converge, so each step falls back to fresh factorisations (which converge in two).
    """
    scene = with_changes(make_scene(), {"time.steps": 6, "solver.preset": "newton-lu-reuse"})
    starved = {"ksp_max_it": "1", "snes_max_it": "3"}
    result = run(scene, tmp_path / "reuse", MPI.COMM_WORLD, petsc_options=starved)
    reference = run(with_changes(scene, {"solver.preset": "newton-lu"}), tmp_path / "lu",
                    MPI.COMM_WORLD)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    assert result.summary["solver"]["reuse"]["fallbacks"] >= 3
    tip, ref = (np.array(r.summary["probes"]["tip"]) for r in (result, reference))
    assert np.abs(tip - ref).max() < 1e-8 * np.abs(ref).max()


def test_a_granted_rebuild_that_did_not_happen_is_asked_for_again_and_not_counted():
    rule = RefreshRule()
    assert rule.rebuild_now() and rule.rebuilds == 1
    rule.not_built()  # the solve needed no iteration: nothing was assembled
    assert rule.rebuilds == 0 and dict(rule.reasons) == {}
    assert rule.rebuild_now(), "the next solve builds it"
    assert rule.rebuilds == 1 and dict(rule.reasons) == {"first": 1}
    assert not rule.rebuild_now()
