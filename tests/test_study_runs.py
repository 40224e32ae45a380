"""The studies in ``studies/``, in small versions, run as users run them.

Each asserts what its study reports: observed orders two-sided with an absolute bound on the
finest level, closed forms, the stress table's statuses, the accounting of the benchmark; never
the clock (a loaded machine must not fail a test).
"""

from __future__ import annotations

import csv
import json
import math

import pytest
from conftest import run_script

pytestmark = pytest.mark.full  # minutes of studies: make test-full


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def run_study(script, out, np_, *args):
    return run_script(f"studies/{script}", out, np_, *args)


@pytest.mark.serial
def test_time_convergence_orders(tmp_path):
    proc = run_study("time_convergence.py", tmp_path, 2, "--no-docs", "--dt", str(1 / 32),
                     str(1 / 64), str(1 / 128), "--explicit-dt", "5e-5", "2.5e-5")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(tmp_path / "time_convergence.csv")
    expected = {"implicit-euler": ((0.8, 1.2), 1e-2), "bdf2": ((1.6, 3.0), 1e-3),
                "explicit-euler": ((0.7, 1.5), 1e-4)}
    for name, ((lo, hi), bound) in expected.items():
        levels = [r for r in rows if r["integrator"] == name]
        finest = levels[-1]
        order = float(finest["order"])
        assert lo < order < hi, f"{name}: observed order {order:.2f} ({levels})"
        assert float(finest["relative_error"]) < bound, f"{name}: finest error {finest}"


@pytest.mark.serial
def test_space_convergence_orders(tmp_path):
    proc = run_study("space_convergence.py", tmp_path, 2, "--no-docs", "--p1", "0.25", "0.125",
                    "0.0625", "--p2", "0.25", "0.125", "--steps", "2")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(tmp_path / "space_convergence.csv")
    expected = {"1": ((1.6, 2.4), (0.8, 1.3), 3e-4), "2": ((2.5, 3.6), (1.7, 2.4), 1e-5)}
    for degree, (l2_range, h1_range, bound) in expected.items():
        finest = [r for r in rows if r["degree"] == degree][-1]
        l2, h1 = float(finest["order_l2"]), float(finest["order_h1"])
        assert l2_range[0] < l2 < l2_range[1], f"P{degree}: L2 order {l2:.2f}"
        assert h1_range[0] < h1 < h1_range[1], f"P{degree}: H1 order {h1:.2f}"
        assert float(finest["l2"]) < bound, f"P{degree}: finest L2 error {finest['l2']}"


@pytest.mark.serial
def test_verification_against_closed_forms(tmp_path):
    proc = run_study("verification.py", tmp_path, 2, "--no-docs", "--projectile-dt", "0.04", "0.02",
                    "--beam-sizes", "0.1", "0.05", "--frequency-size", "0.1",
                    "--frequency-dt", str(1 / 50), str(1 / 200))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(tmp_path / "verification.csv")
    by = {(r["check"], r["variant"], r["quantity"]): r for r in rows}
    for dt in ("0.04", "0.02"):
        z = by[("projectile", f"dt={dt}", "z error (m)")]
        assert abs(float(z["ratio"]) - 1) < 1e-6, f"projectile z error {z}: not -g h t / 2"
        x = by[("projectile", f"dt={dt}", "x error (m)")]
        assert abs(float(x["measured"])) < 1e-10, f"projectile x error {x}"
    p2 = float(by[("euler-bernoulli", "P2 h=0.05", "tip deflection (m)")]["ratio"])
    assert 1.0 < p2 < 1.02, f"P2 deflection / (q L^4 / 8 E I) = {p2:.4f} (Timoshenko: 1.008)"
    p1 = [float(by[("euler-bernoulli", f"P1 h={h}", "tip deflection (m)")]["ratio"])
          for h in ("0.1", "0.05")]
    assert p1[0] < p1[1] < 0.8, f"P1 locks, and less under refinement: {p1}"
    for check, tol in (("frequency", 0.02), ("damping", 0.02)):
        for r in (r for r in rows if r["check"] == check):
            assert abs(float(r["ratio"]) - 1) < tol, f"{check}: {r}"
    damping = [float(r["measured"]) for r in rows if r["check"] == "damping"]
    assert damping[0] < damping[1] < 1, f"implicit Euler damps less at smaller dt: {damping}"
    assert not any(math.isnan(float(r["measured"])) for r in rows)


