# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # A mat twisted until it folds onto itself
#
# This demo illustrates how to:
#
# - drive a body by rotations of its ends (`[[dirichlet]] rotation = { axis, center, rate }`);
# - let a body touch itself (`[contact] self = true`): its own surface triangles, edges and
#   vertices repel each other through the IPC barrier once closer than $\hat d$;
# - read the torque the twist needs from the reaction moments of the driven ends
#   (`reaction_moment_<group>_x` in `steps.csv`), and the pairs in contact
#   (`self_contacts`).
#
# Run it with `mpirun -n 2 python demos/twist.py --out out/twist`; look at it with
# `python -m solver render out/twist --frames --field displacement`.
#
# ## The twist
#
# The ends of the mat turn in opposite directions about its axis, so the twist grows by two
# turns per second. First the mat twists as a ribbon; when the twist is large it folds, and the
# folds meet. Every step's states are free of intersections: the step filter cuts each Newton
# direction, and the path from the step's start to its first guess, at the first contact of
# any two primitives (continuous collision detection), so `min_distance` stays positive.

# +
import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene
from solver.simulation import run

parser = argparse.ArgumentParser(description="A mat twisted until it folds onto itself.")
parser.add_argument("--out", default="out/twist", help="output folder")
args = parser.parse_args()
comm = MPI.COMM_WORLD
scene = load_scene(Path(__file__).parent / "scenes" / "mat_twist.toml")
result = run(scene, Path(args.out))
rows = result.rows
# -

# ## Contact with itself, and the torque
#
# The first row with active pairs is where the folds meet; the reaction moment of the end
# `xmax` about its axis is the torque the twist takes (its sign follows the rotation).

# +
pairs = np.array([row["self_contacts"] for row in rows])
first = int(np.argmax(pairs > 0)) if pairs.max() > 0 else None
torque = [row["reaction_moment_xmax_x"] for row in rows]
newton = [row["newton_its"] for row in rows[1:]]
if comm.rank == 0:
    print(f"twist: {result.status}, {result.summary['self_contact']['surface_vertices']} "
          f"surface vertices, {len(rows) - 1} steps")
    when = "never" if first is None else f"at t = {rows[first]['t']:.3f} s"
    print(f"self-contact {when}, at most {pairs.max():.0f} pairs; smallest gap "
          f"{min(row['min_distance'] for row in rows):.3e} m")
    print(f"torque at xmax: {torque[len(torque) // 2]:+.4e} N m halfway, {torque[-1]:+.4e} "
          f"N m at the end")
    print(f"Newton per step: median {np.median(newton):g}, max {max(newton)}")
# -
