"""Contact verification and hard cases: the tables of the documentation's Contact page.

Usage: ``mpirun -n 2 python studies/contact.py --out out/contact`` (``make contact``). Runs the
drop (``demos/scenes/drop.toml``), the block on a 30 degree slope for several ``mu``, the Hertz
indentation (``demos/scenes/hertz.toml``) with a convergence table in ``d_hat``, a soft ball
(``meshes/ball.geo``) falling on the ground and struck by a moving sphere, and three hard cases;
prints the tables, writes them as CSV to ``--out`` and replaces the docs page's block between
``<!-- contact:start -->`` and ``<!-- contact:end -->`` (``--no-docs``: leave it).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

from solver.scene import load_scene, with_changes
from solver.simulation import run

from study_tools import markdown_table, replace_doc_block, write_csv

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "demos" / "scenes"
THETA = math.radians(30.0)
G = 9.81


def _newton(rows: list[dict[str, Any]], touching: bool | None = None) -> list[int]:
    """Newton iterations of the steps (with contact force, without, or all)."""
    return [int(r["newton_its"]) for r in rows[1:]
            if touching is None or (abs(r["contact_force_z"]) > 0) == touching]


def _run(scene: Any, out: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    result = run(scene, out)
    return result.summary, result.rows


def drop(out: Path) -> list[dict[str, Any]]:
    scene = load_scene(SCENES / "drop.toml")
    summary, rows = _run(scene, out / "drop")
    weight = scene.material.density * math.prod(scene.mesh.size) * G
    c = summary["contact"]
    wall = summary["wall_s"]
    share = (c["wall_s"]["assembly"] + c["wall_s"]["filter"]) / wall["total"]
    free, touching = _newton(rows, False), _newton(rows, True)
    return [{"quantity": "resting force / weight", "value": rows[-1]["contact_force_z"] / weight},
            {"quantity": "smallest gap (m)", "value": c["min_distance"]},
            {"quantity": "Newton per step, free flight (median / max)",
             "value": f"{np.median(free):g} / {max(free)}"},
            {"quantity": "Newton per step, in contact (median / max)",
             "value": f"{np.median(touching):g} / {max(touching)}"},
            {"quantity": "share of the run in contact terms + filter", "value": share},
            {"quantity": "steps, cutbacks", "value": f"{summary['steps']}, {summary['cutbacks']}"}]


def slope(out: Path) -> list[dict[str, Any]]:
    base = load_scene(SCENES / "drop.toml")
    table = []
    for mu in (0.0, 0.2, 0.4, 0.6, 0.8):
        scene = with_changes(base, {
            "gravity.acceleration": [G * math.sin(THETA), 0.0, -G * math.cos(THETA)],
            "obstacle[0].point": [0.0, 0.0, -9e-4], "obstacle[0].friction": mu,
            "time.end": 0.6, "damping": None, "output.xdmf": False})
        summary, rows = _run(scene, out / f"slope_mu{mu}")
        t = np.array([r["t"] for r in rows])
        foot = np.array([r["foot_ux"] for r in rows])
        late = t >= 0.3
        speed = np.polyfit(t[late], foot[late], 1)[0]
        v = np.array([r["momentum_x"] for r in rows]) / (scene.material.density * 0.008)
        a = np.polyfit(t[late], v[late], 1)[0]
        expected = max(0.0, G * (math.sin(THETA) - mu * math.cos(THETA)))
        table.append({"mu": mu, "regime": "slides" if mu < math.tan(THETA) else "sticks",
                      "a (m/s^2)": a, "g (sin - mu cos)": expected,
                      "foot speed t>0.3 s (m/s)": speed,
                      "newton median": float(np.median(_newton(rows))),
                      "min gap (m)": summary["contact"]["min_distance"]})
    return table


TAN_SLOPE = math.atan(0.5)
STIFF = {"model": "neo-hookean", "youngs_modulus": 1e9, "poisson_ratio": 0.3, "density": 1000.0}


def ipc_slope(out: Path) -> list[dict[str, Any]]:
    """The IPC paper's slope, ``tan(theta) = 0.5``: a stiff block released at its resting gap."""
    base = with_changes(load_scene(SCENES / "drop.toml"), {
        "material": STIFF, "damping": None, "output.xdmf": False, "output.probes": {},
        "time.integrator": "implicit-euler"})
    settle = with_changes(base, {"gravity.acceleration": [0.0, 0.0, -G * math.cos(TAN_SLOPE)],
                                 "obstacle[0].point": [0.0, 0.0, -3.46e-4], "time.end": 1.0,
                                 "damping": {"mass": 20.0}})
    gap = _run(settle, out / "ipc_settle")[1][-1]["min_distance"]
    table = []
    for mu in (0.5, 0.49):
        scene = with_changes(base, {
            "gravity.acceleration": [G * math.sin(TAN_SLOPE), 0.0, -G * math.cos(TAN_SLOPE)],
            "obstacle[0].point": [0.0, 0.0, -gap], "obstacle[0].friction": mu,
            "contact.friction_velocity": 1e-5, "time.end": 2.5})
        summary, rows = _run(scene, out / f"ipc_slope_mu{mu}")
        t, slide = rows[-1]["t"], rows[-1]["com_x"] - rows[0]["com_x"]
        expected = 0.5 * max(0.0, G * (math.sin(TAN_SLOPE) - mu * math.cos(TAN_SLOPE))) * t**2
        newton = _newton(rows)
        table.append({"mu": mu, "slide in 2.5 s (m)": slide,
                      "0.5 g (sin - mu cos) t^2 (m)": expected,
                      "friction_iterations": scene.contact.friction_iterations,
                      "newton median / max": f"{np.median(newton):g} / {max(newton)}",
                      "cutbacks": summary["cutbacks"]})
    return table


