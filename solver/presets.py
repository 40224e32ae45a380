"""Named PETSc option sets for the step solver, the ``auto`` rule, and option handling.

Every preset is a set of options without prefix; raw options given by the user (scene
``[solver] options`` or the command line) override them. :func:`resolve_plan` is where
``auto`` becomes a concrete preset, by the size of the problem: whoever builds the solver calls
it; the solver itself only takes a concrete name.
"""

from __future__ import annotations

import ctypes
import math
import re

from petsc4py import PETSc

import numpy as np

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
    "newton-cg-gamg-reuse": _CG_GAMG,  # the same options; solver.reuse keeps its hierarchy
    "lbfgs-reuse": _LBFGS,  # the same options; solver.reuse keeps its initial Hessian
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
  across Newton iterations and steps and rebuilt by :class:`solver.reuse.RefreshRule` (a fresh
  factorisation makes CG converge in one iteration; an aged one in a few).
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
parameters of their :class:`solver.reuse.RefreshRule`."""


AUTO = "auto"
"""The default preset name: :func:`auto_plan` picks presets by the size of the problem."""

AUTO_NEWTON_MAX_DOFS = 2_000
"""Up to this size (global dofs) ``auto`` is plain ``newton-lu``: every preset's step takes a
few milliseconds there (the solver study's 576-dof rows are within the machine's noise) and
Newton with a fresh factorisation is the most robust."""

AUTO_LU_MAX_DOFS = 20_000
"""Largest problem (global dofs) for which ``auto`` factorises (MUMPS) rather than using GAMG.

