"""What the study and benchmark scripts in ``studies/`` share.

The scenes of ``demos/scenes/`` (the beam is typed once, in ``cantilever.toml``), tables (rows
are dictionaries with the same keys) as CSV for tools and Markdown for the documentation
pages, figures with one look, error norms and observed orders, the Pareto front of speed
against error, nodal values that compare across partitions, and the benchmark record of a run.
"""

from __future__ import annotations

import csv
import tomllib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from solver.physics.terms import Step
from solver.scene import Scene, parse_scene, with_changes

ROOT = Path(__file__).resolve().parents[1]
"""The checkout."""
SCENES = ROOT / "demos" / "scenes"
"""The one folder of scene files."""


def scene_data(name: str = "cantilever") -> dict[str, Any]:
    """The TOML document of ``demos/scenes/<name>.toml``."""
    with open(SCENES / f"{name}.toml", "rb") as f:
        return tomllib.load(f)


def beam(changes: Mapping[str, Any] | None = None, **sections: Any) -> Scene:
    """The cantilever of ``demos/scenes/cantilever.toml``, changed.

    Args:
        changes: ``{"section.key": value}`` applied last (:func:`solver.scene.with_changes`).
        sections: whole sections that replace the file's (``None`` removes one).
    """
    data = scene_data("cantilever")
    for name, value in sections.items():
        if value is None:
            data.pop(name, None)
        else:
            data[name] = value
    scene = parse_scene(data, SCENES, SCENES / "cantilever.toml")
    return with_changes(scene, changes) if changes else scene

Column = tuple[str, str, Callable[[Any], str]]
"""``(key, header, format)`` of one table column."""


