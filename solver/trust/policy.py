"""The trust rules for input from strangers: what a scene's ``.geo`` and PETSc options may do.

A scene file may come from someone else. Two parts of it could reach past the solver: a gmsh
script (gmsh's language has commands that run programs and touch files) and the PETSc options
of ``[solver] options`` (monitors and viewers write files, Python types run code). Both are
checked here by allow- or refuse-lists; ``--trust-scene`` and the command line (the user's own)
lift them. Pure Python: the scene schema reads these rules without loading PETSc.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from solver.errors import MeshError
from solver.trust.geo_check import check_geo_script

__all__ = ["CHECKED", "MESH_SUFFIXES", "SURFACE_SUFFIXES", "VOUCHED", "Trust", "check_geo",
           "resolve_paths", "scene_option_problem"]


@dataclass(frozen=True)
class Trust:
    """How far a scene's own commands are trusted: one decision, made once and passed down.

    By default (:data:`CHECKED`) a ``.geo`` is held to the allow-list and meshed in a confined
    child: Landlock and no new privileges, resource limits, death with its parent.
    ``--trust-scene`` (:data:`VOUCHED`: the user vouches for the scene) lifts the allow-list and
    Landlock; the limits stay whatever the trust.

    Attributes:
        vouched: the user vouches for the scene's commands (``--trust-scene``).
    """

    vouched: bool = False

    @property
    def allow_list(self) -> bool:
        """Whether a ``.geo`` must pass the allow-list of :mod:`solver.trust.geo_check`."""
        return not self.vouched

    @property
    def landlock(self) -> bool:
        """Whether the meshing child runs under Landlock with no new privileges."""
        return not self.vouched


CHECKED = Trust()
"""A stranger's scene: checked and confined (the default)."""

VOUCHED = Trust(vouched=True)
"""A scene the user vouches for (``--trust-scene``): no allow-list, no Landlock; the limits."""

MESH_SUFFIXES = (".msh", ".geo", ".stl", ".obj")
"""The files ``[mesh] file`` reads (a ``.stl`` or ``.obj`` closed surface is tetrahedralised)."""

SURFACE_SUFFIXES = (".stl", ".obj", ".msh")
"""The surface files of a mesh obstacle."""

OPTIONS_PREFIX = "elasto_"
"""The step solver's options prefix (:data:`solver.nonlinear.presets.DEFAULT_PREFIX`)."""


def check_geo(path: Path) -> None:
    """Refuse a ``.geo`` script outside the allow-list of :mod:`solver.trust.geo_check`.

    Raises:
        MeshError: a missing file, or naming the file, the line and the word refused.
    """
    if not path.is_file():
        raise MeshError(f"mesh file {str(path)!r} does not exist")
    check_geo_script(path)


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
_BIG = 10**7
_INTEGERS: dict[str, tuple[int, int]] = {
    "snes_max_it": (0, _BIG), "snes_max_funcs": (1, 10**9), "snes_max_fail": (0, _BIG),
    "snes_max_linear_solve_fail": (0, _BIG), "snes_linesearch_max_it": (1, 1000),
    "snes_linesearch_order": (1, 3), "snes_qn_m": (1, 1000), "snes_lag_jacobian": (-2, _BIG),
    "snes_lag_preconditioner": (-2, _BIG), "ksp_max_it": (0, _BIG),
    "ksp_gmres_restart": (1, 1000), "pc_factor_levels": (0, 20),
    "pc_gamg_agg_nsmooths": (0, 10), "pc_gamg_square_graph": (0, 10),
    "pc_gamg_coarse_eq_limit": (1, _BIG), "pc_asm_overlap": (0, 10),
    "pc_bjacobi_blocks": (1, 4096), "mg_levels_ksp_max_it": (1, 1000),
}
"""Integer options a scene may set, with their ranges: beyond them PETSc allocates without
bound (``snes_qn_m = 999999999``: PETSc error 975) or fails the set-up."""
_FLAGS = ("snes_lag_jacobian_persists", "snes_lag_preconditioner_persists",
          "ksp_initial_guess_nonzero", "pc_gamg_reuse_interpolation")