def hertz_p2(out: Path) -> list[dict[str, Any]]:
    """The Hertz indentation with P2 elements (vertices and edge midpoints as contact points)."""
    base = load_scene(SCENES / "hertz.toml")
    m, R = base.material, base.obstacles[0].radius  # type: ignore[union-attr]
    scene = with_changes(base, {"discretization.degree": 2})
    summary, rows = _run(scene, out / "hertz_p2")
    delta = np.array([-r["tip_uz"] for r in rows[1:]])
    force = np.array([-4 * r["contact_force_z"] for r in rows[1:]])
    ratio = force / hertz_force(delta, m.youngs_modulus, m.poisson_ratio, R)
    return [{"delta (m)": d, "F (N)": f, "F / F_Hertz": r, "newton its": int(n),
             "cutbacks": summary["cutbacks"], "dofs": summary["dofs"]}
            for d, f, r, n in zip(delta, force, ratio, _newton(rows), strict=True)]


def hertz_force(delta: np.ndarray, E: float, nu: float, R: float) -> np.ndarray:
    """``F = 4/3 E/(1 - nu^2) sqrt(R) delta^(3/2)``."""
    return 4.0 / 3.0 * E / (1 - nu**2) * math.sqrt(R) * delta**1.5


def hertz(out: Path) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    base = load_scene(SCENES / "hertz.toml")
    m, R = base.material, base.obstacles[0].radius  # type: ignore[union-attr]
    curve, convergence = [], []
    for d_hat in (4e-4, 2e-4, 1e-4, 5e-5):
        scene = with_changes(base, {"contact.distance": d_hat,
                                    "obstacle[0].center": [0.0, 0.0, R + d_hat]})
        summary, rows = _run(scene, out / f"hertz_{d_hat:g}")
        delta = np.array([-r["tip_uz"] for r in rows[1:]])
        force = np.array([-4 * r["contact_force_z"] for r in rows[1:]])
        ratio = force / hertz_force(delta, m.youngs_modulus, m.poisson_ratio, R)
        exponent = float(np.polyfit(np.log(delta[1:]), np.log(force[1:]), 1)[0])
        convergence.append({"d_hat (m)": d_hat, "F / F_Hertz at last step": ratio[-1],
                            "exponent": exponent, "smallest gap (m)":
                            summary["contact"]["min_distance"],
                            "newton median": float(np.median(_newton(rows)))})
        if d_hat == 1e-4:
            curve = [{"delta (m)": d, "F (N)": f, "F_Hertz (N)": f / r, "F / F_Hertz": r}
                     for d, f, r in zip(delta, force, ratio, strict=True)]
    return curve, convergence


