"""PETSc SNES set-up for the step minimisation, and the check of every solve.

The SNES is Newton (``newtonls``) with the backtracking line search ``bt`` whose merit
function is the incremental potential ``g`` itself (``SNESSetObjective``), so each accepted
step satisfies the Armijo condition ``g(x + a dx) <= g(x) + c a dg.dx``. Options are read with
an options prefix (:data:`DEFAULT_PREFIX`), so command-line options such as
``-elasto_snes_rtol 1e-10`` or ``-elasto_ksp_type cg`` reach it; options of a preset are only
defaults under them.

Round-off floor: ``g`` is a sum of many terms and, for stiff materials, ``psi`` itself is a
difference of terms of size ``mu``; once the Newton decrement ``delta = |dg . dx|`` is near the
round-off of ``g`` no trial point can show an Armijo decrease: ``bt`` then backtracks to
``DIVERGED_LINE_SEARCH`` (PETSc 3.18) or keeps accepting tiny steps until ``DIVERGED_MAX_IT``
(PETSc 3.22), although the iterate has (nearly) converged. A line-search pre-check computes
``delta`` and ``g`` for every Newton direction (``scale`` is the sum of the magnitudes of the
energy terms) and

* stops the solve as converged (reason :data:`CONVERGED_ROUNDOFF`) when
  ``delta <= ROUNDOFF_DECREMENT * scale``;
* switches the acceptance test from the energy to the residual norm, as PolyFEM does near
  convergence, when ``delta <= GRADIENT_SWITCH * scale`` and the last line search stalled (it
  gained less than ``STALL`` of the decrement it was offered), and likewise when ``bt`` fails at
  such a decrement: full Newton steps are then taken while they
  decrease ``||F||``, until ``||F|| <= max(atol, rtol ||F_0||)`` or until ``||F||`` stops
  decreasing (its own round-off floor) with a Newton correction below ``POLISH_STEP ||x||``;
  both count as :data:`CONVERGED_ROUNDOFF`.

Any other line-search failure is a failed step.

Descent: where ``g`` is not convex (large deformation) the Newton direction can point uphill
(``dg . dx > 0``); the pre-check then reverses it, so ``bt`` always searches downhill.

Inversion safeguard: for materials undefined at ``J <= 0`` the same pre-check halves the
Newton direction until ``g`` is finite at the full trial step, so ``bt`` never sees ``ln J`` of an
inverted element (the initial guess itself is made finite by the time loop).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from petsc4py import PETSc

DEFAULT_PREFIX = "elasto_"
"""The options prefix of the step solver."""

CONVERGED_ROUNDOFF = 100
"""Reason code reported for a solve accepted at the round-off floor of ``g``."""

ROUNDOFF_DECREMENT = 1e-13
"""Relative Newton decrement at which an iterate is converged to the round-off of ``g``."""

GRADIENT_SWITCH = 1e-6
"""Relative decrement under which a stalled energy line search switches to the residual."""

STALL = 1e-3
"""A line search that gains less than this fraction of the offered decrement has stalled."""

POLISH_MAX_IT = 8
"""Residual-decreasing Newton steps allowed after the switch."""

POLISH_STEP = 1e-8
"""Relative Newton correction under which a residual at its floor counts as converged."""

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

PRESETS: dict[str, dict[str, str]] = {
    "newton-lu": {
        **_NEWTON,
        "ksp_type": "preonly",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "mumps",
    },
    "newton-cg-gamg": {
        **_NEWTON,
        **_TRUNCATED,
        "ksp_type": "cg",
        "ksp_rtol": "1e-6",
        "ksp_max_it": "1000",
        "pc_type": "gamg",
        "pc_gamg_threshold": "0.01",
        "mg_levels_ksp_type": "chebyshev",
        "mg_levels_pc_type": "jacobi",
    },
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
    "lbfgs": {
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
  when the energy line search stalls at the round-off floor of ``g``.
* ``ncg``: nonlinear conjugate gradients (Polak-Ribiere), unpreconditioned, with PETSc's ``cp``
  line search (a secant search for ``dg/da = -F(x - a y) . y = 0`` along the direction): no
  Jacobian, no linear solves, no residual switch.

The iterative Newton presets are truncated Newton methods: a Krylov solve stopped by its
iteration limit or by negative curvature (CG on an indefinite Hessian) still gives a descent
direction for the line search (``snes_max_linear_solve_fail``); only a zero direction fails
the step (``DIVERGED_LINEAR_SOLVE``).
"""


AUTO = "auto"
"""The default preset name: :func:`auto_preset` picks a preset by the size of the problem."""

