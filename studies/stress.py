r"""The stress suite: hard cases that break naive solvers, as one table.

Run with ``mpirun -n 2 python studies/stress.py --out out/stress`` (``make stress``); it
prints a Markdown table and writes ``stress.csv``. Cases (a beam 1 x 0.1 x 0.1 m, rho = 1000):

* explicit Euler on the cantilever: the largest step (halving from 1 ms) that survives 0.05 s
  without blowing up, then implicit Euler at that step and at 100 times it (bounded, energy
  never increasing);
* twisting beam: one end turned two full turns at 1 rev/s, neo-Hookean, P1 and P2;
* near-incompressible neo-Hookean (nu = 0.49, 0.499): quasi-static sag under gravity, P1 and P2
  against a P2 reference on a mesh twice as fine (P1 locks: its tip moves far less);
* inverted start (every element mirrored through x = 0.5): stable neo-Hookean returns to its
  rest volume; neo-Hookean cannot start (``ln J`` undefined) and says so;
* implicit Euler with dt = 1 s for E = 1e3 ... 1e9 Pa;
* free flight (spinning, no gravity) at h = 1/24 s: the drift of linear momentum.
"""

import argparse
import math
import time
from pathlib import Path

from mpi4py import MPI

import dolfinx.fem
import numpy as np
import ufl

from solver.physics import kinematics
from solver.simulation import run

from study_tools import beam, markdown_table, publish, write_csv

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/stress", help="output folder")
parser.add_argument("--resolution", type=float, default=0.05, help="mesh size of the beam (m)")
parser.add_argument("--preset", default="auto", help="solver preset of every implicit case")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
H = args.resolution


def scene(resolution=None, **sections):
    """The beam at mesh size ``resolution`` (default ``H``), 10 steps.

    Keyword arguments replace (``None``: remove) whole sections.
    """
    defaults = {"time": {"integrator": "implicit-euler", "dt": 1 / 60, "steps": 10},
                "solver": {"preset": args.preset},
                "output": {"xdmf": False, "probes": {"tip": [1.0, 0.05, 0.05]}}}
    return beam({"mesh.resolution": resolution or H}, **{**defaults, **sections})


rows = []


def record(case, variant, result, metric, value, wall):
    s = result.summary
    rows.append({
        "case": case, "variant": variant, "status": result.status, "steps": s["steps"],
        "cutbacks": s["cutbacks"], "newton_mean": round(s["newton_its"]["mean"], 2),
        "newton_max": s["newton_its"]["max"], "metric": metric, "value": value,
        "wall_s": round(wall, 2),
    })


def timed(sc, name, **kw):
    t0 = time.perf_counter()
    result = run(sc, OUT / "runs" / name, comm, **kw)
    return result, time.perf_counter() - t0


def energy_rise(result):
    e = np.array([r["total_energy"] for r in result.rows])
    return float(np.max(np.diff(e)) / np.max(np.abs(e))) if len(e) > 1 else 0.0


# 1. explicit Euler blows up above its stability limit; implicit Euler does not
lumped = {"degree": 1, "mass": "lumped"}
dt = 1e-3
while True:
    res, wall = timed(scene(discretization=lumped, time={"integrator": "explicit-euler",
                                                          "dt": dt, "end": 0.05}), "explicit")
    record("explicit-euler", f"dt={dt:.3g}", res, "t reached (s)", res.summary["t"], wall)
    if res.status == "ok" or dt < 1e-6:
        break
    dt /= 2
stable_dt = dt
for factor in (1, 100):
    res, wall = timed(scene(time={"integrator": "implicit-euler", "dt": stable_dt * factor,
                                  "steps": 20}), "implicit")
    record("implicit-euler", f"dt={stable_dt * factor:.3g}", res, "max energy rise (rel)",
           energy_rise(res), wall)

