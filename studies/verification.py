r"""Verification against closed forms: projectile, Euler-Bernoulli deflection, bending frequency.

Run with ``mpirun -n 2 python studies/verification.py --out out/verification``
(``make verification``). Three checks, each against a formula:

1. **Projectile.** A cube (0.2 m, neo-Hookean) thrown at ``theta = 60 deg`` with ``v0 = 5 m/s``,
   no supports, its centre of mass starting at height ``H = 0.1 m``. The exact centre of mass
   moves by ``x = v0 cos(theta) t``, ``z = H + v0 sin(theta) t - g t^2 / 2``. Implicit Euler
   moves a body without deformation as ``v_{n+1} = v_n - g h``, ``x_{n+1} = x_n + h v_{n+1}``,
   so its error is exactly
   ``z_h(t) - z(t) = -g h t / 2`` (first order, with this constant) and zero in ``x``.
2. **Euler-Bernoulli.** The quasi-static tip deflection of a cantilever (``L = 1``, square
   section ``b = 0.1``, nu = 0, E = 10 MPa) under its own weight in the small-load limit
   (``g = 0.0981``: deflection 0.15% of L): ``w = q L^4 / (8 E I)``, ``q = rho g b^2``,
   ``I = b^4 / 12``. Shear adds ``4 E I / (kappa G A L^2) = 0.8%`` (Timoshenko, kappa = 5/6),
   so P2 should approach 1.008 w; P1 locks in bending and approaches it slowly.
3. **First bending frequency and numerical damping.** Released from rest under the same small
   load, the tip oscillates at ``omega_1 = 1.875^2 sqrt(E I / (rho A L^4))``. Implicit Euler
   maps an oscillator's amplitude by ``1 / sqrt(1 + (omega h)^2)`` and its phase by
   ``atan(omega h)`` per step: the measured frequency should be ``atan(omega_1 h) / h`` and
   the amplitude should shrink by ``(1 + (omega_1 h)^2)^(-pi / (omega_1 h))`` per period.
   Measured from the tip history of P2 runs at several ``dt``.

Prints one table per check, writes ``verification.csv`` and ``verification.png``.
"""

import argparse
import math
from pathlib import Path

from mpi4py import MPI

import numpy as np

from solver.simulation import run

from study_tools import beam, finish_axes, markdown_table, publish, save_figure, subplots, write_csv

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="out/verification", help="output folder")
parser.add_argument("--projectile-dt", type=float, nargs="+", default=[0.04, 0.02, 0.01])
parser.add_argument("--beam-sizes", type=float, nargs="+", default=[0.1, 0.05, 0.025],
                    help="mesh sizes of the Euler-Bernoulli beam (m)")
parser.add_argument("--frequency-size", type=float, default=0.05,
                    help="mesh size of the P2 beam for the frequency (m)")
parser.add_argument("--frequency-dt", type=float, nargs="+",
                    default=[1 / 50, 1 / 100, 1 / 200, 1 / 400])
parser.add_argument("--periods", type=float, default=2.0, help="periods simulated")
parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
args = parser.parse_args()
OUT = Path(args.out)
comm = MPI.COMM_WORLD
G = 9.81
rows = []

# -- 1. projectile ------------------------------------------------------------------------
THETA, V0, SIDE, T_FLIGHT = math.radians(60.0), 5.0, 0.2, 0.8
H = SIDE / 2  # the cube [0, 0.2]^3: its centre of mass starts at (0.1, 0.1, 0.1)
v0 = [V0 * math.cos(THETA), 0.0, V0 * math.sin(THETA)]
for dt in args.projectile_dt:
    steps = round(T_FLIGHT / dt)
    scene = beam(  # the beam's scene on a cube, free, thrown
        {"mesh.size": [SIDE] * 3, "mesh.resolution": SIDE / 2},
        material={"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
                  "density": 1000.0},
        time={"integrator": "implicit-euler", "dt": dt, "steps": steps},
        gravity={"acceleration": [0.0, 0.0, -G]}, dirichlet=None,
        initial={"velocity": v0}, output={"xdmf": False})
    result = run(scene, OUT / "runs" / f"projectile-{steps}", comm)
    assert result.status == "ok", result.status
    last = result.rows[-1]
    t = last["t"]
    x_exact = SIDE / 2 + v0[0] * t
    z_exact = H + v0[2] * t - G * t * t / 2
    z_err = last["com_z"] - z_exact
    rows.append({"check": "projectile", "variant": f"dt={dt:g}", "quantity": "z error (m)",
                 "measured": z_err, "expected": -G * dt * t / 2,
                 "ratio": z_err / (-G * dt * t / 2)})
    rows.append({"check": "projectile", "variant": f"dt={dt:g}", "quantity": "x error (m)",
                 "measured": last["com_x"] - x_exact, "expected": 0.0, "ratio": float("nan")})


# -- 2. Euler-Bernoulli ---------------------------------------------------------------------
L, B, E, RHO, G_SMALL = 1.0, 0.1, 1e7, 1000.0, 0.0981
I_AREA, AREA = B**4 / 12, B * B
W_EB = RHO * G_SMALL * AREA * L**4 / (8 * E * I_AREA)
TIMOSHENKO = 1 + 4 * E * I_AREA / ((5 / 6) * (E / 2) * AREA * L * L)