AUTO_LU_MAX_DOFS = 20_000
"""Largest problem (global dofs) for which ``auto`` picks MUMPS LU over CG + GAMG.

Measured by ``demos/study_scaling.py`` on the cantilever (see the README's Performance
section): below this size LU's factorisation per Newton iteration is cheaper than GAMG's set-up
plus its CG iterations; above it LU's superlinear time and memory lose.
"""


def auto_preset(dofs: int) -> str:
    """Return the preset ``auto`` stands for: ``newton-lu`` up to ``AUTO_LU_MAX_DOFS`` dofs.

    Above :data:`AUTO_LU_MAX_DOFS` global dofs it is ``newton-cg-gamg``.
    """
    return "newton-lu" if dofs <= AUTO_LU_MAX_DOFS else "newton-cg-gamg"


def reason_name(reason: int) -> str:
    """Return PETSc's name of a SNES converged reason, e.g. ``DIVERGED_LINE_SEARCH``."""
    if reason == CONVERGED_ROUNDOFF:
        return "CONVERGED_ROUNDOFF"
    for name in dir(PETSc.SNES.ConvergedReason):
        if not name.startswith("_") and getattr(PETSc.SNES.ConvergedReason, name) == reason:
            return str(name)
    return str(reason)


@dataclass
class SolveResult:
    """The outcome of one step solve."""

    reason: int
    newton_its: int
    ksp_its: int
    wall_s: float

    @property
    def converged(self) -> bool:
        """True for a positive reason (including :data:`CONVERGED_ROUNDOFF`)."""
        return self.reason > 0

    @property
    def reason_name(self) -> str:
        """PETSc's name of the reason."""
        return reason_name(self.reason)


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


