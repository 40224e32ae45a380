r"""Scaling study: time per step against problem size, P1 and P2, LU and AMG, reuse off and on.

Run with ``python studies/scaling.py --out out/scaling`` (``make scaling``; it starts
``mpirun`` itself). For every degree and mesh size it runs ``studies/benchmark.py`` (the
cantilever, dt = 1/60 s, ``--steps`` steps, no XDMF) with ``newton-lu`` (MUMPS) and
``newton-cg-gamg`` (CG + GAMG with the rigid-body near-nullspace), each also with its
preconditioner kept (``newton-lu-reuse``, ``newton-cg-gamg-reuse``), P1 on ``--ranks`` ranks and
P2 on ``--p2-ranks``; then it prints a table, writes ``scaling.csv`` and ``scaling.json``, plots
time per step against dofs to ``scaling.png`` and, unless ``--no-docs``, replaces the docs page's
block between ``<!-- scaling:start -->`` and ``<!-- scaling:end -->``. It reports:

* the fitted growth exponent ``p`` of time per step ``~ dofs^p`` on the AMG path (least
  squares in log-log over the sizes with at least ``--fit-from`` dofs), per degree and ranks;
* linear iterations per Newton iteration under refinement (flat for AMG);
* the speed-up of 2 ranks over 1 at the largest size run on both;
* the smallest size at which AMG is faster than LU (the rule of the ``auto`` preset);
* P2's time per Newton iteration against P1's at about the same dofs.

LU runs stop above ``--lu-max-dofs`` (its time and memory grow superlinearly).
"""

import argparse
import json
from pathlib import Path

import numpy as np

from study_tools import (
    beam_dofs,
    finish_axes,
    markdown_table,
    power_law_exponent,
    replace_doc_block,
    run_benchmark,
    save_figure,
    subplots,
    write_csv,
)

LU, AMG = "newton-lu", "newton-cg-gamg"
PRESETS = (LU, AMG, "newton-lu-reuse", "newton-cg-gamg-reuse")

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/scaling", help="output folder")
parser.add_argument("--resolutions", type=float, nargs="+",
                    default=[0.05, 0.025, 0.0125, 0.00625], help="P1 mesh sizes (m)")
parser.add_argument("--p2-resolutions", type=float, nargs="*",
                    default=[0.05, 0.025, 0.0125, 0.008], help="P2 mesh sizes (m)")
parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2], help="ranks for P1")
parser.add_argument("--p2-ranks", type=int, nargs="+", default=[2], help="ranks for P2")
parser.add_argument("--presets", nargs="+", default=list(PRESETS))
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
parser.add_argument("--steps", type=int, default=3)
parser.add_argument("--lu-max-dofs", type=float, default=1e5,
                    help="skip LU above this many dofs")
parser.add_argument("--fit-from", type=float, default=1e4,
                    help="fit the growth exponent over sizes with at least this many dofs")
args = parser.parse_args()
OUT = Path(args.out)


def record(h, degree, ranks, preset):
    r = run_benchmark(OUT / "runs" / f"p{degree}-h{h:g}-np{ranks}-{preset}", h, preset, ranks,
                      args.steps, degree)
    print(f"P{degree} h = {h:<8g} {r['dofs']:>8d} dofs  np {ranks}  {preset:21s} "
          f"{r['time_per_step_s']:8.3f} s/step", flush=True)
    w = r["wall_s"]
    return {
        "degree": degree, "h": h, "dofs": r["dofs"], "cells": r["cells"], "ranks": ranks,
        "preset": preset, "status": r["status"], "time_per_step_s": r["time_per_step_s"],
        "time_per_newton_s": r["time_per_newton_s"], "newton_median": r["newton_median"],
        "ksp_per_newton": r["ksp_per_newton"],
        "pc_built": r["hessians"] if r["reuse"] is None else r["reuse"]["rebuilds"],
        "linear_share": w["linear_solve"] / w["steps"],
        "assembly_share": (w["objective"] + w["residual"] + w["jacobian"]) / w["steps"],
        "outside_petsc": r["outside_petsc"], "peak_memory_mb": max(r["peak_memory_mb"]),
    }


rows = []
for degree, sizes, rank_list in ((1, args.resolutions, args.ranks),
                                 (2, args.p2_resolutions, args.p2_ranks)):
    for h in sizes:
        for preset in args.presets:
            if preset.startswith("newton-lu") and beam_dofs(h, degree) > args.lu_max_dofs:
                continue
            rows.extend(record(h, degree, ranks, preset) for ranks in rank_list)


def series(preset, ranks, degree=1):
    return [r for r in rows
            if r["preset"] == preset and r["ranks"] == ranks and r["degree"] == degree]


