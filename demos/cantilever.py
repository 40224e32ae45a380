r"""A neo-Hookean cantilever swinging down under gravity (the default demo).

Run it with ``mpirun -n 2 python demos/cantilever.py --out out/cantilever`` (``make demo``).

The beam ``[0, 1] x [0, 0.1] x [0, 0.1]`` m (E = 0.5 MPa, nu = 0.35, rho = 1000 kg/m^3) is
clamped at ``x = 0`` and released from rest. Each implicit-Euler step of ``h = 1/60`` s solves

    u_{n+1} = argmin_u  1/(2 h^2) ||u - (u_n + h v_n)||_M^2
                        + int psi(F) dx - int rho g . u dx,
    psi(F)  = mu/2 (tr C - 3) - mu ln J + lambda/2 (ln J)^2,

with PETSc SNES (Newton, backtracking on the potential itself), and ``v_{n+1} = (u_{n+1} -
u_n) / h``. Expected behaviour: the tip falls about 0.93 m in the first 0.5 s while the beam
bends; Newton needs 2-3 iterations per step; the implicit-Euler energy only decreases (the scheme
is dissipative).

Output: ``summary.json``, ``steps.csv`` and ``displacement.xdmf`` (open it in ParaView).
"""

import argparse
from pathlib import Path

from mpi4py import MPI

from solver.output import format_summary
from solver.scene import load_scene
from solver.simulation import run

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/cantilever", help="output folder")
parser.add_argument("--steps", type=int, default=None, help="override the number of steps")
args = parser.parse_args()

# The scene file beside this script holds mesh, material, time step, loads and probes.
scene = load_scene(Path(__file__).with_name("cantilever.toml"))
if args.steps is not None:
    from solver.scene import with_overrides

    scene = with_overrides(scene, args.steps)

result = run(scene, args.out)

if MPI.COMM_WORLD.rank == 0:
    print(format_summary(result.summary))
    print(f"output      {args.out}/ (summary.json, steps.csv, displacement.xdmf)")
