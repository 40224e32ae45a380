# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # Mass-spring against FEM on the same mesh
#
# This demo illustrates how to:
#
# - switch a scene between discretisations with `with_changes` (`discretization.method`);
# - run the spring network and the finite elements through the same time loop (`run`), with
#   the same integrator, masses, loads, probes and outputs;
# - compare their answers from `RunResult.rows` (the rows of `steps.csv`).
#
# Run it with `mpirun -n 2 python demos/mass_spring.py --out out/mass_spring`; the study with
# mesh refinement, errors and timings is `studies/mass_spring_vs_fem.py` (`make compare`).
#
# ## The two models
#
# The finite elements minimise $\frac{1}{2h^2}\|u - y\|_M^2 + \int_\Omega \psi(F)\,dx - f \cdot u$
# over P1 (or P2) fields. The spring network puts the lumped P1 masses on the mesh vertices and
# a spring on every edge,
#
# $$
# E_{ij} = \frac{k_{ij}}{2} (|x_j - x_i| - l_{ij})^2, \qquad
# k_{ij} = E \sum_{e \ni ij} V_e / l_{ij}^2
# $$
#
# (Van Gelder 1998), and minimises the same incremental potential with $\Psi$ replaced by the
# spring energy, with the same Newton and energy line search. Expected: both tips fall about
# 0.9 m in 0.5 s, and their histories differ by a few percent of that: a central-force network
# has Poisson's ratio 1/4 whatever $\nu$ says, and its stiffness depends on the mesh's edge
# directions (`studies/mass_spring_vs_fem.py` measures how the gap changes with the mesh).

# +
import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene, with_changes
from solver.simulation import run

parser = argparse.ArgumentParser(description="Mass-spring against FEM on the same mesh.")
parser.add_argument("--out", default="out/mass_spring", help="output folder")
args = parser.parse_args()
comm = MPI.COMM_WORLD
base = load_scene(Path(__file__).parent / "scenes" / "cantilever.toml")
# -

# ## One scene, two discretisations
#
# The mass-spring model needs the lumped mass; the FEM runs with the same lumped mass so that
# only the elastic energy differs. `computed_on` in `summary.json` says that the serial network
# ran on rank 0.

# +
fem = with_changes(base, {"discretization.mass": "lumped", "output.xdmf": False})
springs = with_changes(fem, {"discretization.method": "mass-spring"})
results = {name: run(scene, Path(args.out) / name)
           for name, scene in (("fem", fem), ("mass-spring", springs))}
tips = {name: np.array([row["tip_uz"] for row in r.rows]) for name, r in results.items()}
# -

# ## The comparison
#
# The tip histories from the rows, their largest difference, and the energy each model stores
# at the end.

if comm.rank == 0:
    for name, r in results.items():
        s = r.summary
        print(f"{name:12s} {s['status']}, {s['dofs']} dofs, Newton {s['newton_its']['mean']:.2f}"
              f"/step, tip u_z(0.5 s) = {tips[name][-1]:.4f} m, elastic energy "
              f"{r.rows[-1]['elastic']:.3f} J")
    gap = np.max(np.abs(tips["mass-spring"] - tips["fem"]))
    print(f"largest tip difference {gap:.4f} m "
          f"({gap / np.max(np.abs(tips['fem'])):.1%} of the FEM tip's largest value)")
