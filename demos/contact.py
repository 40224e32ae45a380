# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # A block dropped on the ground, then put on a slope
#
# This demo illustrates how to:
#
# - declare rigid obstacles in a scene (`[[obstacle]]`, `[contact]`) and damping (`[damping]`);
# - read the contact force and the smallest gap from `RunResult.rows` (the `contact_force_*`
#   and `min_distance` columns of `steps.csv`) and the settings used from `summary.json`;
# - vary a scene with `with_changes`: tilt gravity and give the ground a friction coefficient.
#
# Run it with `mpirun -n 2 python demos/contact.py --out out/contact`; the verification study
# (Hertz, slopes, a ball, a moving sphere, hard cases) is `studies/contact.py` (`make contact`).
#
# ## Contact as an energy
#
# Each implicit step minimises $g(u) = \frac{w}{2}\|u - y\|_M^2 + \Pi(u) + B(u) + D(u) + R(u)$.
# The barrier of Li et al. (IPC, 2020) keeps every contact point $x_i$ outside every obstacle,
#
# $$
# B(u) = \kappa \sum_i A_i\, b(d_i), \qquad
# b(d) = -(d - \hat d)^2 \ln(d / \hat d) \quad (0 < d < \hat d),
# $$
#
# with $d_i$ the point's distance to the obstacle and $A_i$ its share of the surface area;
# $D$ is Coulomb friction as a lagged, smoothed dissipation potential and $R$ Rayleigh damping.
# A line-search filter never lets a trial point close more than 90 % of its gap, so the body
# never penetrates. At rest the obstacle carries the weight: $\sum_i \kappa A_i |b'(d_i)| = m g$.

# +
import argparse
import math
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene, with_changes
from solver.simulation import run

parser = argparse.ArgumentParser(description="A block dropped on the ground, then on a slope.")
parser.add_argument("--out", default="out/contact", help="output folder")
args = parser.parse_args()
comm = MPI.COMM_WORLD
drop = load_scene(Path(__file__).parent / "scenes" / "drop.toml")
# -

# ## The drop
#
# The cube falls 10 cm, bounces (BDF2 keeps most of the energy; the damping takes the rest) and
# settles. The last row's vertical contact force is compared with the weight $\rho V g$.

# +
result = run(drop, Path(args.out) / "drop")
rows = result.rows
weight = drop.material.density * math.prod(drop.mesh.size) * 9.81
com = np.array([row["com_z"] for row in rows])
touch = int(np.argmax([row["contact_force_z"] > 0 for row in rows]))
bounce = com[touch:].max() - com[-1]
newton = [row["newton_its"] for row in rows[1:]]
if comm.rank == 0:
    c = result.summary["contact"]
    print(f"drop: {result.status}, d_hat = {c['distance']:g} m, kappa = {c['stiffness']:.3g} "
          f"({c['stiffness_rule']}), {c['points']} contact points")
    print(f"bounce {bounce * 100:.2f} cm, smallest gap {c['min_distance']:.3e} m, Newton "
          f"median {np.median(newton):g} max {max(newton)} per step")
    print(f"resting force {rows[-1]['contact_force_z']:.4f} N, weight {weight:.4f} N, ratio "
          f"{rows[-1]['contact_force_z'] / weight:.5f}")
# -

# ## On a slope
#
# Tilting gravity by 30 degrees puts the block on a slope without remeshing. It starts near its
# resting gap and slides with $a = g(\sin\theta - \mu\cos\theta)$ when $\mu < \tan\theta$.

# +
theta, mu = math.radians(30.0), 0.2
slope = with_changes(drop, {
    "gravity.acceleration": [9.81 * math.sin(theta), 0.0, -9.81 * math.cos(theta)],
    "obstacle[0].point": [0.0, 0.0, -9e-4], "obstacle[0].friction": mu,
    "time.end": 0.5, "damping": None, "output.xdmf": False})
rows = run(slope, Path(args.out) / "slope").rows
t = np.array([row["t"] for row in rows])
v = np.array([row["momentum_x"] for row in rows]) / (weight / 9.81)
a = np.polyfit(t[t >= 0.2], v[t >= 0.2], 1)[0]
if comm.rank == 0:
    expected = 9.81 * (math.sin(theta) - mu * math.cos(theta))
    print(f"slope: sliding acceleration {a:.4f} m/s^2, g (sin - mu cos) = {expected:.4f} m/s^2")
# -
