"""Named PETSc option sets for the step solver and the ``auto`` rule (data only, no PETSc).

Every preset is a set of options without prefix; raw options given by the user (scene
``[solver] options`` or the command line) override them. :func:`resolve_plan` is where
``auto`` becomes a concrete preset, by the size of the problem: whoever builds the solver calls
it; the solver itself only takes a concrete name.
"""

from __future__ import annotations

__all__ = ["AUTO", "AUTO_CONTACT_LU_MAX_DOFS", "AUTO_LU_MAX_DOFS", "AUTO_NEWTON_MAX_DOFS",
           "AUTO_SWITCH_ITS", "DEFAULT_PREFIX", "LINEAR_FALLBACK", "PRESETS", "PRESET_NAMES",
           "REUSE", "auto_plan", "parse_petsc_args", "resolve_plan", "unprefixed"]

DEFAULT_PREFIX = "elasto_"
"""The options prefix of the step solver."""

_NEWTON = {
    "snes_type": "newtonls",
    "snes_linesearch_type": "bt",
    "snes_rtol": "1e-9",
    "snes_atol": "1e-12",
    "snes_stol": "0",
    "snes_max_it": "100",
}

_TRUNCATED = {"snes_max_linear_solve_fail": "1000000"}
"""Iterative Newton: a Krylov solve stopped early still gives a direction for the search.

The iterative presets solve each Newton system to ``ksp_rtol = 1e-6`` (inexact Newton): on the
cantilever at 56049 dofs this halves the CG iterations (31.5 -> 17.5 per Newton iteration at
``1e-10``) without adding Newton iterations.
"""

_LINE_SEARCH = {
    "snes_linesearch_type": "bt",
    "snes_atol": "1e-12",
    "snes_stol": "0",
}

_GAMG = {
    "pc_type": "gamg",
    "pc_gamg_threshold": "0.01",
    "mg_levels_ksp_type": "chebyshev",
    "mg_levels_pc_type": "jacobi",
}

_CG_GAMG = {
    **_NEWTON,
    **_TRUNCATED,
    "ksp_type": "cg",
    "ksp_rtol": "1e-6",
    "ksp_max_it": "1000",
    **_GAMG,
}

_LBFGS = {
    **_LINE_SEARCH,
    "snes_type": "qn",
    "snes_qn_type": "lbfgs",
    "snes_qn_m": "20",
    "snes_qn_scale_type": "jacobian",
    "snes_rtol": "1e-9",
    "snes_max_it": "1000",
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}

