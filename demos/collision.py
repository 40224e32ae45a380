# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # Two bodies of different materials colliding
#
# This demo illustrates how to:
#
# - build a scene from parts: each `[[body]]` brings its own mesh (`file`, here the same
#   `meshes/ball.geo` twice) placed by `scale` and `translate` (and `rotate`), with its own
#   material and initial motion (`youngs_modulus`, `density`, `velocity`);
# - let the mesh's surface touch itself (`[contact] self = true`): the IPC Toolkit's barrier
#   between the surface triangles, edges and vertices of the two balls, and its continuous
#   collision detection, so that no state along any step intersects;
# - read each body's columns of `steps.csv` (`left_momentum_x`, `right_contact_force_x`, ...)
#   and check the collision against three laws: total momentum is conserved (no external
#   force), the balls push each other with equal and opposite forces, and they never intersect
#   (`min_distance` stays positive in every row).
#
# Run it with `mpirun -n 2 python demos/collision.py --out out/collision`; render it with
# `python -m solver render out/collision --frames`.
#
# ## Contact between the primitives of a surface
#
# The surface $S$ of the mesh is its boundary triangles. For every pair $k$ of primitives
# (a point and a triangle, or two edges) that share no vertex and are closer than
# $\hat d$, the barrier adds
#
# $$
# B_s(u) = \kappa_s \sum_k w_k\, \frac{b(d_k^2)}{\hat d^{\,3}}, \qquad
# b(y) = -(y - \hat d^2)^2 \ln(y / \hat d^2),
# $$
#
# with $w_k$ the pair's area weight and $\kappa_s = \kappa \hat d$ a pressure (the softest
# body's $E$ by default). The step filter takes, along every Newton direction and from the
# step's start to its first guess, the largest fraction whose whole path is free of
# intersections.

# +
import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene
from solver.simulation import run

parser = argparse.ArgumentParser(description="Two balls of different materials colliding.")
parser.add_argument("--out", default="out/collision", help="output folder")
args = parser.parse_args()
comm = MPI.COMM_WORLD
scene = load_scene(Path(__file__).parent / "scenes" / "collision.toml")
# -

# ## The run
#
# The left ball (soft, $E = 0.1$ MPa) and the right one (ten times stiffer, twice as dense)
# approach at 1 m/s each, touch after about 10 ms, and part.

# +
result = run(scene, Path(args.out))
rows = result.rows
p = np.array([[row[f"momentum_{c}"] for c in "xyz"] for row in rows])
push = np.array([[row[f"{b}_contact_force_x"] for b in ("left", "right")] for row in rows])
gaps = [row["min_distance"] for row in rows]
pairs = [row["self_contacts"] for row in rows]
newton = [row["newton_its"] for row in rows[1:]]
# -

# ## Momentum, gaps and the rebound
#
# With no external force $\sum M v$ is constant, and so is the sum of the bodies' momenta
# $p_k$; their contact forces are equal and opposite. Both balls bounce back, the lighter
# left one faster: its centre velocity is $p_k / m_k$ with the mass $m_k$ of `summary.json`
# `bodies`. The restitution $e = (v_R - v_L)/(2 v_0)$ is below 1: implicit Euler's numerical
# damping and the balls' vibrations take part of the energy.

# +
mass = {b["name"]: b["mass"] for b in result.summary["bodies"]}
v_left = rows[-1]["left_momentum_x"] / mass["left"]
v_right = rows[-1]["right_momentum_x"] / mass["right"]
if comm.rank == 0:
    s = result.summary["self_contact"]
    print(f"collision: {result.status}, {s['surface_vertices']} surface vertices, "
          f"kappa_s = {s['stiffness']:.3g} Pa, d_hat = {s['distance']:g} m")
    print(f"momentum drift {np.abs(p - p[0]).max():.2e} kg m/s (|p_0| = "
          f"{np.linalg.norm(p[0]):.4f}), smallest gap {min(gaps):.3e} m, "
          f"at most {max(pairs):.0f} active pairs")
    print(f"largest push {np.abs(push).max():.4g} N, the pair's forces differ by at most "
          f"{np.abs(push.sum(axis=1)).max():.2e} N")
    print(f"centre velocities after: left {v_left:+.3f} m/s, right {v_right:+.3f} m/s, "
          f"restitution {(v_right - v_left) / 2.0:.3f}")
    print(f"Newton per step: median {np.median(newton):g}, max {max(newton)}")
# -
