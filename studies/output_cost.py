r"""Output cost per step against the length of a run: it must not grow with the run.

Run with ``python studies/output_cost.py --out out/output`` (``make output-cost``). It runs the
demo cantilever (mesh size ``--resolution``, XDMF every step) for each of ``--steps`` and
reports the output time per step from ``summary.json`` (``wall_s.output``: rows, probes and
fields): flat when writing step n costs the same for every n. Prints a table and writes
``output_cost.json``.
"""

import argparse
import json
from pathlib import Path

from mpi4py import MPI

from solver.simulation import run

from study_tools import beam, markdown_table

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/output", help="output folder")
parser.add_argument("--resolution", type=float, default=0.1, help="mesh size (m)")
parser.add_argument("--steps", type=int, nargs="+", default=[100, 1000, 10000])
args = parser.parse_args()
OUT = Path(args.out)

rows = []
for steps in args.steps:
    scene = beam({"mesh.resolution": args.resolution, "time.steps": steps,
                  "output.xdmf": True, "output.every": 1})
    summary = run(scene, OUT / "runs" / f"n{steps}").summary
    rows.append({"steps": steps, "dofs": summary["dofs"],
                 "output_ms_per_step": 1e3 * summary["wall_s"]["output"] / steps,
                 "step_ms": 1e3 * summary["wall_s"]["total"] / steps})
if MPI.COMM_WORLD.rank == 0:
    print(markdown_table(rows, [("steps", "steps", str), ("dofs", "dofs", str),
                                ("output_ms_per_step", "output per step (ms)", "{:.2f}".format),
                                ("step_ms", "total per step (ms)", "{:.2f}".format)]))
    first, last = rows[0]["output_ms_per_step"], rows[-1]["output_ms_per_step"]
    print(f"\noutput per step at {rows[-1]['steps']} steps / at {rows[0]['steps']}: "
          f"{last / first:.2f}")
    (OUT / "output_cost.json").write_text(json.dumps(rows, indent=2))