Measured by ``studies/scaling.py`` and ``studies/benchmark.py`` on the cantilever (see the
README's Performance section): below this size a factorisation is cheaper than GAMG's set-up
plus its CG iterations; above it LU's superlinear time and memory lose.
"""

AUTO_SWITCH_ITS = 30
"""L-BFGS iterations in one step above which ``auto`` switches to its Newton preset.

The solver study: plain L-BFGS lost to Newton where it needed 50 and 78 iterations per step
(dt = 0.2 s) and won at up to 39; with a kept factorisation it failed at 141 to 280. The first
preset's solves stop here."""


def auto_plan(dofs: int) -> tuple[str, str | None]:
    """The presets ``auto`` stands for at ``dofs`` global dofs: the first, and its Newton preset.

    A run switches to the second (``None``: none) when the first fails a step or needs more
    than :data:`AUTO_SWITCH_ITS` iterations in one.

    * up to :data:`AUTO_NEWTON_MAX_DOFS`: ``newton-lu``;
    * up to :data:`AUTO_LU_MAX_DOFS`: ``lbfgs-reuse``, then ``newton-lu-reuse``;
    * above: ``lbfgs-gamg-reuse``, then ``newton-cg-gamg-reuse``.
    """
    if dofs <= AUTO_NEWTON_MAX_DOFS:
        return "newton-lu", None
    if dofs <= AUTO_LU_MAX_DOFS:
        return "lbfgs-reuse", "newton-lu-reuse"
    return "lbfgs-gamg-reuse", "newton-cg-gamg-reuse"


PRESET_NAMES: tuple[str, ...] = (AUTO, *PRESETS)
"""Every name ``[solver] preset`` and ``--preset`` accept (the one list)."""


def resolve_plan(preset: str, dofs: int) -> tuple[str, str | None]:
    """Return the concrete preset ``preset`` names at ``dofs`` global dofs, and its switch.

    Only ``auto`` switches (:func:`auto_plan`); a named preset is kept (``None``).

    Raises:
        ValueError: for an unknown name (the message lists the known ones).
    """
    if preset not in PRESET_NAMES:
        raise ValueError(f"unknown solver preset {preset!r}; known presets: "
                         f"{', '.join(PRESET_NAMES)}")
    return auto_plan(dofs) if preset == AUTO else (preset, None)


def apply_options(snes: PETSc.SNES, prefix: str, preset: str,
                  user: dict[str, str]) -> tuple[dict[str, str], list[str]]:
    """Set the preset's and the user's options under ``prefix``, read them into ``snes``.

    Options already in PETSc's database under the prefix (e.g. given to the process directly)
    win over both; the options added here are removed again after reading.

    Returns:
        The options in effect (name without prefix -> value), and the user's options PETSc
        did not read (misspelt, or meant for another solver type).
    """
    opts = PETSc.Options()
    merged = {**PRESETS[preset], **{unprefixed(k, prefix): v for k, v in user.items()}}
    added = []
    for key, value in merged.items():
        full = prefix + key
        if not opts.hasName(full):
            opts.setValue(full, value)
            added.append(full)
    try:
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
    except PETSc.Error as err:
        named = user or PRESETS[preset]
        given = " ".join(f"-{prefix}{unprefixed(k, prefix)} {v}".rstrip()
                         for k, v in named.items())
        why = _PETSC_ERRORS.get(err.ierr, f"PETSc error {err.ierr}")
        raise ValueError(f"PETSc refused the solver options ({why}): {given}") from None
    finally:
        unread = unread_options(prefix, [unprefixed(k, prefix) for k in user])
        effective = {k: opts.getString(prefix + k, "") for k in merged if k not in unread}
        for full in added:
            opts.delValue(full)
    return effective, unread


def unread_options(prefix: str, names: list[str]) -> list[str]:
    """The options ``prefix + name`` that PETSc's database holds but nothing has read.

    Asked through ``PetscOptionsUsed`` (petsc4py does not wrap it); ``mat_*`` options are
    read only when a factorisation is set up and are not judged. An empty list where the
    library cannot be asked.
    """
    lib = petsc_library()
    if lib is None:
        return []
    unread = []
    for name in names:
        if name.startswith("mat_"):
            continue
        used = ctypes.c_int(1)
        if lib.PetscOptionsUsed(None, (prefix + name).encode(), ctypes.byref(used)) == 0 \
                and not used.value:
            unread.append(name)
    return unread


def set_lag(snes: PETSc.SNES, what: str, lag: int) -> None:
    """Call ``SNESSetLag<what>``: ``what`` is ``Preconditioner`` or ``Jacobian``.

    petsc4py wraps neither.

    ``-2``: rebuild at the next occasion, then keep; ``-1``: keep; ``1``: rebuild every time.
    """
    method = getattr(snes, f"setLag{what}", None)
    if method is not None:
        method(lag)
        return
    lib = petsc_library()
    if lib is None:
        raise RuntimeError(f"PETSc's library cannot be found to set the {what} lag")
    integer = ctypes.c_int64 if np.dtype(PETSc.IntType).itemsize == 8 else ctypes.c_int32
    code = getattr(lib, f"SNESSetLag{what}")(ctypes.c_void_p(snes.handle), integer(lag))
    if code != 0:
        raise RuntimeError(f"SNESSetLag{what} failed with PETSc error {code}")


def petsc_library() -> ctypes.CDLL | None:
    """The PETSc library petsc4py loaded (found in this process's memory map)."""
    try:
        with open("/proc/self/maps") as f:
            paths = {line.split()[-1] for line in f if "/libpetsc" in line}
        return ctypes.CDLL(sorted(paths)[0]) if paths else None
    except (OSError, IndexError):
        return None


_PETSC_ERRORS = {56: "not supported", 62: "an invalid argument", 63: "a value out of range",
                 86: "an unknown type"}
"""The PETSc error codes a bad option value gives, as words."""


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




_KSP_TYPES = ("preonly", "cg", "gmres", "fgmres", "lgmres", "minres", "bcgs", "bicg", "cr",
              "gcr", "tfqmr", "richardson", "chebyshev")
_PC_TYPES = ("none", "lu", "cholesky", "ilu", "icc", "jacobi", "pbjacobi", "bjacobi", "sor",
             "asm", "gamg", "mg", "hypre")
_CHOICES: dict[str, tuple[str, ...]] = {
    "snes_type": ("newtonls", "newtontr", "qn", "ncg", "ngmres", "nrichardson", "anderson"),
    "snes_linesearch_type": ("bt", "basic", "l2", "cp", "nleqerr"),
    "snes_qn_type": ("lbfgs", "broyden", "badbroyden"),
    "snes_qn_scale_type": ("none", "scalar", "diagonal", "jacobian"),
    "snes_qn_restart_type": ("none", "powell", "periodic"),
    "snes_ncg_type": ("fr", "prp", "hs", "dy", "cd"),
    "ksp_type": _KSP_TYPES, "mg_levels_ksp_type": _KSP_TYPES, "mg_coarse_ksp_type": _KSP_TYPES,
    "pc_type": _PC_TYPES, "mg_levels_pc_type": _PC_TYPES, "mg_coarse_pc_type": _PC_TYPES,
    "ksp_norm_type": ("none", "preconditioned", "unpreconditioned", "natural"),
    "pc_factor_mat_solver_type": ("mumps", "superlu_dist", "petsc"),
    "pc_gamg_type": ("agg", "classical", "geo"),
    "pc_hypre_type": ("boomeramg", "pilut", "euclid"),
    "pc_jacobi_type": ("diagonal", "rowmax", "rowsum"),
}
_REALS = ("snes_rtol", "snes_atol", "snes_stol", "snes_divergence_tolerance",
          "snes_linesearch_damping", "snes_linesearch_minlambda", "snes_linesearch_maxstep",
          "ksp_rtol", "ksp_atol", "ksp_divtol", "pc_gamg_threshold", "pc_sor_omega",
          "pc_hypre_boomeramg_strong_threshold", "mg_levels_ksp_chebyshev_esteig")
_INTEGERS = ("snes_max_it", "snes_max_funcs", "snes_max_fail", "snes_max_linear_solve_fail",
             "snes_linesearch_max_it", "snes_linesearch_order", "snes_qn_m", "snes_lag_jacobian",
             "snes_lag_preconditioner", "ksp_max_it", "ksp_gmres_restart", "pc_factor_levels",
             "pc_gamg_agg_nsmooths", "pc_gamg_square_graph", "pc_gamg_coarse_eq_limit",
             "pc_asm_overlap", "pc_bjacobi_blocks", "mg_levels_ksp_max_it")
_FLAGS = ("snes_lag_jacobian_persists", "snes_lag_preconditioner_persists",
          "ksp_initial_guess_nonzero", "pc_gamg_reuse_interpolation")
_MUMPS = re.compile(r"mat_mumps_(icntl|cntl)_\d{1,2}")


def scene_option_problem(name: str, value: str) -> str | None:
    """Why a scene may not set the PETSc option ``name = value``, or ``None`` if it may.

    A scene file may come from someone else, so its ``[solver] options`` are an allow-list:
    tolerances, iteration limits, the built-in SNES/KSP/PC types and MUMPS/GAMG parameters.
    Monitors and viewers (they write files), Python types and option files (they run code) are
    not on it; the command line, the user's own, may pass any option.
    """
    key = unprefixed(name, DEFAULT_PREFIX)
    if key in _CHOICES:
        if value not in _CHOICES[key]:
            return f"= {value!r} is not known; choose one of {', '.join(_CHOICES[key])}"
        return None
    if key in _REALS or (_MUMPS.fullmatch(key) and key.startswith("mat_mumps_cntl")):
        return None if _is_real(value) else f"must be a number, got {value!r}"
    if key in _INTEGERS or _MUMPS.fullmatch(key):
        return None if _is_integer(value) else f"must be an integer, got {value!r}"
    if key in _FLAGS:
        return None if value in ("", "true", "false", "1", "0") else \
            f"must be true or false, got {value!r}"
    return ("is not allowed in a scene file (monitors, viewers, Python types and option "
            "files can write files or run code; tolerances, limits and built-in types are "
            "allowed); pass it on the command line instead")


def _is_real(value: str) -> bool:
    try:
        return math.isfinite(float(value))
    except ValueError:
        return False


def _is_integer(value: str) -> bool:
    return re.fullmatch(r"[+-]?\d{1,9}", value.strip()) is not None
