"""The demos are tested as users run them: serially and under ``mpirun -n 2``."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, mpi_env


def run_demo(script: str, out, np_: int, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, str(ROOT / "demos" / script), "--out", str(out), *args]
    if np_ > 1:
        cmd = ["mpirun", "-n", str(np_), *cmd]
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env, cwd=ROOT,
                          check=False)


@pytest.mark.serial
def test_cantilever_demo_serial_and_two_ranks(tmp_path):
    tips = []
    for np_ in (1, 2):
        out = tmp_path / f"np{np_}"
        proc = run_demo("cantilever.py", out, np_, "--steps", "6")
        assert proc.returncode == 0, proc.stderr
        assert "status      ok" in proc.stdout and "newton" in proc.stdout, proc.stdout
        summary = json.loads((out / "summary.json").read_text())
        assert summary["steps"] == 6 and summary["versions"]["mpi_ranks"] == np_
        assert (out / "displacement.xdmf").is_file() and (out / "displacement.h5").is_file()
        tips.append(np.array(summary["probes"]["tip"]))
    assert tips[0][2] < -0.05, "the tip falls under gravity"
    assert np.linalg.norm(tips[1] - tips[0]) < 1e-8 * np.linalg.norm(tips[0])


@pytest.mark.serial
@pytest.mark.parametrize("np_", [1, 2])
def test_stress_suite_table(tmp_path, np_):
    proc = run_demo("stress_tests.py", tmp_path, np_, "--resolution", "0.1")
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
    proc = run_demo("mass_spring_vs_fem.py", tmp_path, np_, "--sizes", "0.1",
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
    proc = run_demo("study_solvers.py", tmp_path, np_, "--resolution", "0.1", "--cases",
                    "cantilever", "stiff", "--steps", "3", "2", "--presets", "newton-lu",
                    "newton-cg-gamg", "lbfgs")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(tmp_path / "solvers.csv") as f:
        rows = list(csv.DictReader(f))
    assert {(r["case"], r["preset"]) for r in rows} == {
        (c, p) for c in ("cantilever", "stiff") for p in ("newton-lu", "newton-cg-gamg", "lbfgs")}
    assert len(rows) == 12, "two time steps per case"
    for r in rows:
        assert r["result"] == "ok" and r["steps"] in ("3/3", "2/2"), r
        assert float(r["diff_vs_lu"]) < 1e-6, r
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
    proc = run_demo("benchmark.py", tmp_path, np_, "--resolution", "0.1", "--steps", "3")
    assert proc.returncode == 0, proc.stderr[-3000:]
    record = json.loads((tmp_path / "benchmark.json").read_text())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert record["dofs"] == summary["dofs"] and record["ranks"] == np_
    assert record["preset"] == "auto" and record["resolved_preset"] == "newton-lu"
    assert len(record["newton_per_step"]) == 3 == len(record["ksp_per_step"])
    w = record["wall_s"]
    inside = w["objective"] + w["residual"] + w["jacobian"] + w["linear_solve"]
    assert 0 < inside <= 1.02 * w["steps"], f"phases {inside} exceed the step time {w['steps']}"
    assert w["pc_setup"] <= w["linear_solve"], "the factorisation is part of the linear solve"
    assert abs(record["time_per_step_s"] * 3 - w["steps"]) < 1e-9
    assert 0.0 <= record["outside_petsc"] < 1.0
    assert len(record["peak_memory_mb"]) == np_ and min(record["peak_memory_mb"]) > 10
    assert "time per step" in proc.stdout and "linear_solve" in proc.stdout


@pytest.mark.serial
def test_scaling_study_fits_an_exponent(tmp_path):
    env = {**os.environ, **mpi_env(), "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "demos" / "study_scaling.py"), "--out", str(tmp_path),
         "--resolutions", "0.1", "0.05", "--steps", "2", "--fit-from", "0"],
        capture_output=True, text=True, timeout=600, env=env, cwd=ROOT, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "scaling.json").read_text())
    rows, findings = result["rows"], result["findings"]
    assert {(r["preset"], r["ranks"]) for r in rows} == {
        (p, k) for p in ("newton-lu", "newton-cg-gamg") for k in (1, 2)}
    assert len({r["dofs"] for r in rows}) == 2
    for r in rows:
        assert r["status"] == "ok", r
        if r["preset"] == "newton-lu":
            assert 1 <= r["ksp_per_newton"] < 2, "LU: one solve per Newton iteration"
    assert np.isfinite(findings["amg_exponent_np1"]) and findings["amg_exponent_np1"] > 0
    assert "speedup_2_over_1_newton-cg-gamg" in findings
    assert (tmp_path / "scaling.png").stat().st_size > 1000
