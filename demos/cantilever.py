# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # A neo-Hookean cantilever, step by step
#
# This demo illustrates how to:
#
# - read a scene file and change it from a script (`load_scene`, `with_changes`);
# - build the mesh, the incremental potential and its Newton solver (`solver.fem.build`,
#   which maps the scene onto `Problem` and `NonlinearSolver`);
# - advance the model with the time loop's public step (`Stepper.attempt`, `Stepper.accept`)
#   and write the XDMF file that ParaView opens;
# - run the same scene in one call (`solver.simulation.run`), as `python -m solver run` does,
#   with `summary.json`, `steps.csv` and `displacement.xdmf`.
#
# Run it with `mpirun -n 2 python demos/cantilever.py --out out/cantilever` (`make demo`).
#
# ## The problem
#
# The beam $[0, 1] \times [0, 0.1] \times [0, 0.1]$ m ($E = 0.5$ MPa, $\nu = 0.35$,
# $\rho = 1000$ kg/m$^3$) is clamped at $x = 0$ and released from rest under gravity. Each
# implicit-Euler step of size $h$ is the minimisation of the incremental potential
#
# $$
# u_{n+1} = \arg\min_u \; \frac{1}{2h^2} \| u - (u_n + h v_n) \|_M^2
#           + \int_\Omega \psi(F) \, dx - \int_\Omega \rho g \cdot u \, dx,
# \qquad
# \psi(F) = \frac{\mu}{2} (\operatorname{tr} C - 3) - \mu \ln J + \frac{\lambda}{2} (\ln J)^2,
# $$
#
# solved by PETSc SNES (Newton, backtracking on the potential itself), followed by
# $v_{n+1} = (u_{n+1} - u_n) / h$. Expected: the tip falls about 0.92 m in 0.5 s while the beam
# bends, with 2-3 Newton iterations per step.

# +
import argparse
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver import fem
from solver.io.console import format_summary
from solver.mesh.distribute import from_spec
from solver.physics.integrators import ImplicitEuler
from solver.scene import load_scene, with_changes
from solver.simulation import run
from solver.timeloop import Stepper

parser = argparse.ArgumentParser(description="A neo-Hookean cantilever, step by step.")
parser.add_argument("--out", default="out/cantilever", help="output folder")
parser.add_argument("--steps", type=int, default=None, help="override the number of steps")
args = parser.parse_args()
comm = MPI.COMM_WORLD
out = Path(args.out)
out.mkdir(parents=True, exist_ok=True)
# -

# ## The scene
#
# The scene file holds mesh, material, time step, loads and probes. A script changes it with
# `with_changes`, which validates the result like a file (a bad value is a one-line
# `SceneError` naming the key) and keeps `summary.json`'s echo of the scene true.

scene = load_scene(Path(__file__).parent / "scenes" / "cantilever.toml")
if args.steps is not None:
    scene = with_changes(scene, {"time.steps": args.steps})

# ## Mesh, potential and solver
#
# gmsh meshes the box on rank 0 and dolfinx distributes it; `fem.build` maps the scene onto a
# `Problem` (value, gradient and Hessian of $g$ in UFL, the material parameters as
# `dolfinx.fem.Constant`) and a `NonlinearSolver` (SNES with the options prefix `elasto_`; the
# preset `auto` is MUMPS LU at this size).

mesh_data = from_spec(scene.mesh, comm)
model = fem.build(scene, comm, implicit=True, petsc_options={}, mesh_data=mesh_data)
problem = model.problem
if comm.rank == 0:
    print(f"mesh        {model.cells} cells, {model.dofs} dofs, groups "
          f"{', '.join(sorted(mesh_data.groups))}; solver {model.solver.preset}")

# ## The time loop, one step at a time
#
# `Stepper.attempt(h)` solves one step from the current state and leaves the state unchanged;
# `accept(h)` makes the result the state. A study that needs its own loads (a manufactured
# solution) or its own output drives the model this way; `run` adds the step-size control,
# the recorder and the checkpoints around the same two calls.

# +
stepper = Stepper(model, ImplicitEuler(), scene.time.end)
writer = model.field_writer(out / "stepwise.xdmf", degree=1, enabled=True, append=False)
newton = []
for _ in range(scene.time.steps):
    outcome = stepper.attempt(scene.time.dt)
    if outcome.failure is not None:
        raise SystemExit(f"step {stepper.n + 1} failed: {outcome.failure}")
    stepper.accept(scene.time.dt)
    newton.append(outcome.newton_its)
    writer.write(stepper.state.u, stepper.state.v, stepper.t)
writer.close()
tip = model.probe_values(stepper.state.u)[0]
if comm.rank == 0:
    print(f"stepwise    {stepper.n} steps to t = {stepper.t:.4g} s, Newton its per step "
          f"{min(newton)}-{max(newton)}, tip u = [{tip[0]:.6g}, {tip[1]:.6g}, {tip[2]:.6g}] m")
# -

# ## The same scene in one call
#
# `run` is what `python -m solver run SCENE --out DIR` calls: the same model and steps, with
# cutbacks on failure, `steps.csv` (energies, momentum, probes per step), the XDMF time series
# and `summary.json`. Both paths compute the same tip.

# +
result = run(scene, out)
if comm.rank == 0:
    print(format_summary(result.summary))
    print(f"output      {out}/ (summary.json, steps.csv, displacement.xdmf; stepwise.xdmf)")
same = np.linalg.norm(np.array(result.summary["probes"]["tip"]) - tip)
assert same <= 1e-12 * np.linalg.norm(tip), f"stepwise and run() differ by {same:.2e} m"
# -
