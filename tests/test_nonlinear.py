"""The step solver: presets, the near-nullspace, and the reasons it reports."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import make_problem, make_scene

from solver.nonlinear import presets
from solver.nonlinear.presets import PRESET_NAMES, PRESETS, resolve_plan
from solver.nonlinear.snes import CONVERGED_ROUNDOFF, NonlinearSolver, reason_name
from solver.scene import SceneError, with_changes, with_overrides
from solver.simulation import run

AGREEMENT = 1e-7
"""Relative agreement of converged presets after 4 steps: each solve stops at
``||F|| <= 1e-9 ||F_0||`` or at the round-off floor of ``g`` (after the step offered there, if
it lowers ``||F||``). Newton and L-BFGS with a kept factorisation agree to 1e-9 on this beam;
plain L-BFGS too (both finish with residual steps) and nonlinear CG, whose last direction is no
Newton step, to 1e-8."""


@pytest.fixture(scope="module")
def lu_reference(tmp_path_factory):
    return _run_preset("newton-lu", tmp_path_factory)


def _run_preset(preset, tmp_path_factory):
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    path = comm.bcast(str(tmp_path_factory.mktemp(preset)) if comm.rank == 0 else None)
    scene = make_scene(solver={"preset": preset},
                       time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 4,
                             "max_cutbacks": 0})
    return run(scene, path)


@pytest.mark.parametrize("preset", [p for p in PRESETS if p != "newton-lu"])
def test_every_preset_reaches_the_newton_lu_solution(preset, lu_reference, tmp_path_factory):
    result = _run_preset(preset, tmp_path_factory)
    assert result.status == "ok", f"{preset}: {result.status}"
    ref = lu_reference
    tip, tip_ref = (np.array(r.summary["probes"]["tip"]) for r in (result, ref))
    rel = np.linalg.norm(tip - tip_ref) / np.linalg.norm(tip_ref)
    assert rel < AGREEMENT, f"{preset}: tip differs from newton-lu by {rel:.2e}"
    scale = max(abs(r["elastic"]) for r in ref.rows)
    worst = max(abs(a["elastic"] - b["elastic"]) for a, b in zip(result.rows, ref.rows,
                                                                 strict=True)) / scale
    assert worst < AGREEMENT, f"{preset}: elastic energy differs by {worst:.2e}"
    norm, norm_ref = (float(np.sqrt(r.displacement.function_space.mesh.comm.allreduce(
        float(np.sum(r.displacement.x.array[:_owned(r.displacement)] ** 2)))))
        for r in (result, ref))
    assert abs(norm - norm_ref) < AGREEMENT * norm_ref, f"{preset}: |u| {norm} vs {norm_ref}"


def _owned(u):
    imap = u.function_space.dofmap.index_map
    return imap.size_local * u.function_space.dofmap.index_map_bs


def test_presets_differ_in_how_they_get_there(lu_reference, tmp_path_factory):
    """LU solves once per Newton step, CG iterates, L-BFGS factorises less, NCG never.

    L-BFGS needs more, cheaper iterations than Newton.
    """
    ref = lu_reference.summary
    steps = ref["steps"]
    cg = _run_preset("newton-cg-jacobi", tmp_path_factory).summary
    lbfgs = _run_preset("lbfgs", tmp_path_factory).summary
    ncg = _run_preset("ncg", tmp_path_factory).summary
    assert ref["ksp_its"]["total"] == ref["solver"]["evaluations"]["hessian"]
    assert cg["ksp_its"]["total"] > 5 * cg["newton_its"]["total"]
    assert lbfgs["solver"]["evaluations"]["hessian"] == steps, lbfgs["solver"]["evaluations"]
    assert lbfgs["newton_its"]["total"] > ref["newton_its"]["total"]
    assert ncg["solver"]["evaluations"]["hessian"] == 0, ncg["solver"]["evaluations"]
    assert ncg["ksp_its"]["total"] == 0


def _linear_problem():
    return make_problem(make_scene(material={"model": "linear", "youngs_modulus": 1e5,
                                             "poisson_ratio": 0.3, "density": 1000.0}))


def test_near_nullspace_is_attached_to_the_jacobian():
    p = _linear_problem()
    NonlinearSolver(p)
    ns = p.J.getNearNullSpace()
    assert len(ns.getVecs()) == 6


def test_unknown_preset_lists_the_valid_names():
    p = _linear_problem()
    names = ", ".join(["auto", *PRESETS])
    with pytest.raises(ValueError, match=f"known presets: {', '.join(PRESETS)}$"):
        NonlinearSolver(p, preset="auto")  # the builder resolves auto, not the solver
    with pytest.raises(ValueError, match=f"known presets: {names}$"):
        resolve_plan("fastest", 100)
    assert ("auto", *PRESETS) == PRESET_NAMES
    with pytest.raises(SceneError, match=f"choose one of {names}$"):
        make_scene(solver={"preset": "fastest"})
    with pytest.raises(SceneError, match=f"--preset 'fastest' is not known; choose one of {names}"):
        with_overrides(make_scene(), preset="fastest")
    assert with_overrides(make_scene(), preset="lbfgs").solver.preset == "lbfgs"


def test_auto_plans_newton_for_tiny_lbfgs_with_a_kept_factorisation_then_amg(monkeypatch,
                                                                             shared_tmp):
    assert presets.auto_plan(presets.AUTO_NEWTON_MAX_DOFS) == ("newton-lu", None)
    assert presets.auto_plan(presets.AUTO_LU_MAX_DOFS) == ("lbfgs-reuse", "newton-lu-reuse")
    assert presets.auto_plan(presets.AUTO_LU_MAX_DOFS + 1) == ("lbfgs-gamg-reuse",
                                                               "newton-cg-gamg-reuse")
    assert resolve_plan("lbfgs", 10**9) == ("lbfgs", None), "a named preset is kept, unswitched"
    # with contact, Newton only: L-BFGS's secant model cannot follow the barrier's Hessian
    assert presets.auto_plan(presets.AUTO_LU_MAX_DOFS, contact=True) == ("newton-lu", None)
    assert resolve_plan("auto", presets.AUTO_CONTACT_LU_MAX_DOFS + 1, contact=True) == (
        "newton-cg-gamg-reuse", None)
    scene = make_scene(time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 1})
    assert scene.solver.preset == "auto", "auto is the default"
    small = run(scene, shared_tmp / "small").summary["solver"]
    assert small["resolved_preset"] == "newton-lu" and small["options"]["pc_type"] == "lu"
    monkeypatch.setattr(presets, "AUTO_NEWTON_MAX_DOFS", 5)
    monkeypatch.setattr(presets, "AUTO_LU_MAX_DOFS", 10)
    large = run(scene, shared_tmp / "large").summary["solver"]
    assert large["resolved_preset"] == "lbfgs-gamg-reuse" and large["options"]["pc_type"] == "gamg"
    assert large["switched"] is None
    overridden = run(scene, shared_tmp / "o", petsc_options={"pc_type": "jacobi"}).summary
    assert overridden["solver"]["options"]["pc_type"] == "jacobi", "PETSc options override it"


def test_auto_switches_to_newton_after_a_long_lbfgs_step_and_agrees_with_newton_lu(
        monkeypatch, shared_tmp):
    scene = make_scene(time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 6})
    reference = run(with_changes(scene, {"solver.preset": "newton-lu"}), shared_tmp / "lu")
    monkeypatch.setattr(presets, "AUTO_NEWTON_MAX_DOFS", 5)
    monkeypatch.setattr(presets, "AUTO_SWITCH_ITS", 3)  # L-BFGS takes 4 or more here
    # (its solves stop at 3 iterations; the step is retried with Newton)
    result = run(scene, shared_tmp / "auto")
    switched = result.summary["solver"]["switched"]
    assert switched["from"] == "lbfgs-reuse" and switched["to"] == "newton-lu-reuse"
    assert switched["reason"] == "iterations" and switched["solve"] == 1
    assert result.summary["solver"]["resolved_preset"] == "newton-lu-reuse"
    tip, ref = (np.array(r.summary["probes"]["tip"]) for r in (result, reference))
    assert np.abs(tip - ref).max() < 1e-8 * np.abs(ref).max()


def test_reason_names():
    assert reason_name(CONVERGED_ROUNDOFF) == "CONVERGED_ROUNDOFF"
    assert reason_name(-6) == "DIVERGED_LINE_SEARCH"
    assert reason_name(3) == "CONVERGED_FNORM_RELATIVE"


def test_an_unreachable_tolerance_ends_at_the_round_off_floor(shared_tmp):
    """An rtol of 1e-14 is below what ||F|| reaches at the round-off of g.

    Without the round-off stop every step would fail the line search; with it every step
    converges there, to the solution of the default tolerance.
    """
    scene = make_scene(time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 3,
                             "max_cutbacks": 0})
    floor = run(scene, shared_tmp / "floor", petsc_options={"snes_rtol": "1e-14"})
    assert floor.status == "ok", floor.summary["solver"]["reasons"]
    assert floor.summary["solver"]["reasons"] == {"CONVERGED_ROUNDOFF": 3}
    default = run(scene, shared_tmp / "default")
    tip, ref = (np.array(r.summary["probes"]["tip"]) for r in (floor, default))
    assert np.linalg.norm(tip - ref) < 1e-8 * np.linalg.norm(ref)


def test_large_steps_reverse_ascent_directions(shared_tmp):
    """Dt = 1 s on the soft cantilever: negative curvature turns Newton directions uphill."""
    scene = make_scene(time={"integrator": "implicit-euler", "dt": 1.0, "steps": 3,
                             "max_cutbacks": 0})
    result = run(scene, shared_tmp)
    assert result.status == "ok", result.summary["solver"]
    solver = result.summary["solver"]
    assert solver["reversed_directions"] >= 1, "an uphill Newton direction was reversed"
    assert solver["shortened_directions"] >= 1, "a direction inverting elements was shortened"


def test_auto_finishes_the_twist_that_lbfgs_alone_cannot(monkeypatch, shared_tmp):
    """The twisted beam (the stress suite's case): L-BFGS's line search fails on it.

    ``lbfgs-reuse`` alone fails even after a cutback; auto retries the step with Newton and
    runs without any.
    """
    import math

    monkeypatch.setattr(presets, "AUTO_NEWTON_MAX_DOFS", 5)
    twist = make_scene(
        gravity=None, time={"integrator": "implicit-euler", "dt": 0.025,
                            "steps": 3, "max_cutbacks": 1},
        dirichlet=[{"group": "xmin"}, {"group": "xmax", "rotation": {
            "axis": [1, 0, 0], "center": [1, 0.05, 0.05], "rate": 2 * math.pi}}])
    alone = run(with_changes(twist, {"solver.preset": "lbfgs-reuse"}), shared_tmp / "lbfgs")
    assert alone.status == "cutback-limit"
    result = run(twist, shared_tmp / "auto")
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    switched = result.summary["solver"]["switched"]
    assert switched["to"] == "newton-lu-reuse" and switched["reason"] == "failure"


@pytest.mark.serial  # the fault needs PETSc's own LU, which is serial
def test_a_step_whose_linear_solve_fails_is_solved_again_before_a_cutback(monkeypatch,
                                                                          shared_tmp):
    """``newton-lu`` whose factorisation breaks down at every pivot (a fault injected).

    Every linear solve fails (``DIVERGED_LINEAR_SOLVE``); the step is solved again by
    :data:`solver.nonlinear.presets.LINEAR_FALLBACK`'s preset, another kind of linear solver: no
    cutback, the solution of a run without the fault, and the retries counted in
    ``summary.json``.
    """
    preset = "newton-lu"
    scene = make_scene(solver={"preset": preset},
                       time={"integrator": "implicit-euler", "dt": 1 / 60, "steps": 3,
                             "max_cutbacks": 0})
    clean = run(scene, shared_tmp / "clean")
    # PETSc's LU, every pivot counted as zero: the factorisation fails, no direction
    monkeypatch.setitem(presets.PRESETS, preset, {
        **PRESETS[preset], "pc_factor_mat_solver_type": "petsc",
        "pc_factor_zeropivot": "1e300"})
    faulty = run(scene, shared_tmp / "faulty")
    assert faulty.status == "ok" and faulty.summary["cutbacks"] == 0, faulty.summary["solver"]
    fallbacks = faulty.summary["solver"]["linear_fallbacks"]
    assert fallbacks["to"] == presets.LINEAR_FALLBACK[preset]
    assert fallbacks["steps"] >= 1 and fallbacks["recovered"] == fallbacks["steps"]
    assert clean.summary["solver"]["linear_fallbacks"]["steps"] == 0
    u, v = (np.array([r["com_z"] for r in res.rows]) for res in (clean, faulty))
    assert np.allclose(u, v, rtol=1e-7, atol=1e-12)