# 2. twisting beam, two full turns
for degree in (1, 2):
    twist = scene(
        gravity=None, discretization={"degree": degree},
        dirichlet=[{"group": "xmin"}, {"group": "xmax", "rotation": {
            "axis": [1, 0, 0], "center": [1, 0.05, 0.05], "rate": 2 * math.pi}}],
        time={"integrator": "implicit-euler", "dt": 0.025, "steps": 80},
        output={"xdmf": False, "probes": {"mid": [0.5, 0.1, 0.1]}},
    )
    res, wall = timed(twist, f"twist{degree}")
    record("twist 2 turns", f"P{degree}", res, "max u_yz at x=0.5 (m)",
           max(math.hypot(r["mid_uy"], r["mid_uz"]) for r in res.rows), wall)

# 3. near-incompressibility: P1 locking against P2
for nu in (0.49, 0.499):
    def sag(degree, resolution, name, nu=nu):
        sc = scene(material={"model": "neo-hookean", "youngs_modulus": 5e5,
                             "poisson_ratio": nu, "density": 1000.0},
                   resolution=resolution,
                   discretization={"degree": degree},
                   time={"integrator": "quasi-static", "dt": 1.0, "steps": 4})
        return timed(sc, name)

    ref, _ = sag(2, H / 2, "incompressible-ref")
    ref_tip = ref.summary["probes"]["tip"][2]
    for degree in (1, 2):
        res, wall = sag(degree, H, f"incompressible{degree}")
        record(f"nu={nu}", f"P{degree}", res, "tip / fine P2 tip",
               round(res.summary["probes"]["tip"][2] / ref_tip, 4), wall)

# 4. inverted start
for model in ("stable-neo-hookean", "neo-hookean"):
    sc = scene(material={"model": model, "youngs_modulus": 1e5, "poisson_ratio": 0.35,
                         "density": 1000.0},
               dirichlet=None, gravity=None,
               initial={"reflect": {"point": [0.5, 0.05, 0.05], "normal": [1, 0, 0]}},
               time={"integrator": "implicit-euler", "dt": 0.01, "steps": 30})
    res, wall = timed(sc, f"inverted-{model}")
    u = res.displacement
    J = kinematics.volume_ratio(kinematics.deformation_gradient(u))
    vol = comm.allreduce(dolfinx.fem.assemble_scalar(
        dolfinx.fem.form(J * ufl.dx(domain=u.function_space.mesh))), op=MPI.SUM)
    record("inverted start", model, res, "volume / rest volume", round(vol / 0.01, 4), wall)

# 5. one-second steps over nine decades of stiffness
for E in (1e3, 1e5, 1e7, 1e9):
    sc = scene(material={"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": 0.35,
                         "density": 1000.0},
               time={"integrator": "implicit-euler", "dt": 1.0, "steps": 5})
    res, wall = timed(sc, "dt1")
    record("dt = 1 s", f"E={E:.0e}", res, "tip u_z (m)",
           round(res.summary["probes"]["tip"][2], 4), wall)

# 6. free flight: linear momentum
sc = scene(dirichlet=None, gravity=None,
           initial={"velocity": [0.3, -0.2, 0.1], "angular_velocity": [1.0, 2.0, 3.0],
                    "center": [0.5, 0.05, 0.05]},
           time={"integrator": "implicit-euler", "dt": 1 / 24, "steps": 48})
res, wall = timed(sc, "flight")
p = np.array([[r[f"momentum_{c}"] for c in "xyz"] for r in res.rows])
record("free flight", "h=1/24", res, "momentum drift (rel)",
       float(np.abs(p - p[0]).max() / np.linalg.norm(p[0])), wall)

if comm.rank == 0:
    path = write_csv(rows, OUT / "stress.csv")
    publish("stress", [f"largest stable explicit-Euler step over 0.05 s: {stable_dt:.3g} s "
                       f"(mesh size {H} m, {comm.size} rank(s))", "", markdown_table(rows)],
            not args.no_docs)
    print(f"\nwritten to {path}")
