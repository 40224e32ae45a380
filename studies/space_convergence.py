r"""Space convergence against a manufactured solution: observed orders of P1 and P2.

Run with ``mpirun -n 2 python studies/space_convergence.py --out out/space``
(``make space-convergence``). The exact solution, on the beam ``[0, 1] x [0, 0.5] x [0, 0.5]``
clamped at ``x = 0``, is

    u(X, t) = a t ( sin(pi x / 2) (1 + y),  x^2 z,  x y ),      a = 0.1,

neo-Hookean (E = 1e4 Pa, nu = 0.3, rho = 1000). Everything the solver needs is derived from it
in UFL: the body force ``rho b = rho u_tt - Div P(F(u)) = -Div P`` (with ``P = d psi / d F`` of
the same material), the traction ``P N`` on every face but the clamped one, and the initial data
``u(0) = 0``, ``v(0) = du/dt``. Because ``u`` is linear in time, implicit Euler integrates it
without time error (its difference quotients are exact for linear functions and ``u_tt = 0``),
so the error at ``t = 1`` after ``--steps`` steps is the spatial error alone. The errors
``||u_h - u||_L2`` and ``|u_h - u|_H1`` are computed in the Lagrange space two degrees higher;
the observed orders between successive mesh sizes should approach 2 and 1 (P1), 3 and 2 (P2).
The script builds the FEM model of a scene (:func:`solver.fem.build`), adds the manufactured
loads to its :class:`solver.problem.Problem` (a scene file cannot declare a space-dependent
load) and advances it with the time loop's public step (:class:`solver.timeloop.Stepper`).
It prints a table, writes ``space_convergence.csv`` and ``space_convergence.png``.
"""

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

from study_tools import (
    error_norms,
    finish_axes,
    markdown_table,
    observed_orders,
    publish,
    save_figure,
    subplots,
    write_csv,
)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/space", help="output folder")
parser.add_argument("--p1", type=float, nargs="+", default=[0.25, 0.125, 0.0625, 0.03125],
                    help="P1 mesh sizes (m)")
parser.add_argument("--p2", type=float, nargs="+", default=[0.25, 0.125, 0.0625],
                    help="P2 mesh sizes (m)")
parser.add_argument("--steps", type=int, default=4, help="implicit-Euler steps to t = 1")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
A, T, E, NU, RHO = 0.1, 1.0, 1e4, 0.3, 1000.0


def shape(x, lib):
    """The spatial factor of u, for NumPy (x: (3, n) array) or UFL (x: SpatialCoordinate)."""
    return [lib.sin(np.pi * x[0] / 2) * (1 + x[1]), x[0] ** 2 * x[2], x[0] * x[1]]


def solve(degree, h):
    scene = parse_scene({
        "mesh": {"generator": "box", "size": [1.0, 0.5, 0.5], "resolution": h},
        "material": {"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": NU,
                     "density": RHO},
        "discretization": {"degree": degree},
        "time": {"integrator": "implicit-euler", "dt": T / args.steps, "steps": args.steps},
        "dirichlet": [{"group": "xmin"}],
        "output": {"xdmf": False},
        "solver": {"preset": "newton-lu"},
    }, Path.cwd())
    model = fem.build(scene, comm, implicit=True, petsc_options={})
    problem = model.problem
    mesh, material = problem.V.mesh, problem.material

    # the manufactured loads, in UFL, at the time t (a Constant updated every step)
    t = dolfinx.fem.Constant(mesh, 0.0)
    X = ufl.SpatialCoordinate(mesh)
    u_exact = A * t * ufl.as_vector(shape(X, ufl))
    P = kinematics.first_piola(material.psi, kinematics.deformation_gradient(u_exact))
    v = ufl.TestFunction(problem.V)
    q = {"quadrature_degree": 2 * degree + 4}
    dx, ds = ufl.Measure("dx", mesh, metadata=q), ufl.Measure("ds", mesh, metadata=q)
    N = ufl.FacetNormal(mesh)
    # rho b = rho u_tt - Div P = -Div P; the clamped face's rows are Dirichlet rows
    problem.add_load(ufl.inner(-ufl.div(P), v) * dx + ufl.inner(P * N, v) * ds)

    # the time loop's public step: attempt(h) solves the step, accept(h) makes it the state
    stepper = Stepper(model, ImplicitEuler(), T)
    v0 = dolfinx.fem.Function(problem.V)
    v0.interpolate(lambda x: A * np.stack(shape(x, np)))
    _compat.petsc_vec(v0).copy(stepper.state.v)
    dt, newton = T / args.steps, []
    for n in range(1, args.steps + 1):
        t.value = n * dt
        problem.update_loads()
        outcome = stepper.attempt(dt)
        if outcome.failure is not None:
            raise SystemExit(f"P{degree}, h = {h}: step {n} failed ({outcome.failure})")
        newton.append(outcome.newton_its)
        stepper.accept(dt)
    model.set_fields(stepper.state.u, stepper.state.v)
    l2, h1 = error_norms(problem.u, degree, lambda x: A * T * np.stack(shape(x, np)))
    dofs = problem.V.dofmap.index_map.size_global * 3
    return {"degree": degree, "h": h, "dofs": dofs, "l2": l2, "h1": h1,
            "newton_max": max(newton)}


rows = []
for degree, sizes in ((1, args.p1), (2, args.p2)):
    level = [solve(degree, h) for h in sizes]
    l2_orders = observed_orders(sizes, [r["l2"] for r in level])
    h1_orders = observed_orders(sizes, [r["h1"] for r in level])
    for i, r in enumerate(level):
        r["order_l2"] = l2_orders[i - 1] if i else float("nan")
        r["order_h1"] = h1_orders[i - 1] if i else float("nan")
    rows += level

if comm.rank == 0:
    write_csv(rows, OUT / "space_convergence.csv")

    def order(v):
        return "-" if np.isnan(v) else f"{v:.2f}"

    publish("space", [
        f"manufactured solution, neo-Hookean, t = {T}, {args.steps} implicit-Euler steps, "
        f"{comm.size} rank(s)", "", markdown_table(rows, [
        ("degree", "P", str), ("h", "h (m)", "{:g}".format), ("dofs", "dofs", str),
        ("l2", "L2 error", "{:.3e}".format), ("order_l2", "order", order),
        ("h1", "H1 error", "{:.3e}".format), ("order_h1", "order", order),
        ("newton_max", "max Newton its", str),
    ])], not args.no_docs)

    fig, ax = subplots(figsize=(6, 4.2))
    for degree, marker in ((1, "o"), (2, "s")):
        pts = [r for r in rows if r["degree"] == degree]
        hs = np.array([r["h"] for r in pts])
        for k, (key, label, rate) in enumerate((("l2", "L2", degree + 1),
                                                ("h1", "H1", degree))):
            es = np.array([r[key] for r in pts])
            ax.loglog(hs, es, marker + "-", color=f"C{2 * (degree - 1) + k}",
                      label=f"P{degree} {label}")
            ax.loglog(hs, es[-1] * (hs / hs[-1]) ** rate, ":", color="gray", lw=0.8)
    finish_axes(ax, "mesh size h (m)", "error at t = 1",
                "manufactured solution (dotted: slopes 1, 2, 3)")
    save_figure(fig, OUT / "space_convergence.png")
    print(f"\nwritten to {OUT / 'space_convergence.csv'} and {OUT / 'space_convergence.png'}")