def _case(name: str, scene: Any, out: Path) -> dict[str, Any]:
    summary, rows = _run(scene, out / name.replace(" ", "_"))
    newton = _newton(rows)
    return {"case": name, "status": summary["status"], "steps": summary["steps"],
            "cutbacks": summary["cutbacks"], "newton median": float(np.median(newton)),
            "newton max": max(newton), "min gap (m)": summary["contact"]["min_distance"],
            "final |F_z| / weight": abs(rows[-1]["contact_force_z"]) / (
                summary_weight(scene)), "ranks": MPI.COMM_WORLD.size}


def summary_weight(scene: Any) -> float:
    """``rho V g`` of a box scene (the ball: its analytic volume)."""
    if scene.mesh.generator == "box":
        volume = math.prod(scene.mesh.size)
    else:
        volume = 4.0 / 3.0 * math.pi * 0.1**3
    return scene.material.density * volume * G


def hard_cases(out: Path) -> list[dict[str, Any]]:
    drop_scene = load_scene(SCENES / "drop.toml")
    ball = with_changes(drop_scene, {
        "mesh": {"file": str(ROOT / "meshes" / "ball.geo"), "resolution": 0.04},
        "obstacle[0].point": [0.0, 0.0, -0.2], "output.probes": {}, "time.end": 1.0})
    struck = with_changes(ball, {"obstacle": [
        {"shape": "plane", "point": [0.0, 0.0, -0.2], "normal": [0.0, 0.0, 1.0]},
        {"shape": "sphere", "center": [-0.4, 0.0, -0.1], "radius": 0.08,
         "velocity": [0.8, 0.0, 0.0]}]})
    thrown = with_changes(drop_scene, {"initial": {"velocity": [0.0, 0.0, -10.0]},
                                       "time.dt": 1 / 30, "time.end": 1.0, "damping": None})
    s = math.sqrt(0.5)
    wedge = with_changes(drop_scene, {"obstacle": [
        {"shape": "plane", "point": [0.0, 0.0, -0.05], "normal": [s, 0.0, s]},
        {"shape": "plane", "point": [0.2, 0.0, -0.05], "normal": [-s, 0.0, s]}],
        "time.end": 1.0})
    stiff = with_changes(drop_scene, {"material.youngs_modulus": 1e9,
                                      "obstacle[0].point": [0.0, 0.0, -5e-4],
                                      "time.end": 0.5})
    cases = (("ball on the ground", ball), ("ball struck by a moving sphere", struck),
             ("thrown at 10 m/s, dt = 1/30", thrown), ("wedge of two planes", wedge),
             ("E = 1e9 resting", stiff))
    return [_case(name, scene, out) for name, scene in cases]


def section(tables: dict[str, list[dict[str, Any]]]) -> str:
    parts = [f"Measured by `studies/contact.py` (`make contact`) on {MPI.COMM_WORLD.size} "
             "rank(s).\n"]
    for title, rows in tables.items():
        parts.append(f"**{title}**\n\n{markdown_table(rows)}")
    return "\n".join(parts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/contact")
    parser.add_argument("--no-docs", action="store_true", help="leave the docs pages alone")
    args = parser.parse_args()
    out = Path(args.out)
    curve, convergence = hertz(out)
    tables = {"Drop on the ground (demos/scenes/drop.toml)": drop(out),
              "Block on a 30 degree slope (tan 30 = 0.577)": slope(out),
              "The IPC slope, tan(theta) = 0.5, E = 1e9 (released at its resting gap)":
                  ipc_slope(out),
              "Hertz indentation, d_hat = 1e-4 m (P1, graded slab)": curve,
              "Hertz against d_hat": convergence,
              "Hertz indentation, P2 (the same slab)": hertz_p2(out),
              "Hard cases": hard_cases(out)}
    if MPI.COMM_WORLD.rank != 0:
        return
    text = section(tables)
    print(text)
    for i, rows in enumerate(tables.values()):
        write_csv(rows, out / f"contact_{i}.csv")
    if not args.no_docs:
        replace_doc_block("contact", text)


if __name__ == "__main__":
    main()
