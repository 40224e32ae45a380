"""Small versions of the convergence and verification studies, run as users run them.

Each asserts observed orders two-sided, an absolute bound on the finest level and the
closed-form agreements, with the measured values in the failure messages.
"""

from __future__ import annotations

import csv
import math

import pytest
from test_demos import run_demo


def read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.serial
def test_time_convergence_orders(tmp_path):
    proc = run_demo("study_time_convergence.py", tmp_path, 2, "--dt", str(1 / 32), str(1 / 64),
                    str(1 / 128), "--explicit-dt", "5e-5", "2.5e-5")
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
    proc = run_demo("study_space_convergence.py", tmp_path, 2, "--p1", "0.25", "0.125",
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
    proc = run_demo("study_verification.py", tmp_path, 2, "--projectile-dt", "0.04", "0.02",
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
    proc = run_demo("study_speed_vs_error.py", tmp_path, 2, "--sizes", "0.1", "--dt",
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
    assert any(r["pareto"] == "True" for r in rows)
    assert "cheapest below 5%" in proc.stdout and "cheapest below 1%" in proc.stdout
    assert (tmp_path / "speed_vs_error.png").stat().st_size > 1000