_MUMPS = re.compile(r"mat_mumps_(icntl|cntl)_(\d{1,2})")
_MUMPS_ICNTL: dict[int, tuple[int, int]] = {
    4: (0, 4), 6: (0, 7), 7: (0, 7), 8: (-2, 77), 10: (-100, 100), 11: (0, 2), 12: (0, 3),
    13: (-1, 1), 14: (0, 1000), 23: (0, 10**6), 24: (0, 1), 28: (0, 2), 29: (0, 2),
    33: (0, 1), 35: (0, 3), 36: (0, 1), 38: (0, 1000),
}
"""The MUMPS integer controls a scene may set, with their ranges: the numerical ones (print
level, orderings, scaling, refinement, workspace, null pivots, BLR). Not the output streams
ICNTL(1..3) (Fortran units: a number writes ``fort.N`` in the working folder, 5 is standard
input), not out-of-core (22, 34: files), not what PETSc sets itself (5, 9, 18..21)."""
_MUMPS_CNTL = (1, 2, 3, 4, 5, 7)
"""The MUMPS real controls a scene may set (thresholds and tolerances)."""


def scene_option_problem(name: str, value: str) -> str | None:
    """Why a scene may not set the PETSc option ``name = value``, or ``None`` if it may.

    A scene file may come from someone else, so its ``[solver] options`` are an allow-list:
    tolerances, iteration limits, the built-in SNES/KSP/PC types and MUMPS/GAMG parameters.
    Monitors and viewers (they write files), Python types and option files (they run code) are
    not on it; the command line, the user's own, may pass any option.
    """
    key = name.lstrip("-")
    key = key[len(OPTIONS_PREFIX):] if key.startswith(OPTIONS_PREFIX) else key
    if key in _CHOICES:
        if value not in _CHOICES[key]:
            return f"= {value!r} is not known; choose one of {', '.join(_CHOICES[key])}"
        return None
    mumps = _MUMPS.fullmatch(key)
    if mumps:
        return _mumps_problem(mumps[1], int(mumps[2]), value)
    if key in _REALS:
        return None if _is_real(value) else f"must be a number, got {value!r}"
    if key in _INTEGERS:
        return _range_problem(value, *_INTEGERS[key])
    if key in _FLAGS:
        return None if value in ("", "true", "false", "1", "0") else \
            f"must be true or false, got {value!r}"
    return ("is not allowed in a scene file (monitors, viewers, Python types and option "
            "files can write files or run code; tolerances, limits and built-in types are "
            "allowed); pass it on the command line instead")


def _range_problem(value: str, lo: int, hi: int) -> str | None:
    if not _is_integer(value) or not lo <= int(value) <= hi:
        return f"must be an integer from {lo} to {hi}, got {value!r}"
    return None


def _mumps_problem(kind: str, index: int, value: str) -> str | None:
    """Why ``mat_mumps_<kind>_<index> = value`` may not be in a scene, or ``None``."""
    if kind == "cntl":
        if index not in _MUMPS_CNTL:
            return (f"is not allowed in a scene file; the MUMPS real controls a scene may set "
                    f"are cntl {', '.join(map(str, _MUMPS_CNTL))}")
        return None if _is_real(value) else f"must be a number, got {value!r}"
    if index not in _MUMPS_ICNTL:
        return ("is not allowed in a scene file (MUMPS's output streams are Fortran units that "
                "write files, out-of-core writes files, PETSc sets the rest); the MUMPS integer "
                f"controls a scene may set are icntl {', '.join(map(str, _MUMPS_ICNTL))}")
    return _range_problem(value, *_MUMPS_ICNTL[index])


def _is_real(value: str) -> bool:
    try:
        return math.isfinite(float(value))
    except ValueError:
        return False


def _is_integer(value: str) -> bool:
    return re.fullmatch(r"[+-]?\d{1,9}", value.strip()) is not None


def resolve_paths(values: dict[str, Any], base: Path, problems: list[str]) -> None:
    """Make the files absolute (a scene changed later is parsed again from its folder)."""
    tables: list[tuple[str, Any, tuple[str, ...]]] = [("mesh", values.get("mesh", {}),
                                                       MESH_SUFFIXES)]
    tables += [(f"obstacle[{i}]", ob, SURFACE_SUFFIXES)
               for i, ob in enumerate(values.get("obstacle", []))]
    tables += [(f"body[{i}]", body, MESH_SUFFIXES) for i, body in enumerate(values.get("body", []))]
    for where, table, suffixes in tables:
        if "file" not in table:
            continue
        path = Path(table["file"])
        path = path if path.is_absolute() else base / path
        if not path.is_file():
            problems.append(f"{where}.file: no such file {str(path)!r}")
        elif path.suffix.lower() not in suffixes:
            problems.append(f"{where}.file must be a {', '.join(suffixes)} file, got "
                            f"{str(path)!r}")
        table["file"] = str(path.absolute())