findings = {}
for degree, rank_list in ((1, args.ranks), (2, args.p2_ranks)):
    for ranks in rank_list:
        amg = [(r["dofs"], r["time_per_step_s"]) for r in series(AMG, ranks, degree)]
        if len(amg) >= 2:
            findings[f"amg_exponent_p{degree}_np{ranks}"] = power_law_exponent(amg,
                                                                               args.fit_from)
        lu = {r["dofs"]: r["time_per_step_s"] for r in series(LU, ranks, degree)}
        faster = [d for d, t in sorted(amg) if d in lu and t < lu[d]]
        findings[f"amg_beats_lu_from_dofs_p{degree}_np{ranks}"] = faster[0] if faster else None
if 1 in args.ranks and 2 in args.ranks:
    for preset in (LU, AMG):
        one = {r["dofs"]: r["time_per_step_s"] for r in series(preset, 1)}
        two = {r["dofs"]: r["time_per_step_s"] for r in series(preset, 2)}
        common = sorted(set(one) & set(two))
        if common:
            findings[f"speedup_2_over_1_{preset}"] = {"dofs": common[-1],
                                                      "speedup": one[common[-1]] / two[common[-1]]}
amg_ksp = [r["ksp_per_newton"] for r in rows if r["preset"] == AMG]
findings["amg_ksp_per_newton_range"] = [min(amg_ksp), max(amg_ksp)] if amg_ksp else None
p1, p2 = series(AMG, args.p2_ranks[0]), series(AMG, args.p2_ranks[0], 2)
if p1 and p2:
    # P2 against P1 at the P2 size nearest the largest P1 size, per Newton iteration and dof
    big = p1[-1]
    near = min(p2, key=lambda r: abs(np.log(r["dofs"] / big["dofs"])))
    findings["p2_over_p1_per_newton_and_dof"] = {
        "p1_dofs": big["dofs"], "p2_dofs": near["dofs"],
        "ratio": (near["time_per_newton_s"] / near["dofs"])
        / (big["time_per_newton_s"] / big["dofs"])}

write_csv(rows, OUT / "scaling.csv")
(OUT / "scaling.json").write_text(json.dumps({"rows": rows, "findings": findings}, indent=2))
table = markdown_table(rows, [
    ("degree", "P", str), ("dofs", "dofs", str), ("ranks", "ranks", str),
    ("preset", "preset", str), ("time_per_step_s", "time/step (s)", "{:.3f}".format),
    ("time_per_newton_s", "time/Newton it (s)", "{:.3f}".format),
    ("newton_median", "Newton its/step", "{:g}".format),
    ("ksp_per_newton", "linear its/Newton it", "{:.1f}".format),
    ("pc_built", "PC built", str),
    ("assembly_share", "assembly", lambda v: f"{100 * v:.0f}%"),
    ("linear_share", "linear solve", lambda v: f"{100 * v:.0f}%"),
    ("outside_petsc", "outside PETSc", lambda v: f"{100 * v:.1f}%"),
    ("peak_memory_mb", "peak MiB/rank", "{:.0f}".format),
])
def rounded(value):
    """``value`` with its floats to 3 significant digits (for the docs)."""
    if isinstance(value, float):
        return float(f"{value:.3g}")
    if isinstance(value, dict):
        return {k: rounded(v) for k, v in value.items()}
    return [rounded(v) for v in value] if isinstance(value, list) else value


notes = "\n".join(f"- `{key}`: {json.dumps(rounded(value))}" for key, value in findings.items())
text = (f"Cantilever, dt = 1/60 s, {args.steps} steps (`make scaling`); \"PC built\" counts "
        f"factorisations or AMG set-ups.\n\n{table}\n\nFindings (`scaling.json`):\n\n{notes}\n")
print()
print(text)
if not args.no_docs:
    replace_doc_block("scaling", text)


fig, ax = subplots(figsize=(6.4, 4.6))
for k, (preset, degree) in enumerate((p, d) for d in (1, 2) for p in args.presets):
    for ranks in (args.ranks if degree == 1 else args.p2_ranks):
        pts = series(preset, ranks, degree)
        if pts:
            ax.loglog([r["dofs"] for r in pts], [r["time_per_step_s"] for r in pts],
                      "o-" if degree == 1 else "s--", color=f"C{k % 10}",
                      alpha=1.0 if ranks == max(args.ranks) else 0.5,
                      label=f"P{degree} {preset}, {ranks} rank{'s' if ranks > 1 else ''}")
amg = series(AMG, args.ranks[0])
if len(amg) >= 2:
    d0, t0 = amg[0]["dofs"], amg[0]["time_per_step_s"]
    ds = np.array([d0, amg[-1]["dofs"]])
    ax.loglog(ds, t0 * ds / d0, ":", color="gray", label="linear growth")
finish_axes(ax, "dofs", "time per step (s)", "cantilever, dt = 1/60 s", legend=False)
ax.legend(fontsize=6)
save_figure(fig, OUT / "scaling.png")
print(f"\nwritten to {OUT / 'scaling.csv'}, {OUT / 'scaling.json'} and {OUT / 'scaling.png'}")