@pytest.mark.serial
def test_speed_vs_error_names_the_cheapest(tmp_path):
    proc = run_study("speed_vs_error.py", tmp_path, 2, "--no-docs", "--sizes", "0.1", "--dt",
                    str(1 / 30), str(1 / 60), "--end", "0.2", "--reference-size", "0.05",
                    "--reference-dt", str(1 / 240))
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = read_rows(tmp_path / "speed_vs_error.csv")
    assert {r["model"] for r in rows} == {"FEM P1", "FEM P2", "mass-spring"}
    assert len(rows) == 12, "3 models x 2 integrators x 2 steps"
    p2 = [float(r["error"]) for r in rows if r["model"] == "FEM P2"]
    p1 = [float(r["error"]) for r in rows if r["model"] == "FEM P1"]
    assert min(p2) < min(p1), f"P2 {p2} is more accurate than P1 {p1}"
    by = {(r["model"], r["integrator"], r["dt"]): float(r["error"]) for r in rows}
    for dt in {r["dt"] for r in rows}:
        assert by[("FEM P2", "bdf2", dt)] < by[("FEM P2", "implicit-euler", dt)], \
            "BDF2 has less numerical damping than implicit Euler"
    assert "cheapest below 5%" in proc.stdout and "cheapest below 1%" in proc.stdout
    assert (tmp_path / "speed_vs_error.png").stat().st_size > 1000


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_stress_suite_table(tmp_path, np_):
    proc = run_study("stress.py", tmp_path, np_, "--no-docs", "--resolution", "0.1")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "stress.csv") as f:
        rows = list(csv.DictReader(f))
    by = {(r["case"], r["variant"]): r for r in rows}
    explicit = [r for r in rows if r["case"] == "explicit-euler"]
    assert explicit[0]["status"] == "blew-up" and explicit[-1]["status"] == "ok"
    for r in rows:
        if r["case"] == "implicit-euler":
            assert r["status"] == "ok" and float(r["value"]) <= 1e-12, r
        if r["case"] in ("twist 2 turns", "dt = 1 s", "free flight") or r["case"].startswith("nu="):
            assert r["status"] == "ok", r
    for nu in ("0.49", "0.499"):
        p1, p2 = float(by[(f"nu={nu}", "P1")]["value"]), float(by[(f"nu={nu}", "P2")]["value"])
        assert p1 < 0.8 < 0.95 < p2, f"nu={nu}: P1 {p1} locks, P2 {p2} does not"
    assert abs(float(by[("inverted start", "stable-neo-hookean")]["value"]) - 1) < 0.01
    assert by[("inverted start", "neo-hookean")]["status"] == "cutback-limit"
    assert all(int(r["cutbacks"]) == 0 for r in rows if r["case"] == "dt = 1 s")
    assert float(by[("free flight", "h=1/24")]["value"]) < 1e-10


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_mass_spring_vs_fem_comparison(tmp_path, np_):
    proc = run_study("mass_spring_vs_fem.py", tmp_path, np_, "--no-docs", "--sizes", "0.1",
                    "--reference-size", "0.05")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "compare.csv") as f:
        rows = {r["model"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"mass-spring", "FEM P1 lumped", "FEM P2"}
    assert rows["mass-spring"]["dofs"] == rows["FEM P1 lumped"]["dofs"], "same vertices"
    assert float(rows["FEM P2"]["rel_error"]) < float(rows["FEM P1 lumped"]["rel_error"])
    assert (tmp_path / "mass_spring_vs_fem.png").stat().st_size > 1000


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_solver_study_table(tmp_path, np_):
    proc = run_study("solvers.py", tmp_path, np_, "--resolution", "0.1", "--cases",
                    "cantilever", "stiff", "--steps", "3", "2", "--presets", "newton-lu",
                    "newton-cg-gamg", "lbfgs", "lbfgs-reuse", "--no-docs")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "solvers.csv") as f:
        rows = list(csv.DictReader(f))
    presets = ("newton-lu", "newton-cg-gamg", "lbfgs", "lbfgs-reuse")
    assert {(r["case"], r["preset"]) for r in rows} == {
        (c, p) for c in ("cantilever", "stiff") for p in presets}
    assert len(rows) == 16, "two time steps per case"
    for r in rows:
        assert r["result"] == "ok" and r["steps"] in ("3/3", "2/2"), r
        assert float(r["diff_vs_lu"]) < 1e-8, r
        if r["preset"] == "newton-lu":
            assert float(r["diff_vs_lu"]) == 0.0
    by = {(r["case"], r["dt"], r["preset"]): r for r in rows}
    for (case, dt, preset), r in by.items():
        if preset == "lbfgs":
            lu = by[(case, dt, "newton-lu")]
            assert int(r["hessians"]) < int(lu["hessians"]), "L-BFGS factorises less often"
            assert float(r["nonlinear_per_step"]) > float(lu["nonlinear_per_step"]), r
    assert (tmp_path / "solvers.png").stat().st_size > 1000


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_benchmark_accounts_for_the_step_time(tmp_path, np_):
    proc = run_study("benchmark.py", tmp_path, np_, "--resolution", "0.1", "--steps", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((tmp_path / "benchmark.json").read_text())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert record["dofs"] == summary["dofs"] and record["ranks"] == np_
    assert record["preset"] == "auto" and record["resolved_preset"] == "newton-lu"
    assert len(record["newton_per_step"]) == 3 == len(record["ksp_per_step"])
    w = record["wall_s"]
    assert min(w["objective"], w["residual"], w["jacobian"], w["linear_solve"]) > 0
    assert 0 < record["phases_share"] <= 1.02, "a rank's phases exceed its step time"
    assert record["petsc_event_counts"]["MatLUFactorNum"] >= sum(record["newton_per_step"]), \
        "newton-lu factorises once per Newton iteration"
    assert len(record["peak_memory_mb"]) == np_ and min(record["peak_memory_mb"]) > 10
    assert "time per step" in proc.stdout and "linear_solve" in proc.stdout
    floor = record["floor_s"]  # measured on the same matrix and ranks, every part
    assert {"jacobian", "residual", "matvec", "pc_setup", "pc_apply", "floor"} <= set(floor)
    assert min(floor.values()) > 0 and "times the floor" in proc.stdout


@pytest.mark.serial
def test_scaling_study_fits_an_exponent(tmp_path):
    proc = run_study("scaling.py", tmp_path, 1, "--resolutions", "0.1", "0.05", "--steps", "2",
                     "--p2-resolutions", "0.1", "--p2-ranks", "1", "--fit-from", "0",
                     "--no-docs")
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "scaling.json").read_text())
    rows, findings = result["rows"], result["findings"]
    presets = ("newton-lu", "newton-cg-gamg", "newton-lu-reuse", "newton-cg-gamg-reuse")
    assert {(r["preset"], r["ranks"]) for r in rows if r["degree"] == 1} == {
        (p, k) for p in presets for k in (1, 2)}
    assert {r["preset"] for r in rows if r["degree"] == 2} == set(presets)
    assert len({r["dofs"] for r in rows if r["degree"] == 1}) == 2
    for r in rows:
        assert r["status"] == "ok", r
        if r["preset"] == "newton-lu":
            assert 1 <= r["ksp_per_newton"] < 2, "LU: one solve per Newton iteration"
            reused = next(q for q in rows if q["preset"] == "newton-lu-reuse"
                          and (q["dofs"], q["ranks"]) == (r["dofs"], r["ranks"]))
            assert reused["pc_built"] < r["pc_built"], "reuse factorises less often"
    # the exponent is fitted to what the clock measured (any sign on a loaded machine): the
    # test checks that it is the fit of the rows, study_tools' fit is tested on a known law
    from study_tools import power_law_exponent

    amg = [(r["dofs"], r["time_per_step_s"]) for r in rows
           if r["preset"] == "newton-cg-gamg" and r["ranks"] == 1 and r["degree"] == 1]
    assert findings["amg_exponent_p1_np1"] == pytest.approx(power_law_exponent(amg))
    assert "speedup_2_over_1_newton-cg-gamg" in findings
    assert findings["p2_over_p1_per_newton_and_dof"]["ratio"] > 0
    assert (tmp_path / "scaling.png").stat().st_size > 1000