def eb_beam(degree, size, integrator, dt, steps, name):
    scene = beam(
        {"mesh.size": [L, B, B], "mesh.resolution": size},
        material={"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": 0.0,
                  "density": RHO},
        discretization={"degree": degree},
        time={"integrator": integrator, "dt": dt, "steps": steps},
        gravity={"acceleration": [0.0, 0.0, -G_SMALL]},
        output={"xdmf": False, "probes": {"tip": [L, B / 2, B / 2]}})
    result = run(scene, OUT / "runs" / name, comm)
    assert result.status == "ok", f"{name}: {result.status}"
    return result


for degree in (1, 2):
    for size in args.beam_sizes:
        result = eb_beam(degree, size, "quasi-static", 1.0, 1, f"eb-p{degree}-{size:g}")
        w = -result.summary["probes"]["tip"][2]
        rows.append({"check": "euler-bernoulli", "variant": f"P{degree} h={size:g}",
                     "quantity": "tip deflection (m)", "measured": w, "expected": W_EB,
                     "ratio": w / W_EB})


# -- 3. bending frequency and implicit-Euler damping ------------------------------------------
OMEGA_1 = 1.875**2 * math.sqrt(E * I_AREA / (RHO * AREA * L**4))
# the oscillation is about the static deflection of the same P2 beam
w_static = -eb_beam(2, args.frequency_size, "quasi-static", 1.0, 1, "freq-static").summary[
    "probes"]["tip"][2]
freq_rows = []
for dt in args.frequency_dt:
    steps = round(args.periods * 2 * math.pi / OMEGA_1 / dt)
    result = eb_beam(2, args.frequency_size, "implicit-euler", dt, steps, f"freq-{steps}")
    t = np.array([r["t"] for r in result.rows])
    w = np.array([r["tip_uz"] for r in result.rows])
    # oscillation about the static deflection: peaks of the deflection (local maxima of -w)
    s = -w
    peaks = [i for i in range(1, len(s) - 1) if s[i] >= s[i - 1] and s[i] > s[i + 1]]
    if len(peaks) < 2:
        raise SystemExit(f"dt = {dt}: fewer than two periods in the tip history")
    # refine each peak time by a parabola through three samples
    times, values = [], []
    for i in peaks[:2]:
        a, b, c = s[i - 1], s[i], s[i + 1]
        shift = 0.5 * (a - c) / (a - 2 * b + c)
        times.append(t[i] + shift * dt)
        values.append(b - 0.25 * (a - c) * shift)
    omega = 2 * math.pi / (times[1] - times[0])
    decay = (values[1] - w_static) / (values[0] - w_static)
    wh = OMEGA_1 * dt
    freq_rows.append({"dt": dt, "omega_measured": omega, "omega_1": OMEGA_1,
                      "omega_ie": math.atan(wh) / dt,
                      "decay_measured": decay,
                      "decay_ie": (1 + wh * wh) ** (-math.pi / wh)})
    rows.append({"check": "frequency", "variant": f"dt={dt:.4g}",
                 "quantity": "omega (rad/s)", "measured": omega,
                 "expected": math.atan(wh) / dt, "ratio": omega / (math.atan(wh) / dt)})
    rows.append({"check": "damping", "variant": f"dt={dt:.4g}",
                 "quantity": "amplitude ratio per period", "measured": decay,
                 "expected": (1 + wh * wh) ** (-math.pi / wh),
                 "ratio": decay / (1 + wh * wh) ** (-math.pi / wh)})

if comm.rank == 0:
    write_csv(rows, OUT / "verification.csv")
    publish("verification", [
        f"Euler-Bernoulli w = q L^4 / (8 E I) = {W_EB:.5e} m (Timoshenko: {TIMOSHENKO:.4f} w);"
        f" omega_1 = {OMEGA_1:.4f} rad/s ({comm.size} rank(s))", "", markdown_table(rows, [
        ("check", "check", str), ("variant", "variant", str), ("quantity", "quantity", str),
        ("measured", "measured", "{:.5g}".format), ("expected", "expected", "{:.5g}".format),
        ("ratio", "measured / expected", lambda v: "-" if np.isnan(v) else f"{v:.4f}"),
    ])], not args.no_docs)

    fig, axes = subplots(1, 2, figsize=(10, 4))
    for degree, marker in ((1, "o"), (2, "s")):
        pts = [r for r in rows if r["check"] == "euler-bernoulli"
               and r["variant"].startswith(f"P{degree}")]
        axes[0].semilogx(args.beam_sizes, [r["ratio"] for r in pts], marker + "-",
                         label=f"P{degree}")
    axes[0].axhline(1.0, color="k", lw=0.8, label="Euler-Bernoulli")
    axes[0].axhline(TIMOSHENKO, color="gray", ls=":", label="Timoshenko")
    axes[0].invert_xaxis()
    finish_axes(axes[0], "mesh size h (m)", "tip deflection / (q L^4 / 8 E I)",
                "cantilever under its weight (P1 locks)")
    hs = np.array([r["dt"] for r in freq_rows])
    axes[1].semilogx(hs, [r["decay_measured"] for r in freq_rows], "o", label="measured")
    fine = np.geomspace(hs.min(), hs.max(), 50)
    axes[1].semilogx(fine, (1 + (OMEGA_1 * fine) ** 2) ** (-math.pi / (OMEGA_1 * fine)), "-",
                     label="(1 + (omega h)^2)^(-pi / (omega h))")
    finish_axes(axes[1], "dt (s)", "amplitude ratio per period",
                "implicit-Euler damping of the first bending mode")
    save_figure(fig, OUT / "verification.png")
    print(f"\nwritten to {OUT / 'verification.csv'} and {OUT / 'verification.png'}")
