# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: light
#       format_version: '1.5'
# ---

# # A manufactured solution: loads in UFL, the error in the L2 norm
#
# This demo illustrates how to:
#
# - add a load that no scene file can declare (a body force and a traction that depend on
#   space and time) to a `Problem`, in UFL (`Problem.add_load`, a `Constant` for the time);
# - derive the stress of the exact solution from the material's own $\psi$
#   (`kinematics.first_piola`: $P = \partial \psi / \partial F$);
# - advance the model with the public step (`Stepper`) and measure the error against the exact
#   solution (`studies/space_convergence.py` repeats this on finer meshes for the orders).
#
# Run it with `mpirun -n 2 python demos/manufactured.py --out out/manufactured`.
#
# ## The exact solution
#
# On the beam $[0, 1] \times [0, 0.5] \times [0, 0.5]$ clamped at $x = 0$, take
#
# $$
# u(X, t) = a t \, \big( \sin(\pi x / 2)(1 + y), \; x^2 z, \; x y \big), \qquad a = 0.1.
# $$
#
# It solves the elastodynamics equation $\rho \ddot u = \operatorname{Div} P(F(u)) + \rho b$
# with the body force $\rho b = -\operatorname{Div} P$ (as $\ddot u = 0$) and the traction
# $P N$ on the free faces, and $u(0) = 0$, $\dot u(0) = a (\ldots)$. Implicit Euler integrates
# a solution linear in time exactly, so the error at $t = 1$ is the spatial error alone:
# expected $O(h^2)$ for P1 and $O(h^3)$ for P2 in $L^2$.

# +
import argparse
from pathlib import Path

from mpi4py import MPI

import dolfinx.fem
import numpy as np
import ufl

from solver import _compat, fem
from solver.physics import kinematics
from solver.physics.integrators import ImplicitEuler
from solver.scene import parse_scene
from solver.timeloop import Stepper

parser = argparse.ArgumentParser(description="A manufactured solution.")
parser.add_argument("--out", default="out/manufactured", help="output folder (unused: "
                    "nothing is written)")
parser.add_argument("--resolution", type=float, default=0.25, help="mesh size (m)")
args = parser.parse_args()
comm = MPI.COMM_WORLD
A, T, STEPS = 0.1, 1.0, 4


def shape(x, lib):
    """The spatial factor of u, for NumPy (x: (3, n) array) or UFL (x: SpatialCoordinate)."""
    return [lib.sin(np.pi * x[0] / 2) * (1 + x[1]), x[0] ** 2 * x[2], x[0] * x[1]]
# -

# ## The model and its loads
#
# The scene gives mesh, material and clamp; the loads are UFL forms in the test function of
# the displacement space, depending on the time through a `Constant` that the loop updates
# before each step (`update_loads` reassembles them).

# +
def solve(degree):
    scene = parse_scene({
        "mesh": {"generator": "box", "size": [1.0, 0.5, 0.5], "resolution": args.resolution},
        "material": {"model": "neo-hookean", "youngs_modulus": 1e4, "poisson_ratio": 0.3,
                     "density": 1000.0},
        "discretization": {"degree": degree},
        "time": {"integrator": "implicit-euler", "dt": T / STEPS, "steps": STEPS},
        "dirichlet": [{"group": "xmin"}],
        "output": {"xdmf": False},
    }, base=Path.cwd())
    model = fem.build(scene, comm, implicit=True, petsc_options={})
    problem = model.problem
    mesh = problem.V.mesh
    t = dolfinx.fem.Constant(mesh, 0.0)
    u_exact = A * t * ufl.as_vector(shape(ufl.SpatialCoordinate(mesh), ufl))
    P = kinematics.first_piola(problem.material.psi, kinematics.deformation_gradient(u_exact))
    v = ufl.TestFunction(problem.V)
    q = {"quadrature_degree": 2 * degree + 4}
    dx, ds = ufl.Measure("dx", mesh, metadata=q), ufl.Measure("ds", mesh, metadata=q)
    problem.add_load(ufl.inner(-ufl.div(P), v) * dx
                     + ufl.inner(P * ufl.FacetNormal(mesh), v) * ds)

    stepper = Stepper(model, ImplicitEuler(), T)
    v0 = dolfinx.fem.Function(problem.V)
    v0.interpolate(lambda x: A * np.stack(shape(x, np)))
    _compat.petsc_vec(v0).copy(stepper.state.v)
    for n in range(1, STEPS + 1):
        t.value = n * T / STEPS
        problem.update_loads()
        outcome = stepper.attempt(T / STEPS)
        assert outcome.failure is None, outcome.failure
        stepper.accept(T / STEPS)

    # the L2 error at t = T, integrated with a high-order rule
    model.set_fields(stepper.state.u, stepper.state.v)
    t.value = T
    dxe = ufl.Measure("dx", mesh, metadata={"quadrature_degree": 2 * degree + 6})
    # (`fem.compiled` builds the form without FFCx's compiler log)
    err = fem.compiled(lambda: dolfinx.fem.form(
        ufl.inner(problem.u - u_exact, problem.u - u_exact) * dxe))
    return model.dofs, np.sqrt(comm.allreduce(dolfinx.fem.assemble_scalar(err), op=MPI.SUM))
# -

# ## P1 and P2 on the same mesh

results = {degree: solve(degree) for degree in (1, 2)}
if comm.rank == 0:
    for degree, (dofs, error) in results.items():
        print(f"P{degree}: {dofs} dofs, L2 error at t = {T:g}: {error:.3e}")
    print(f"P2 is {results[1][1] / results[2][1]:.1f} times more accurate on h = "
          f"{args.resolution}")