PRESETS: dict[str, dict[str, str]] = {
    "newton-lu": {
        **_NEWTON,
        "ksp_type": "preonly",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "mumps",
    },
    "newton-cg-gamg": _CG_GAMG,
    "newton-cg-jacobi": {
        **_NEWTON,
        **_TRUNCATED,
        "ksp_type": "cg",
        "ksp_rtol": "1e-6",
        "ksp_max_it": "20000",
        "pc_type": "jacobi",
    },
    "newton-gmres-sor": {
        **_NEWTON,
        **_TRUNCATED,
        "ksp_type": "gmres",
        "ksp_gmres_restart": "100",
        "ksp_rtol": "1e-6",
        "ksp_max_it": "20000",
        "pc_type": "sor",
    },
    "lbfgs": _LBFGS,
    "newton-lu-reuse": {
        **_NEWTON,
        **_TRUNCATED,
        "ksp_type": "cg",
        "ksp_rtol": "1e-6",
        "ksp_max_it": "200",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "mumps",
    },
    "newton-cg-gamg-reuse": _CG_GAMG,  # the same options; nonlinear.reuse keeps its hierarchy
    "lbfgs-reuse": _LBFGS,  # the same options; nonlinear.reuse keeps its initial Hessian
    "lbfgs-gamg-reuse": {
        **{k: v for k, v in _LBFGS.items() if not k.startswith("pc_")},
        "ksp_type": "cg",
        "ksp_rtol": "1e-1",
        "ksp_max_it": "50",
        **_GAMG,
    },
    "ncg": {
        **_LINE_SEARCH,
        "snes_type": "ncg",
        "snes_ncg_type": "prp",
        "snes_linesearch_type": "cp",
        "snes_rtol": "1e-9",
        "snes_max_it": "10000",
    },
}
"""Named option sets (without prefix). Raw options given by the user override them.

* ``newton-lu``: Newton (``newtonls`` + ``bt`` on ``g``), each linear system solved by MUMPS
  LU. Robust and, up to some 1e5 dofs, the fastest.
* ``newton-cg-gamg``: Newton with conjugate gradients preconditioned by smoothed-aggregation
  algebraic multigrid (the six rigid-body modes as near-nullspace): memory and time per linear
  solve grow about linearly with the mesh.
* ``newton-cg-jacobi``: Newton with Jacobi-preconditioned CG: no set-up, but the iteration count
  grows with the condition number (fine meshes, large ``dt``).
* ``newton-gmres-sor``: Newton with GMRES preconditioned by SOR (Gauss-Seidel sweeps, local to
  each rank).
* ``lbfgs``: L-BFGS (SNES ``qn``) with the ``bt`` line search on ``g``; the initial inverse
  Hessian is the Jacobian of the first iterate of each step (factorised by MUMPS once per step),
  later iterations only back-substitute. Like Newton, it finishes with the residual switch
  when the energy line search stalls at the round-off floor of ``g``; at the round-off stop it
  takes residual steps on its factorisation (then Newton steps if those stall) to the SNES
  tolerance, so that it ends where Newton does.
* ``newton-lu-reuse``: Newton with CG preconditioned by a MUMPS factorisation that is kept
  across Newton iterations and steps and rebuilt by :class:`solver.nonlinear.reuse.RefreshRule` (a
  fresh factorisation makes CG converge in one iteration; an aged one in a few).
* ``newton-cg-gamg-reuse``: ``newton-cg-gamg`` with its multigrid hierarchy kept the same way.
* ``lbfgs-reuse``: ``lbfgs`` whose initial Hessian (Jacobian and factorisation) is kept across
  steps; the rule counts L-BFGS iterations per step instead of Krylov iterations.
* ``lbfgs-gamg-reuse``: ``lbfgs-reuse`` whose initial inverse Hessian is CG + GAMG on the kept
  Jacobian, solved to ``ksp_rtol = 0.1`` (memory about linear in the mesh, where a factorisation
  is not).
* ``ncg``: nonlinear conjugate gradients (Polak-Ribiere), unpreconditioned, with PETSc's ``cp``
  line search (a secant search for ``dg/da = -F(x - a y) . y = 0`` along the direction): no
  Jacobian, no linear solves, no residual switch.

The iterative Newton presets are truncated Newton methods: a Krylov solve stopped by its
iteration limit or by negative curvature (CG on an indefinite Hessian) still gives a descent
direction for the line search (``snes_max_linear_solve_fail``); only a zero direction fails
the step (``DIVERGED_LINEAR_SOLVE``).
"""


REUSE: dict[str, dict[str, float]] = {
    "newton-lu-reuse": {"max_krylov": 60, "growth": 10.0, "floor": 30},
    "newton-cg-gamg-reuse": {"max_krylov": 150, "growth": 3.0, "floor": 40},
    "lbfgs-reuse": {"max_krylov": 50, "growth": 4.0, "floor": 16},
    "lbfgs-gamg-reuse": {"max_krylov": 50, "growth": 4.0, "floor": 16},
}
"""The presets whose preconditioner is kept across Newton iterations and steps, with the
parameters of their :class:`solver.nonlinear.reuse.RefreshRule`."""


LINEAR_FALLBACK: dict[str, str] = {
    "newton-lu": "newton-gmres-sor",
    "newton-lu-reuse": "newton-gmres-sor",
    "lbfgs": "newton-gmres-sor",
    "lbfgs-reuse": "newton-gmres-sor",
    "newton-cg-gamg": "newton-lu",
    "newton-cg-gamg-reuse": "newton-lu",
    "lbfgs-gamg-reuse": "newton-lu",
    "newton-cg-jacobi": "newton-lu",
    "newton-gmres-sor": "newton-lu",
}
"""The preset a step whose linear solve failed (``DIVERGED_LINEAR_SOLVE``: a factorisation
that broke down, a zero Krylov direction) is solved again with before it is cut back: Newton
with another kind of linear solver, a direct one for the iterative presets and GMRES (which
neither factorises nor needs a definite matrix) for the factorising ones. ``ncg`` solves no
linear systems."""


AUTO = "auto"
"""The default preset name: :func:`auto_plan` picks presets by the size of the problem."""

AUTO_NEWTON_MAX_DOFS = 2_000
"""Up to this size (global dofs) ``auto`` is plain ``newton-lu``: every preset's step takes a
few milliseconds there (the solver study's 576-dof rows are within the machine's noise) and
Newton with a fresh factorisation is the most robust."""