@pytest.mark.serial
def test_reuse_study_sets_reuse_beside_the_default_before_it(tmp_path):
    proc = run_study("reuse.py", tmp_path, 1, "--resolutions", "0.1", "--steps", "3",
                     "--ranks", "1", "--presets", "newton-lu", "newton-lu-reuse", "auto",
                     "--no-docs")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {r["preset"]: r for r in json.loads((tmp_path / "reuse.json").read_text())}
    assert set(rows) == {"newton-lu", "newton-lu-reuse", "auto (newton-lu)"}, rows
    assert rows["newton-lu"]["ratio"] == 1.0, "the default before reuse is the reference"
    for r in rows.values():
        assert r["status"] == "ok" and r["newton_median"] <= 3, r
    # newton-lu factorises at every Newton iteration; reuse keeps its factorisation
    assert rows["newton-lu-reuse"]["built"] < rows["newton-lu"]["built"]
    assert "| against before |" in proc.stdout


@pytest.mark.serial
def test_the_friction_study_shows_what_a_refresh_gives(tmp_path):
    """The landing step's friction needs the refresh; the slope's acceleration does not.

    Lagged at the step's start only, the landing step has no friction; refreshed once it has a
    good part of ``mu N``.
    """
    proc = run_study("friction.py", tmp_path, 1, "--no-docs")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {int(r["friction_iterations"]): r for r in read_rows(tmp_path / "friction.csv")}
    assert float(rows[0]["landing_step_friction"]) == 0.0
    assert 0.1 < float(rows[1]["landing_step_friction"]) <= 1.02
    assert all(abs(float(r["slope_a_error"])) < 0.01 for r in rows.values())


@pytest.mark.serial
def test_adaptive_study_errors_fall_with_the_step_and_the_tolerance(tmp_path):
    proc = run_study("adaptive.py", tmp_path, 1, "--no-docs", "--scenes", "cantilever",
                     "--tolerances", "1e-2", "1e-3", "--factors", "1", "2",
                     "--reference-factor", "8", "--end", "0.25")
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = {(r["integrator"], r["run"]): r for r in read_rows(tmp_path / "adaptive.csv")}
    assert len(rows) == 8
    for integrator in ("implicit-euler", "bdf2"):
        def error(run, name=integrator):
            return float(rows[(name, run)]["error"])
        assert error("dt/2") < error("dt/1") and error("tol 0.001") < error("tol 0.01")
        assert int(rows[(integrator, "tol 0.001")]["steps"]) > int(
            rows[(integrator, "tol 0.01")]["steps"])
    assert float(rows[("bdf2", "dt/2")]["error"]) < float(rows[("implicit-euler", "dt/2")]["error"])
