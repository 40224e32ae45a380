r"""Preconditioner reuse and ``auto`` against the presets before them, side by side.

Run with ``python studies/reuse.py --out out/bench`` (part of ``make bench``; it starts
``mpirun`` itself). For every mesh size it runs ``studies/benchmark.py`` (the P1 cantilever,
neo-Hookean, dt = 1/60 s, ``--steps`` steps, ``--ranks`` ranks) with each preset of
``--presets`` and prints one table: time per step, its ratio to the default before
preconditioner reuse (``newton-lu`` up to 20000 dofs, ``newton-cg-gamg`` above: the rule
``auto`` had), Newton (or L-BFGS) iterations per step, how often the preconditioner was built,
the time of a Newton iteration against its floor (see ``studies/benchmark.py``) and the peak
memory per rank. It writes ``reuse.csv`` and ``reuse.json`` to ``--out`` and, unless
``--no-docs``, replaces the docs page's block between ``<!-- bench:start -->`` and
``<!-- bench:end -->``.

Presets that factorise at every Newton iteration are skipped above ``--newton-lu-max-dofs``
and every factorising preset above ``--lu-max-dofs`` (time and memory).
"""

import argparse
import json
from pathlib import Path

from solver.nonlinear.presets import AUTO_LU_MAX_DOFS

from study_tools import (
    beam_dofs,
    markdown_table,
    replace_doc_block,
    run_benchmark,
    write_csv,
)

PRESETS = ["newton-lu", "newton-cg-gamg", "newton-lu-reuse", "newton-cg-gamg-reuse",
           "lbfgs-reuse", "lbfgs-gamg-reuse", "auto"]
NEWTON_LU = ("newton-lu", "newton-lu-reuse")
FACTORISING = (*NEWTON_LU, "lbfgs-reuse")

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/bench", help="output folder")
parser.add_argument("--resolutions", type=float, nargs="+", default=[0.0125, 0.00625],
                    help="mesh sizes (m)")
parser.add_argument("--presets", nargs="+", default=PRESETS)
parser.add_argument("--steps", type=int, default=10)
parser.add_argument("--ranks", type=int, default=2)
parser.add_argument("--newton-lu-max-dofs", type=float, default=5e4)
parser.add_argument("--lu-max-dofs", type=float, default=2e5)
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)


def before(dofs):
    """The preset ``auto`` stood for before preconditioner reuse (the same size boundary)."""
    return "newton-lu" if dofs <= AUTO_LU_MAX_DOFS else "newton-cg-gamg"


def skipped(preset, h):
    dofs = beam_dofs(h)
    return (preset in NEWTON_LU and dofs > args.newton_lu_max_dofs) or \
        (preset in FACTORISING and dofs > args.lu_max_dofs)


def built(record):
    """How often the preconditioner was built: the rules' rebuilds, else every Jacobian."""
    if record["reuse"] is None:
        return record["hessians"]
    earlier = (record["switched"] or {}).get("reuse_before") or {}
    return record["reuse"]["rebuilds"] + earlier.get("rebuilds", 0)


rows = []
for h in args.resolutions:
    records = {}
    for preset in args.presets:
        if skipped(preset, h):
            continue
        r = run_benchmark(OUT / "runs" / f"h{h:g}-{preset}", h, preset, args.ranks, args.steps)
        records[preset] = r
        print(f"h = {h:<8g} {r['dofs']:>8d} dofs  {preset:21s} {r['resolved_preset']:21s} "
              f"{r['time_per_step_s']:8.3f} s/step", flush=True)
    base = records.get(before(next(iter(records.values()))["dofs"])) if records else None
    for preset, r in records.items():
        name = preset if preset != "auto" else f"auto ({r['resolved_preset']})"
        if r["switched"]:
            name += f" [switched: {r['switched']['reason']}]"
        rows.append({
            "dofs": r["dofs"], "preset": name, "status": r["status"],
            "time_per_step_s": r["time_per_step_s"],
            "ratio": r["time_per_step_s"] / base["time_per_step_s"] if base else float("nan"),
            "newton_median": r["newton_median"], "newton_max": max(r["newton_per_step"]),
            "built": built(r), "time_per_newton_s": r["time_per_newton_s"],
            "newton_over_floor": r["newton_over_floor"], "floor_s": r["floor_s"]["floor"],
            "peak_memory_mb": max(r["peak_memory_mb"]),
        })

write_csv(rows, OUT / "reuse.csv")
(OUT / "reuse.json").write_text(json.dumps(rows, indent=2) + "\n")
table = markdown_table(rows, [
    ("dofs", "dofs", str), ("preset", "preset", str), ("status", "status", str),
    ("time_per_step_s", "time/step (s)", "{:.3f}".format),
    ("ratio", "against before", "{:.2f}".format),
    ("newton_median", "its/step (median)", "{:g}".format), ("newton_max", "max", str),
    ("built", "PC built", str),
    ("time_per_newton_s", "time/it (s)", "{:.4f}".format),
    ("floor_s", "floor (s)", "{:.4f}".format),
    ("newton_over_floor", "it / floor", "{:.2f}".format),
    ("peak_memory_mb", "peak MiB/rank", "{:.0f}".format),
])
text = (f"P1 cantilever, neo-Hookean, dt = 1/60 s, {args.steps} steps, {args.ranks} ranks "
        f"(`python studies/reuse.py`, part of `make bench`); \"against before\" is the time per "
        f"step over that of the default before reuse (`newton-lu` up to 20000 dofs, "
        f"`newton-cg-gamg` above), measured in the same run.\n\n{table}\n")
print()
print(text)
if not args.no_docs:
    replace_doc_block("bench", text)
print(f"written to {OUT / 'reuse.csv'} and {OUT / 'reuse.json'}")