AUTO_LU_MAX_DOFS = 20_000
"""Largest problem (global dofs) for which ``auto`` factorises (MUMPS) rather than using GAMG.

Measured by ``studies/scaling.py`` and ``studies/benchmark.py`` on the cantilever (see the
performance page of the docs): below this size a factorisation is cheaper than GAMG's set-up
plus its CG iterations; above it LU's superlinear time and memory lose.
"""

AUTO_SWITCH_ITS = 30
"""L-BFGS iterations in one step above which ``auto`` switches to its Newton preset.

The solver study: plain L-BFGS lost to Newton where it needed 50 and 78 iterations per step
(dt = 0.2 s) and won at up to 39; with a kept factorisation it failed at 141 to 280. The first
preset's solves stop here."""


AUTO_CONTACT_LU_MAX_DOFS = 100_000
"""Largest problem (global dofs) with contact for which ``auto`` is ``newton-lu``.

The barrier's Hessian changes by orders of magnitude within a step: L-BFGS's secant model
cannot follow it (the P1 Hertz indentation, 6963 dofs: 30 L-BFGS iterations then a switch to
Newton's 10 in its first step), and on the P2 indentation (48690 dofs) ``newton-cg-gamg-reuse``
was cut back to ``dt/128`` in its first steps where ``newton-lu`` took 11 iterations a step
without a cutback (``make contact``)."""


def auto_plan(dofs: int, contact: bool = False) -> tuple[str, str | None]:
    """The presets ``auto`` stands for at ``dofs`` global dofs: the first, and its Newton preset.

    A run switches to the second (``None``: none) when the first fails a step or needs more
    than :data:`AUTO_SWITCH_ITS` iterations in one.

    * up to :data:`AUTO_NEWTON_MAX_DOFS`: ``newton-lu``;
    * up to :data:`AUTO_LU_MAX_DOFS`: ``lbfgs-reuse``, then ``newton-lu-reuse``;
    * above: ``lbfgs-gamg-reuse``, then ``newton-cg-gamg-reuse``.

    With ``contact`` (a term that filters steps): Newton only, ``newton-lu`` up to
    :data:`AUTO_CONTACT_LU_MAX_DOFS`, ``newton-cg-gamg-reuse`` above.
    """
    if contact:
        return ("newton-lu" if dofs <= AUTO_CONTACT_LU_MAX_DOFS else "newton-cg-gamg-reuse",
                None)
    if dofs <= AUTO_NEWTON_MAX_DOFS:
        return "newton-lu", None
    if dofs <= AUTO_LU_MAX_DOFS:
        return "lbfgs-reuse", "newton-lu-reuse"
    return "lbfgs-gamg-reuse", "newton-cg-gamg-reuse"


PRESET_NAMES: tuple[str, ...] = (AUTO, *PRESETS)
"""Every name ``[solver] preset`` and ``--preset`` accept (the one list)."""


def resolve_plan(preset: str, dofs: int, contact: bool = False) -> tuple[str, str | None]:
    """Return the concrete preset ``preset`` names at ``dofs`` global dofs, and its switch.

    Only ``auto`` switches (:func:`auto_plan`); a named preset is kept (``None``).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown solver preset {preset!r}; known presets: "
                         f"{', '.join(PRESET_NAMES)}")
    return auto_plan(dofs, contact) if preset == AUTO else (preset, None)


def unprefixed(key: str, prefix: str) -> str:
    """Return the option name ``key`` without leading dashes and without ``prefix``."""
    key = key.lstrip("-")
    return key[len(prefix):] if key.startswith(prefix) else key


def parse_petsc_args(args: list[str]) -> dict[str, str]:
    """Turn ``["-snes_rtol", "1e-8", "-snes_monitor"]`` into ``{"snes_rtol": "1e-8", ...}``.

    A token that starts with ``-`` and is not a number is an option name; the next token is
    its value unless it is another option name (then the value is empty, a flag).

    Raises:
        ValueError: for a token that is neither an option name nor a value after one.
    """

    def is_name(tok: str) -> bool:
        if not tok.startswith("-") or len(tok) < 2:
            return False
        try:
            float(tok)
        except ValueError:
            return True
        return False

    out: dict[str, str] = {}
    i = 0
    while i < len(args):
        tok = args[i]
        if not is_name(tok):
            raise ValueError(f"unexpected argument {tok!r}: PETSc options look like -name value")
        value = ""
        if i + 1 < len(args) and not is_name(args[i + 1]):
            value = args[i + 1]
            i += 1
        out[tok.lstrip("-")] = value
        i += 1
    return out