def _default(value: Any) -> str:
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def write_csv(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Write ``rows`` (columns: the keys of the first row) to ``path``, creating its folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return path


def markdown_table(rows: Sequence[dict[str, Any]],
                   columns: Sequence[Column] | None = None) -> str:
    """Return ``rows`` as a Markdown table (default: every key, floats to 3 digits)."""
    cols = columns or [(k, k, _default) for k in rows[0]]
    lines = ["| " + " | ".join(header for _, header, _ in cols) + " |",
             "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r[key]) for key, _, fmt in cols) + " |" for r in rows]
    return "\n".join(lines)


def subplots(*args: Any, **kwargs: Any) -> tuple[Any, Any]:
    """``matplotlib.pyplot.subplots`` on the file-only ``Agg`` backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kwargs)


def finish_axes(ax: Any, xlabel: str, ylabel: str, title: str | None = None,
                legend: bool = True) -> None:
    """Label ``ax``, draw the grid of both tick levels and the legend, in the studies' style."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    if legend:
        ax.legend(fontsize=8)


def save_figure(fig: Any, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` as PNG (110 dpi) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def nodal_values(u: Any) -> np.ndarray:
    """Return the values of the vector function ``u`` at its dof nodes, on every rank.

    The rows are ordered by the node coordinates (lexicographically), not by the dof
    numbering, so that two runs of the same mesh compare row by row even when their
    partitions differ: ``nodal_values(u1) - nodal_values(u2)``. Coordinates are compared on
    the grid of :func:`solver.mesh.distribute.node_grid`, as checkpoints are.
    """
    from solver.mesh.distribute import node_grid

    V = u.function_space
    imap, bs = V.dofmap.index_map, V.dofmap.index_map_bs
    n = imap.size_local
    coords = V.tabulate_dof_coordinates()[:n]
    values = u.x.array[: n * bs].reshape(n, bs)
    comm = V.mesh.comm
    coords = np.concatenate(comm.allgather(coords))
    values = np.concatenate(comm.allgather(values))
    scale = max(float(np.ptp(coords)), 1e-300)
    order = np.lexsort(node_grid(coords, scale).T[::-1])
    return np.asarray(values[order])


def peak_memory_mb() -> float:
    """Peak resident memory of this process in MiB (``getrusage``: ``ru_maxrss`` in KiB)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


ASSEMBLY_AND_SOLVE = ("objective", "residual", "jacobian", "linear_solve")
"""The phases within a step that a benchmark times apart (the rest is ``other``)."""


def benchmark_record(summary: dict[str, Any], rows: Sequence[dict[str, Any]],
                     comm: Any) -> dict[str, Any]:
    """Return the benchmark record of one run (collective: every rank calls it).

    Phase times are the largest over the ranks (the slowest rank sets the pace): ``mesh``,
    ``compile`` (forms, mass matrix, solver set-up), ``objective`` (evaluations of ``g``,
    line-search pre-check included), ``residual`` and ``jacobian`` (assembly), ``linear_solve``
    (PETSc's ``KSPSolve`` event, preconditioner set-up and factorisation included), ``output``
    (energies, probes, files). ``other`` is the rest of the step time: vector work and Python
    in and around the SNES (the largest over the ranks of each rank's rest).
    ``outside_petsc`` is ``other / step time``; ``phases_share`` the largest over the ranks of
    a rank's objective, assembly and linear solve over its own step time (at most 1: they
    are parts of the step).
    """
    from mpi4py import MPI

    wall = summary["wall_s"]
    phases = ("mesh", "compile", "objective", "residual", "jacobian", "linear_solve",
              "pc_setup", "output", "total")
    times = {k: float(comm.allreduce(float(wall.get(k, 0.0)), op=MPI.MAX)) for k in phases}
    step_times = np.array([r["wall_s"] for r in rows if r["step"] > 0])
    steps_total = float(comm.allreduce(float(step_times.sum()), op=MPI.MAX))
    # each rank's phases against its own step time (the slowest in one phase need not be the
    # slowest in another, so the largest phases need not add up within the largest steps)
    mine = sum(float(wall.get(k, 0.0)) for k in ASSEMBLY_AND_SOLVE)
    share = float(comm.allreduce(mine / max(float(step_times.sum()), 1e-300), op=MPI.MAX))
    other = float(comm.allreduce(max(0.0, float(step_times.sum()) - mine), op=MPI.MAX))
    newton = summary["newton_its"]
    ksp_total = summary["ksp_its"]["total"]
    memory = comm.allgather(peak_memory_mb())
    return {
        "cells": summary["cells"], "dofs": summary["dofs"], "ranks": comm.size,
        "degree": summary["degree"], "preset": (summary.get("solver") or {}).get("preset"),
        "resolved_preset": (summary.get("solver") or {}).get("resolved_preset"),
        "status": summary["status"], "steps": summary["steps"],
        "wall_s": {**times, "steps": steps_total, "other": other},
        "time_per_step_s": steps_total / max(summary["steps"], 1),
        "median_step_s": float(np.median(step_times)) if step_times.size else 0.0,
        "time_per_newton_s": steps_total / max(newton["total"], 1),
        "newton_per_step": newton["per_step"],
        "newton_median": float(np.median(newton["per_step"])) if newton["per_step"] else 0.0,
        "ksp_per_newton": ksp_total / max(newton["total"], 1),
        "ksp_per_step": summary["ksp_its"]["per_step"],
        "outside_petsc": other / steps_total if steps_total else 0.0,
        "phases_share": share,
        "peak_memory_mb": memory,
        "hessians": ((summary.get("solver") or {}).get("evaluations") or {}).get("hessian"),
        "reuse": (summary.get("solver") or {}).get("reuse"),
        "switched": (summary.get("solver") or {}).get("switched"),
        "versions": summary["versions"],
    }


def _slowest_median(comm: Any, work: Callable[[], object], repeat: int) -> float:
    """The median over ``repeat`` runs of ``work()`` of the slowest rank's wall time."""
    import time

    from mpi4py import MPI

    times = []
    for _ in range(repeat):
        comm.Barrier()
        t0 = time.perf_counter()
        work()
        times.append(comm.allreduce(time.perf_counter() - t0, op=MPI.MAX))
    return float(np.median(times))


def newton_floor(model: Any, dt: float, ksp_per_newton: float, repeat: int = 5) -> dict[str, float]:
    """What one Newton iteration cannot do without, on the same matrix and ranks.

    Times (slowest rank, median of ``repeat``) of one Jacobian assembly, one residual
    assembly, one matrix-vector product, the preconditioner's set-up and one application; the
    floor is ``jacobian + residual + max(pc_apply, matvec * ksp_per_newton)``.
    """
    problem, solver = model.problem, model.solver
    comm = problem.comm
    x, b, y = (model.new_vector() for _ in range(3))
    problem.begin_step(Step(dt, dt, 1.0, 1.0 / dt**2, predictor=x))
    J = problem.J
    out = {"jacobian": _slowest_median(comm, lambda: problem.jacobian(None, x, J, J), repeat),
           "residual": _slowest_median(comm, lambda: problem.residual(None, x, b), repeat),
           "matvec": _slowest_median(comm, lambda: J.mult(b, y), repeat)}
    pc = solver.snes.getKSP().getPC()
    pc.setOperators(J, J)
    out["pc_setup"] = _slowest_median(comm, pc.setUp, 1)
    out["pc_apply"] = _slowest_median(comm, lambda: pc.apply(b, y), repeat)
    out["floor"] = out["jacobian"] + out["residual"] + max(out["pc_apply"],
                                                           out["matvec"] * ksp_per_newton)
    return out


def beam_dofs(h: float, degree: int = 1) -> float:
    """About the dofs of the 1 x 0.1 x 0.1 m beam at mesh size ``h``.

    gmsh puts about ``1/h`` nodes per metre; P2 adds the edge midpoints, as if at ``h / 2``.
    """
    n = degree / h
    return 3 * (n + 1) * (0.1 * n + 1) ** 2


def run_benchmark(out: Path, resolution: float, preset: str, ranks: int = 2, steps: int = 10,
                  degree: int = 1, extra: Sequence[str] = ()) -> dict[str, Any]:
    """Run ``studies/benchmark.py`` in a new process (``mpirun -n ranks``); its record.

    Raises:
        SystemExit: when the benchmark fails (with the end of its standard error).
    """
    import json
    import sys

    run_on_ranks([sys.executable, str(ROOT / "studies" / "benchmark.py"), "--out", str(out),
                  "--resolution", str(resolution), "--steps", str(steps), "--preset", preset,
                  "--degree", str(degree), *extra], ranks, "benchmark")
    record: dict[str, Any] = json.loads((Path(out) / "benchmark.json").read_text())
    return record


def run_on_ranks(cmd: Sequence[str], ranks: int, what: str) -> None:
    """Run ``cmd`` (under ``mpirun -n ranks`` if ``ranks > 1``) with the project importable.

    Raises:
        SystemExit: when it fails (with the end of its standard error).
    """
    import os
    import subprocess

    full = ["mpirun", "-n", str(ranks), *cmd] if ranks > 1 else list(cmd)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(full, capture_output=True, text=True, env=env, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{what} failed ({' '.join(full)}):\n{proc.stderr[-2000:]}")


def replace_doc_block(name: str, text: str, docs: Path | None = None) -> Path:
    """Replace the block ``name`` of the documentation; returns its page.

    The block is the text between ``<!-- name:start -->`` and ``<!-- name:end -->`` in the one
    page of ``docs`` (default the site's ``docs/``) that holds it.
    """
    docs = docs or ROOT / "docs"
    start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
    pages = [p for p in sorted(docs.glob("*.md")) if start in p.read_text()]
    if len(pages) != 1:
        raise SystemExit(f"the block {name!r} is in {len(pages)} pages of {docs}, not one")
    head, rest = pages[0].read_text().split(start, 1)
    _, tail = rest.split(end, 1)
    pages[0].write_text(head + start + "\n" + text.strip("\n") + "\n" + end + tail)
    return pages[0]


def publish(name: str, lines: Sequence[str], docs: bool = True) -> None:
    """Print a study's report ``lines``; with ``docs`` it becomes the docs' block ``name``.

    The block is replaced by :func:`replace_doc_block`, so that no figure in the documentation
    is typed by hand.
    """
    report = "\n".join(lines).strip("\n")
    print(report)
    if docs:
        replace_doc_block(name, report)


def observed_orders(sizes: Sequence[float], errors: Sequence[float]) -> list[float]:
    """Return the observed orders ``log(e_i / e_{i+1}) / log(h_i / h_{i+1})``.

    One order per pair of successive levels; the sizes ``h_i`` are mesh sizes or time steps.
    """
    return [float(np.log(errors[i] / errors[i + 1]) / np.log(sizes[i] / sizes[i + 1]))
            for i in range(len(sizes) - 1)]


def error_norms(u_h: Any, degree: int, exact: Callable[[np.ndarray], np.ndarray],
                raise_by: int = 2) -> tuple[float, float]:
    """Return the ``L2`` norm and the ``H1`` seminorm of ``u_h - u``.

    Both ``u_h`` and the exact solution (``exact(x)``: values at the points ``x``, shape
    ``(3, n)``) are interpolated into the Lagrange space of degree ``degree + raise_by``
    (``degree``: that of ``u_h``) and the difference ``e`` is integrated exactly there:
    ``||e||_0 = (int e . e dx)^(1/2)``, ``|e|_1 = (int grad e : grad e dx)^(1/2)``.
    """
    from mpi4py import MPI

    import dolfinx.fem
    import ufl

    from solver import _compat

    V = u_h.function_space
    mesh = V.mesh
    W = _compat.vector_function_space(mesh, "Lagrange", degree + raise_by)
    e, w = dolfinx.fem.Function(W), dolfinx.fem.Function(W)
    e.interpolate(u_h)
    w.interpolate(exact)
    e.x.array[:] -= w.x.array
    dx = ufl.Measure("dx", domain=mesh,
                     metadata={"quadrature_degree": 2 * (degree + raise_by)})

    def integral(expr: Any) -> float:
        local = dolfinx.fem.assemble_scalar(dolfinx.fem.form(expr * dx))
        return float(mesh.comm.allreduce(local, op=MPI.SUM))

    return (float(np.sqrt(integral(ufl.inner(e, e)))),
            float(np.sqrt(integral(ufl.inner(ufl.grad(e), ufl.grad(e))))))


def pareto_front(rows: Sequence[dict[str, Any]], cost: str, error: str) -> list[int]:
    """Return the indices of the rows on the Pareto front of ``(cost, error)``.

    A row is on the front when no other row has both a lower-or-equal cost and a
    lower-or-equal error with at least one of them strictly lower.
    """
    front = []
    for i, r in enumerate(rows):
        dominated = any(
            o[cost] <= r[cost] and o[error] <= r[error]
            and (o[cost] < r[cost] or o[error] < r[error])
            for j, o in enumerate(rows) if j != i)
        if not dominated:
            front.append(i)
    return front


def power_law_exponent(points: Sequence[tuple[float, float]], min_size: float = 0.0) -> float:
    """The exponent ``b`` of ``t = a n^b`` fitted (least squares in log-log) to ``(n, t)``.

    Only points with ``n >= min_size`` count; fewer than two give ``nan``.
    """
    pts = [(n, t) for n, t in points if n >= min_size]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])