class NonlinearSolver:
    """A SNES for the minimisation of ``g`` given by ``problem`` (objective/residual/jacobian).

    Args:
        problem: an object with ``objective(snes, x)``, ``residual(snes, x, b)``,
            ``jacobian(snes, x, J, P)``, ``terms(x)``, a matrix ``J`` and ``nearnullspace``.
        preset: a key of :data:`PRESETS`, or :data:`AUTO` (chosen by the number of dofs).
        options: PETSc options (name without prefix -> value) that override the preset.
        prefix: the options prefix.
        merit: ``"energy"`` (``g`` is the SNES objective, the default) or ``"residual"``
            (no objective: ``bt`` then backtracks on ``||F||^2``; kept for comparisons).
        safeguard: shorten Newton directions until ``g`` is finite at the trial point.
        timer: called as ``timer(phase, seconds)`` for the evaluations of ``g`` (phase
            ``objective``, line-search pre-check included), its gradient (``residual``) and
            Hessian (``jacobian``).
    """

    def __init__(
        self,
        problem: Any,
        preset: str = AUTO,
        options: dict[str, str] | None = None,
        prefix: str = DEFAULT_PREFIX,
        merit: str = "energy",
        safeguard: bool = False,
        timer: Callable[[str, float], None] | None = None,
    ):
        if preset not in PRESETS and preset != AUTO:
            known = ", ".join([AUTO, *PRESETS])
            raise ValueError(f"unknown solver preset {preset!r}; known presets: {known}")
        if merit not in ("energy", "residual"):
            raise ValueError(f"merit must be 'energy' or 'residual', got {merit!r}")
        self.problem = problem
        if preset == AUTO:
            imap = problem.V.dofmap.index_map
            preset = auto_preset(imap.size_global * problem.V.dofmap.index_map_bs)
        self.preset = preset
        self.prefix = prefix
        self.merit = merit
        self.safeguard = safeguard
        self._stop: str | None = None
        self._relative_decrement = math.inf
        self._g_previous = math.inf
        self._decrement_previous = math.inf
        self.shortened = 0
        self.reversed = 0
        self.evaluations = {"objective": 0, "gradient": 0, "hessian": 0}
        self._timer = timer or (lambda phase, s: None)
        comm = problem.J.getComm()
        self.snes = PETSc.SNES().create(comm)
        self.snes.setOptionsPrefix(prefix)
        # ghosted vectors: dolfinx assembles into ghost entries too
        self.b = problem.new_vector()
        self.x = problem.new_vector()
        self._cache_key: tuple[int, int, int] | None = None
        self._cache_terms: dict[str, float] = {}
        self._solves = 0
        self._trial = self.x.duplicate()
        self._du = self.x.duplicate()
        self.linear_solve_s = 0.0
        self.pc_setup_s = 0.0
        if merit == "energy":
            self.snes.setObjective(self._timed("objective", self._objective))
            self.snes.setLineSearchPreCheck(self._timed("objective", self._precheck))
        self._residual = self._timed("residual", self._counted("gradient", problem.residual))
        self._jacobian = self._timed("jacobian", self._counted("hessian", problem.jacobian))
        self.snes.setFunction(self._residual, self.b)
        self._f0 = 0.0
        self.snes.setConvergenceTest(self._converged)
        self.snes.setJacobian(self._jacobian, problem.J)
        problem.J.setNearNullSpace(problem.nearnullspace)
        self.options = self._set_options(PRESETS[preset], options or {})
        # the residual switch finishes with Newton steps: for the methods that assemble the
        # Jacobian anyway (Newton, quasi-Newton); nonlinear CG is measured as it is
        self._can_polish = self.snes.getType() in ("newtonls", "qn")

    def _counted(self, kind: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any) -> Any:
            self.evaluations[kind] += 1
            return fn(*args)

        return wrapper

    def _timed(self, phase: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def wrapper(*args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                self._timer(phase, time.perf_counter() - t0)

        return wrapper

    def _set_options(self, preset: dict[str, str], user: dict[str, str]) -> dict[str, str]:
        """Apply preset and user options under the prefix, read them, then clear them.

        Options already in PETSc's database under the prefix (e.g. given to the process
        directly) win over both.
        """
        opts = PETSc.Options()
        merged = {**preset, **{_unprefixed(k, self.prefix): v for k, v in user.items()}}
        added = []
        for key, value in merged.items():
            full = self.prefix + key
            if not opts.hasName(full):
                opts.setValue(full, value)
                added.append(full)
        self.snes.setFromOptions()
        self.snes.getKSP().setFromOptions()
        effective = {k: opts.getString(self.prefix + k, "") for k in merged}
        for full in added:
            opts.delValue(full)
        return effective

    def _terms(self, x: PETSc.Vec) -> dict[str, float]:
        """Return the terms of ``g(x)``, remembered for the current iterate.

        The pre-check and ``bt``'s first objective call of a line search both need ``g`` at the
        same, unchanged ``x`` (same vector, same PETSc state, same solve).
        """
        key = (x.handle, x.stateGet(), self._solves)
        if key != self._cache_key:
            self.evaluations["objective"] += 1
            self._cache_terms = self.problem.terms(x)
            self._cache_key = key
        return self._cache_terms

    def _objective(self, snes: Any, x: PETSc.Vec) -> float:
        """SNES objective: ``g(x)``."""
        return float(sum(self._terms(x).values()))

    def _precheck(self, x: PETSc.Vec, y: PETSc.Vec) -> None:
        """Line-search pre-check on the direction ``y`` (trial points are ``x - a y``)."""
        terms = self._terms(x)
        g, scale = sum(terms.values()), sum(abs(v) for v in terms.values())
        slope = self.b.dot(y)  # SNES keeps F(x) in self.b; trial points are x - a y
        if slope < 0.0:
            # negative curvature made the Newton direction an ascent direction: reverse it
            y.scale(-1.0)
            slope = -slope
            self.reversed += 1
        decrement = slope
        self._relative_decrement = decrement / scale if scale > 0.0 else 0.0
        stalled = self._g_previous - g < STALL * self._decrement_previous
        self._g_previous, self._decrement_previous = g, decrement
        if decrement <= ROUNDOFF_DECREMENT * scale:
            # a truncated Krylov solve that stopped at once (negative curvature along the
            # first direction) gives a zero direction at a point that is not converged
            failed = self.snes.getKSP().getConvergedReason() < 0
            self._stop = "linear" if failed else "roundoff"
        elif self._can_polish and stalled and decrement <= GRADIENT_SWITCH * scale:
            self._stop = "switch"
        if self._stop is not None:
            y.set(0.0)  # stay at x; the convergence test ends the solve, solve() reads _stop
            return
        if self.safeguard:
            trial = self._trial
            for _ in range(60):
                trial.waxpy(-1.0, y, x)
                self.evaluations["objective"] += 1
                if math.isfinite(self.problem.objective(self.snes, trial)):
                    break
                y.scale(0.5)
                self.shortened += 1

    def _converged(self, snes: Any, its: int, norms: tuple[float, float, float]) -> int:
        """SNES convergence test: PETSc's default tests, and the pre-check's stop.

        ``||F|| < atol``, ``||F|| <= rtol ||F_0||`` or ``||dx|| < stol ||x||`` (after the first
        iteration) converge; a non-finite ``||F||`` or ``max_it`` iterations diverge; a stop
        requested by the pre-check ends the solve at once (its reason is set by :meth:`solve`).
        """
        xnorm, ynorm, fnorm = norms
        reasons = PETSc.SNES.ConvergedReason
        rtol, atol, stol, max_it = snes.getTolerances()
        if its == 0:
            self._f0 = fnorm
        if self._stop is not None:
            return int(reasons.CONVERGED_ITS)
        if not math.isfinite(fnorm):
            return int(reasons.DIVERGED_FNORM_NAN)
        if fnorm < atol:
            return int(reasons.CONVERGED_FNORM_ABS)
        if its > 0 and fnorm <= rtol * self._f0:
            return int(reasons.CONVERGED_FNORM_RELATIVE)
        if its > 0 and ynorm < stol * xnorm:
            return int(reasons.CONVERGED_SNORM_RELATIVE)
        if its >= max_it:
            return int(reasons.DIVERGED_MAX_IT)
        return int(reasons.CONVERGED_ITERATING)

    def _polish(self) -> tuple[bool, int]:
        """Newton steps accepted on residual decrease; True when the tolerance is met."""
        rtol, atol, _, _ = self.snes.getTolerances()
        target = max(atol, rtol * self._f0)
        F, du, trial = self.b, self._du, self._trial
        J, ksp = self.problem.J, self.snes.getKSP()
        ksp.setOperators(J)  # SNES qn without Jacobian scaling never sets them
        residual, jacobian = self._residual, self._jacobian
        residual(None, self.x, F)
        fnorm = F.norm()
        for k in range(POLISH_MAX_IT):
            if fnorm <= target:
                return True, k
            jacobian(None, self.x, J, J)
            ksp.solve(F, du)
            trial.waxpy(-1.0, du, self.x)
            residual(None, trial, F)
            new = F.norm()
            if not new < fnorm:
                # the residual is at its own round-off floor: converged if the Newton
                # correction no longer changes the displacement
                return du.norm() <= POLISH_STEP * max(self.x.norm(), 1e-300), k + 1
            trial.copy(self.x)
            fnorm = new
        return fnorm <= target, POLISH_MAX_IT

    def solve(self, x: PETSc.Vec) -> SolveResult:
        """Minimise ``g`` from the initial guess ``x`` (overwritten with the solution).

        The converged reason is read after the solve; a line-search stop at the round-off
        floor is reported as :data:`CONVERGED_ROUNDOFF`.
        """
        t0 = time.perf_counter()
        x.copy(self.x)
        self._stop = None
        self._solves += 1
        self._relative_decrement = math.inf
        self._g_previous = self._decrement_previous = math.inf
        before = _LinearLog.now()
        self.snes.solve(None, self.x)
        reason = int(self.snes.getConvergedReason())
        its = int(self.snes.getIterationNumber())
        ksp_its = int(self.snes.getLinearSolveIterations())
        if ksp_its == 0 and self.snes.getType() == "qn":
            # SNES qn applies its KSP (the initial Hessian) without counting it
            ksp_its = _LinearLog.now().solves - before.solves
        stuck = reason == PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH
        if self._stop == "roundoff":
            reason = CONVERGED_ROUNDOFF
        elif self._stop == "linear":
            reason = int(PETSc.SNES.ConvergedReason.DIVERGED_LINEAR_SOLVE)
        elif self._stop == "switch" or (
            stuck and self._can_polish and self.merit == "energy"
            and self._relative_decrement <= GRADIENT_SWITCH
        ):
            done, extra = self._polish()
            its, ksp_its = its + extra, ksp_its + extra
            reason = CONVERGED_ROUNDOFF if done else int(
                PETSc.SNES.ConvergedReason.DIVERGED_LINE_SEARCH)
        after = _LinearLog.now()
        self.linear_solve_s += after.seconds - before.seconds
        self.pc_setup_s += after.pc_setup - before.pc_setup
        self.x.copy(x)
        return SolveResult(
            reason=reason,
            newton_its=its,
            ksp_its=ksp_its,
            wall_s=time.perf_counter() - t0,
        )


_LOG_STARTED = False


@dataclass(frozen=True)
class _LinearLog:
    """This rank's linear-solver totals so far, from PETSc's event log (started on first use).

    ``seconds`` is ``KSPSolve`` plus ``PCSetUp``: PETSc logs the preconditioner set-up
    (factorisation, AMG hierarchy) before and outside ``KSPSolve``; nested set-ups (AMG levels)
    count once. ``solves`` counts ``KSPSolve`` calls.
    """

    solves: int
    seconds: float
    pc_setup: float

    @staticmethod
    def now() -> _LinearLog:
        global _LOG_STARTED
        if not _LOG_STARTED:
            PETSc.Log.begin()
            _LOG_STARTED = True
        ksp = PETSc.Log.Event("KSPSolve").getPerfInfo()
        pc = float(PETSc.Log.Event("PCSetUp").getPerfInfo()["time"])
        return _LinearLog(int(ksp["count"]), float(ksp["time"]) + pc, pc)


def _unprefixed(key: str, prefix: str) -> str:
    key = key.lstrip("-")
    return key[len(prefix):] if key.startswith(prefix) else key
