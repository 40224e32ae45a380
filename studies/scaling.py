r"""Scaling study: time per step against problem size, for LU and AMG, on 1 and 2 ranks.

Run with ``python studies/scaling.py --out out/scaling`` (``make scaling``; it starts
``mpirun`` itself). For every mesh size it runs ``studies/benchmark.py`` (the P1 cantilever,
dt = 1/60 s, ``--steps`` steps, no XDMF) with the presets ``newton-lu`` (MUMPS) and
``newton-cg-gamg`` (CG + GAMG with the rigid-body near-nullspace) on 1 and 2 ranks, then prints
a table, writes ``scaling.csv`` and plots time per step against dofs to ``scaling.png``. It
reports:

* the fitted growth exponent ``p`` of time per step ``~ dofs^p`` on the AMG path (least
  squares in log-log over the sizes with at least ``--fit-from`` dofs);
* linear iterations per Newton iteration under refinement (flat for AMG);
* the speed-up of 2 ranks over 1 at the largest size run on both;
* the smallest size at which AMG is faster than LU (the rule of the ``auto`` preset).

LU runs stop above ``--lu-max-dofs`` (its time and memory grow superlinearly).
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from study_tools import (
    finish_axes,
    markdown_table,
    power_law_exponent,
    save_figure,
    subplots,
    write_csv,
)

ROOT = Path(__file__).resolve().parents[1]

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/scaling", help="output folder")
parser.add_argument("--resolutions", type=float, nargs="+",
                    default=[0.05, 0.025, 0.0125, 0.00625], help="mesh sizes (m)")
parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
parser.add_argument("--steps", type=int, default=3)
parser.add_argument("--lu-max-dofs", type=float, default=3e5,
                    help="skip LU above this many dofs")
parser.add_argument("--fit-from", type=float, default=1e4,
                    help="fit the growth exponent over sizes with at least this many dofs")
args = parser.parse_args()
OUT = Path(args.out)


def estimated_dofs(h):
    """P1 dofs of the 1 x 0.1 x 0.1 box at mesh size h (gmsh puts about 1/h nodes per m)."""
    return 3 * (1 / h + 1) * (0.1 / h + 1) ** 2


def benchmark(h, ranks, preset):
    out = OUT / "runs" / f"h{h:g}-np{ranks}-{preset}"
    cmd = [sys.executable, str(ROOT / "studies" / "benchmark.py"), "--out", str(out),
           "--resolution", str(h), "--steps", str(args.steps), "--preset", preset]
    if ranks > 1:
        cmd = ["mpirun", "-n", str(ranks), *cmd]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark failed ({' '.join(cmd)}):\n{proc.stderr[-2000:]}")
    return json.loads((out / "benchmark.json").read_text())


rows = []
for h in args.resolutions:
    for preset in ("newton-lu", "newton-cg-gamg"):
        if preset == "newton-lu" and estimated_dofs(h) > args.lu_max_dofs:
            continue
        for ranks in args.ranks:
            r = benchmark(h, ranks, preset)
            rows.append({
                "h": h, "dofs": r["dofs"], "cells": r["cells"], "ranks": ranks,
                "preset": preset, "status": r["status"],
                "time_per_step_s": r["time_per_step_s"],
                "time_per_newton_s": r["time_per_newton_s"],
                "newton_median": r["newton_median"], "ksp_per_newton": r["ksp_per_newton"],
                "linear_share": r["wall_s"]["linear_solve"] / r["wall_s"]["steps"],
                "assembly_share": (r["wall_s"]["objective"] + r["wall_s"]["residual"]
                                   + r["wall_s"]["jacobian"]) / r["wall_s"]["steps"],
                "outside_petsc": r["outside_petsc"],
                "peak_memory_mb": max(r["peak_memory_mb"]),
            })
            print(f"h = {h:<8g} {r['dofs']:>8d} dofs  np {ranks}  {preset:15s} "
                  f"{r['time_per_step_s']:8.3f} s/step", flush=True)


findings = {}
for ranks in args.ranks:
    amg = [(r["dofs"], r["time_per_step_s"]) for r in rows
           if r["preset"] == "newton-cg-gamg" and r["ranks"] == ranks]
    findings[f"amg_exponent_np{ranks}"] = power_law_exponent(amg, args.fit_from)
    lu = {r["dofs"]: r["time_per_step_s"] for r in rows
          if r["preset"] == "newton-lu" and r["ranks"] == ranks}
    faster = [d for d, t in sorted(amg) if d in lu and t < lu[d]]
    findings[f"amg_beats_lu_from_dofs_np{ranks}"] = faster[0] if faster else None
if 1 in args.ranks and 2 in args.ranks:
    for preset in ("newton-lu", "newton-cg-gamg"):
        one = {r["dofs"]: r["time_per_step_s"] for r in rows
               if r["preset"] == preset and r["ranks"] == 1}
        two = {r["dofs"]: r["time_per_step_s"] for r in rows
               if r["preset"] == preset and r["ranks"] == 2}
        common = sorted(set(one) & set(two))
        if common:
            findings[f"speedup_2_over_1_{preset}"] = {"dofs": common[-1],
                                                      "speedup": one[common[-1]] / two[common[-1]]}
amg_ksp = [r["ksp_per_newton"] for r in rows if r["preset"] == "newton-cg-gamg"]
findings["amg_ksp_per_newton_range"] = [min(amg_ksp), max(amg_ksp)] if amg_ksp else None

write_csv(rows, OUT / "scaling.csv")
(OUT / "scaling.json").write_text(json.dumps({"rows": rows, "findings": findings}, indent=2))
print()
print(markdown_table(rows, [
    ("dofs", "dofs", str), ("ranks", "ranks", str), ("preset", "preset", str),
    ("time_per_step_s", "time/step (s)", "{:.3f}".format),
    ("time_per_newton_s", "time/Newton it (s)", "{:.3f}".format),
    ("newton_median", "Newton its/step", "{:g}".format),
    ("ksp_per_newton", "linear its/Newton it", "{:.1f}".format),
    ("assembly_share", "assembly", lambda v: f"{100 * v:.0f}%"),
    ("linear_share", "linear solve", lambda v: f"{100 * v:.0f}%"),
    ("outside_petsc", "outside PETSc", lambda v: f"{100 * v:.1f}%"),
    ("peak_memory_mb", "peak MiB/rank", "{:.0f}".format),
]))
print()
for key, value in findings.items():
    print(f"{key}: {value}")


fig, ax = subplots(figsize=(6, 4.2))
for k, preset in enumerate(("newton-lu", "newton-cg-gamg")):
    for ranks in args.ranks:
        pts = [r for r in rows if r["preset"] == preset and r["ranks"] == ranks]
        if pts:
            ax.loglog([r["dofs"] for r in pts], [r["time_per_step_s"] for r in pts],
                      "o-" if ranks == 1 else "s--", color=f"C{k}",
                      label=f"{preset}, {ranks} rank{'s' if ranks > 1 else ''}")
amg = [r for r in rows if r["preset"] == "newton-cg-gamg" and r["ranks"] == args.ranks[0]]
if len(amg) >= 2:
    d0, t0 = amg[0]["dofs"], amg[0]["time_per_step_s"]
    ds = np.array([d0, amg[-1]["dofs"]])
    ax.loglog(ds, t0 * ds / d0, ":", color="gray", label="linear growth")
finish_axes(ax, "dofs", "time per step (s)", "P1 cantilever, dt = 1/60 s")
save_figure(fig, OUT / "scaling.png")
print(f"\nwritten to {OUT / 'scaling.csv'}, {OUT / 'scaling.json'} and {OUT / 'scaling.png'}")
