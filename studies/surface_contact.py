"""The cost of the mesh's contact with itself against the size of its surface.

Two plates 0.5 mm apart (``meshes/two_plates.geo``: every vertex of the facing faces is in
contact range, a resting block's worst case), the lower one clamped, the upper one pressed on
it by gravity; a few implicit-Euler steps at mesh sizes that give about 1e3, 1e4 and 1e5
surface vertices, on 1 and 2 ranks. Per run: surface vertices, dofs, Newton iterations per
step, wall time per step (the run without meshing and compiling), the share of it spent in
the contact term, and that share by part (:class:`solver.contact.surface.Clock`: the gathering
of the surface positions, the rank's band and its pairs, the barrier and its derivatives, the
ranks' shares summed and sent to the rows' owners, their assembly, each step's reserved
pattern, the continuous collision detection).

Usage: ``python studies/surface_contact.py --out out/surface`` (``make surface``); prints the
table, writes it as CSV and replaces the block ``surface`` of ``docs/contact.md``.
"""

import argparse
import json
import sys
from pathlib import Path

from study_tools import ROOT, markdown_table, publish, run_on_ranks, write_csv

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/surface", help="output folder")
parser.add_argument("--resolutions", type=float, nargs="+", default=[0.02, 0.006, 0.002],
                    help="mesh sizes (m)")
parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
parser.add_argument("--steps", type=int, default=2)
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
OUT.mkdir(parents=True, exist_ok=True)

SCENE = """[mesh]
file = "{geo}"
resolution = {h}
[material]
model = "neo-hookean"
youngs_modulus = 1e6
poisson_ratio = 0.3
density = 1000.0
[time]
integrator = "implicit-euler"
dt = 0.01
steps = {steps}
[gravity]
acceleration = [0.0, 0.0, -9.81]
[[dirichlet]]
group = "bottom"
[contact]
distance = 1e-3
self = true
[output]
xdmf = false
"""


def one(h: float, ranks: int) -> dict:
    folder = OUT / f"h{h:g}_n{ranks}"
    scene = OUT / f"plates_{h:g}.toml"
    scene.write_text(SCENE.format(geo=ROOT / "meshes" / "two_plates.geo", h=h,
                                  steps=args.steps))
    run_on_ranks([sys.executable, "-m", "solver", "run", str(scene), "--out", str(folder),
                  "--overwrite", "--quiet"], ranks, "surface contact run")
    s = json.loads((folder / "summary.json").read_text())
    w = s["wall_s"]
    stepping = w["total"] - w["mesh"] - w["compile"]
    parts = {f"{k}_share": v / stepping for k, v in s["self_contact"]["wall_s_parts"].items()}
    return {"h": h, "ranks": ranks, "surface_vertices": s["self_contact"]["surface_vertices"],
            "dofs": s["dofs"], "newton_per_step": s["newton_its"]["mean"],
            "wall_per_step": stepping / s["steps"],
            "contact_share": s["self_contact"]["wall_s"] / stepping, **parts}


PARTS = ("gather", "pairs", "barrier", "communication", "assembly", "reserve", "ccd")
"""The contact's parts (``summary.json`` ``self_contact.wall_s_parts``), as in the table."""


rows = [one(h, n) for h in args.resolutions for n in args.ranks]
write_csv(rows, OUT / "surface_contact.csv")
publish("surface", [markdown_table(rows, [
    ("surface_vertices", "surface vertices", str), ("dofs", "dofs", str),
    ("ranks", "ranks", str), ("newton_per_step", "Newton its/step", "{:.1f}".format),
    ("wall_per_step", "wall per step (s)", "{:.2f}".format),
    ("contact_share", "contact share", lambda v: f"{100 * v:.0f}%"),
    *[(f"{k}_share", k, lambda v: f"{100 * v:.1f}%") for k in PARTS],
])], not args.no_docs)
