"""The time loop: one step-size policy, one public step, one loop for every discretisation.

Per step ``n -> n+1`` of size ``h`` (:class:`Stepper`, no I/O):

1. the scheme's load factor ``s``; for an implicit scheme its inertia weight ``w`` and
   predictor ``y`` define ``g(x) = w/2 ||x - y||_M^2 + Pi_s(x)`` (prescribed values at
   ``t + h``), minimised from ``x = y`` (from ``u_n`` repaired by the model's terms where
   ``g(y)`` is not finite), then the
   velocity update; an explicit scheme advances ``(u, v)`` from the acceleration, and the
   constrained dofs move with their prescribed values (``v = (x - u_n)/h`` there);
2. time is counted in steps of ``dt`` as an exact fraction: the state after ``n`` steps is at
   ``t = n dt`` (not a sum of rounded steps), cutbacks included, and no sliver step is ever
   taken at the end;
3. a failed attempt (solver reason, non-finite values) leaves the state unchanged; the
   step-size policy (:class:`solver.stepsize.StepControl`) retries it with ``h/2``, at most
   ``max_cutbacks`` times in a row, grows it back without a sawtooth and lands on the output
   times; with ``[time] tolerance`` a successful step whose error estimate is too large is
   taken again shorter (:class:`solver.stepsize.ErrorControl`). An explicit step
   fails as ``blew-up``: non-finite values, or a total energy above
   ``E_0 + BLOWUP_FACTOR * E_ref`` with ``E_ref = K_0 + |Psi_0| + ||f||_1 * diameter``; it is
   not retried.

A model (the FEM of :mod:`solver.fem`, the spring network of :mod:`solver.mass_spring`)
satisfies :class:`Model`; :func:`run_steps` drives either through the same loop, with a
recorder (rows, fields, progress) and optional checkpoints.

Statuses: ``ok``, ``cutback-limit``, ``blew-up``, ``diverged:<reason>`` (cutbacks disabled).
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any, Protocol

from petsc4py import PETSc

import numpy as np

from solver.physics.integrators import (
    ExplicitScheme,
    ImplicitScheme,
    Scheme,
    State,
    Step,
    update_velocity,
)
from solver.stepsize import SMALLEST_STEP, StepControl, in_steps

__all__ = ["BLOWUP_FACTOR", "Model", "Outcome", "Recorder", "RunStats", "Solved", "Stepper",
           "run_steps"]

BLOWUP_FACTOR = 1e3
"""Energy growth (in units of ``E_ref``) at which an explicit run counts as blown up."""

@dataclass
class RunStats:
    """Counts of a run: per-step iterations and walls, cutbacks, failed work, solver reasons."""

    newton: list[int] = field(default_factory=list)
    krylov: list[int] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)
    cutbacks: int = 0
    failed_its: int = 0
    reasons: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    rejected: int = 0
    """Steps taken again shorter because their error estimate exceeded the tolerance."""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able copy (checkpoints)."""
        return {"newton": list(self.newton), "krylov": list(self.krylov),
                "wall": list(self.wall), "cutbacks": self.cutbacks,
                "failed_its": self.failed_its, "reasons": dict(self.reasons),
                "rejected": self.rejected}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunStats:
        """The inverse of :meth:`to_dict`."""
        return cls(list(data["newton"]), list(data["krylov"]), list(data["wall"]),
                   int(data["cutbacks"]), int(data["failed_its"]),
                   defaultdict(int, data["reasons"]), int(data.get("rejected", 0)))


class Solved(Protocol):
    """What a model's implicit solve returns.

    The solvers' :class:`solver.nonlinear.solve_result.SolveResult` is one.
    """

    newton_its: int
    ksp_its: int
    wall_s: float

    @property
    def converged(self) -> bool:
        """True if the step converged."""
        ...

    @property
    def interrupted(self) -> bool:
        """True if a stop request ended the solve."""
        ...

    @property
    def reason_name(self) -> str:
        """The solver's reason."""
        ...


class Model(Protocol):
    """A discretisation the time loop can drive (vectors are PETSc Vecs)."""

    constrained_dofs: np.ndarray
    """Local indices of the dofs with prescribed values."""

    def new_vector(self) -> PETSc.Vec:
        """A zero vector of the unknowns."""
        ...

    def begin_step(self, step: Step[PETSc.Vec]) -> None:
        """Set up ``g`` (or the acceleration) for the step that ends at ``step.t``."""
        ...

    def apply_dirichlet(self, x: PETSc.Vec) -> None:
        """Overwrite the constrained entries of ``x`` with the step's prescribed values."""
        ...

    def finite_energy(self, x: PETSc.Vec) -> bool:
        """False where ``g(x)`` is undefined (a term is infinite there)."""
        ...

    def safe_start(self, u: PETSc.Vec, x: PETSc.Vec) -> bool:
        """Pull the first guess ``x`` back towards ``u`` as far as the terms' paths need.

        ``False`` if no such guess is safe (a moving obstacle crosses the body within the
        step): the step must be shorter.
        """
        ...

    def repair(self, x: PETSc.Vec) -> None:
        """Move ``x`` to where every term of ``g`` is defined (e.g. out of obstacles)."""
        ...

    def solve(self, x: PETSc.Vec) -> Solved:
        """Minimise ``g`` from ``x`` (overwritten)."""
        ...

    def acceleration(self, u: PETSc.Vec, a: PETSc.Vec) -> None:
        """``a = M^{-1} (s f - dPsi(u))``, zero on constrained dofs (lumped mass)."""
        ...

    def all_finite(self, vecs: list[PETSc.Vec]) -> bool:
        """True if every entry of every vector is finite (on every rank)."""
        ...

    def energies(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """Kinetic, elastic, potential and total energy, momentum and centre of mass."""
        ...

    def reference_energy(self, first: dict[str, float]) -> float:
        """``E_ref = K_0 + |Psi_0| + ||f||_1 * diameter`` from the first row's energies."""
        ...


@dataclass
class Outcome:
    """One attempt of a step: ``failure`` is ``None`` or the failure word."""

    failure: str | None
    newton_its: int = 0
    ksp_its: int = 0
    energies: dict[str, float] | None = None
    """Of the trial state, when the attempt computed them (explicit steps)."""
    error: float | None = None
    """The scheme's local error estimate ``|err|_inf`` (m; ``None``: it has none)."""
    size: float = 0.0
    """``|u_{n+1}|_inf`` (m)."""


class Stepper:
    """The public step: :meth:`attempt` tries ``t -> t + h``, :meth:`accept` commits it.

    Args:
        model: the discretisation.
        scheme: an implicit or explicit integrator.
        t_end: the final time (for load factors).
        state: the state to advance (default: at rest).
        t, n: its time and step number.
        timer: ``timer("solve", seconds)`` of the solves (explicit: the update).
    """

    def __init__(self, model: Model, scheme: Scheme, t_end: float, state: State | None = None,
                 t: float = 0.0, n: int = 0,
                 timer: Callable[[str, float], None] = lambda phase, s: None):
        self.model, self.scheme, self.t_end, self.timer = model, scheme, t_end, timer
        new = model.new_vector
        self.state = state if state is not None else State(new(), new(), new(), new())
        self.t, self.n = t, n
        self.x, self.v_new = model.new_vector(), model.new_vector()
        self._y, self._work, self._base = (model.new_vector() for _ in range(3))
        self.implicit = isinstance(scheme, ImplicitScheme)
        self.reasons: dict[str, int] = defaultdict(int)
        self._blowup: float | None = None

    def watch_energy(self, first: dict[str, float]) -> None:
        """Set the blow-up bound of explicit steps from the first row's energies."""
        self._blowup = first["total_energy"] + BLOWUP_FACTOR * self.model.reference_energy(first)

    def attempt(self, h: float, t_new: float | None = None, estimate: bool = False) -> Outcome:
        """Try the step ``t -> t + h`` into ``(x, v_new)``; the state is left unchanged.

        ``t_new`` is the time reached (default ``t + h``; the loop passes ``n dt`` exactly);
        ``estimate``: an implicit step's outcome carries its local error estimate and
        ``|u_{n+1}|_inf`` (a tolerance needs them; else they are not computed).
        """
        t_new = self.t + h if t_new is None else t_new
        s = self.scheme.load_factor(t_new, self.t_end)
        if self.implicit:
            return self._implicit(h, t_new, s, estimate)
        return self._explicit(h, t_new, s)

    def _implicit(self, h: float, t_new: float, s: float, estimate: bool) -> Outcome:
        scheme, state, model, x = self.scheme, self.state, self.model, self.x
        assert isinstance(scheme, ImplicitScheme)
        scheme.predictor(state, h, self._y)
        rate = scheme.velocity_map(state, h, self._base)
        model.begin_step(Step(t_new, h, s, scheme.inertia_weight(state, h), state.u, self._y,
                              (rate, self._base), state.v))
        self._y.copy(x)
        model.apply_dirichlet(x)
        if not model.safe_start(state.u, x):
            return Outcome("diverged:OBSTACLE_PATH")  # a moving obstacle's path: cut back
        if not model.finite_energy(x):
            # the predictor is where a term is undefined (ln J of inverted elements, points
            # inside obstacles): start from u_n, repaired by the terms (moved-in obstacles)
            state.u.copy(x)
            model.repair(x)
            model.apply_dirichlet(x)
        result = model.solve(x)
        self.timer("solve", result.wall_s)
        self.reasons[result.reason_name] += 1
        its, kits = result.newton_its, result.ksp_its
        if result.interrupted:
            return Outcome("interrupted", its, kits)
        if not result.converged:
            return Outcome(f"diverged:{result.reason_name}", its, kits)
        if not model.all_finite([x]):
            return Outcome("diverged:NON_FINITE", its, kits)
        update_velocity(scheme, state, h, x, self.v_new)
        if not estimate:
            return Outcome(None, its, kits)
        return Outcome(None, its, kits, error=self._local_error(h),
                       size=float(x.norm(PETSc.NormType.NORM_INFINITY)))

    def _local_error(self, h: float) -> float | None:
        """``|err|_inf`` of the scheme's estimate, the prescribed dofs left out."""
        assert isinstance(self.scheme, ImplicitScheme)
        if not self.scheme.local_error(self.state, h, self.x, self.v_new, self._work):
            return None
        self._work.array[self.model.constrained_dofs] = 0.0
        return float(self._work.norm(PETSc.NormType.NORM_INFINITY))

    def _explicit(self, h: float, t_new: float, s: float) -> Outcome:
        scheme, state, model, x, v_new = self.scheme, self.state, self.model, self.x, self.v_new
        assert isinstance(scheme, ExplicitScheme)
        t0 = time.perf_counter()
        model.begin_step(Step(t_new, h, s, u_start=state.u, v_start=state.v))
        scheme.step(state, h, model.acceleration, self._work, x, v_new)
        model.apply_dirichlet(x)
        # constrained dofs move with the prescribed motion: v = (x - u) / h there
        va, xa, ua = v_new.array, x.getArray(readonly=True), state.u.getArray(readonly=True)
        c = model.constrained_dofs
        va[c] = (xa[c] - ua[c]) / h
        self.timer("solve", time.perf_counter() - t0)
        if not model.all_finite([x, v_new]):
            return Outcome("blew-up")
        e = model.energies(x, v_new)
        bound = np.inf if self._blowup is None else self._blowup
        if not np.isfinite(e["total_energy"]) or e["total_energy"] > bound:
            return Outcome("blew-up")
        return Outcome(None, energies=e)

    def accept(self, h: float, t_new: float | None = None) -> None:
        """Make the last successful attempt (of size ``h``, reaching ``t_new``) the state."""
        self.state.advance(self.x, self.v_new, h)
        self.t, self.n = (self.t + h if t_new is None else t_new), self.n + 1


class Recorder(Protocol):
    """Where the rows and fields of accepted steps go (:class:`solver.io.recorder.Recorder`)."""

    def record(self, row: dict[str, float], u: PETSc.Vec, v: PETSc.Vec,
               energies: dict[str, float] | None = None) -> None:
        """Record the state ``(u, v)`` with the step's counters in ``row``.

        ``row["output"]``: an output time, whose fields are written.
        """
        ...


Log = Callable[[str], None]


@dataclass
class _Try:
    """One step being tried: its size in steps of ``dt`` (exact) and what it gave."""

    units: Fraction
    outcome: Outcome
    tries: int = 0
    status: str | None = None


def _too_large(control: StepControl, units: Fraction, outcome: Outcome) -> Fraction | None:
    """The shorter size a successful attempt must be taken again with, if its error asks."""
    if control.error is None:
        return None
    return control.error.retry(units, control.error_ratio(outcome.error, outcome.size))


def _step_with_cutbacks(stepper: Stepper, control: StepControl, stats: RunStats, log: Log,
                        done: Fraction, end: Fraction) -> _Try:
    """Attempt the next step, halving it after failures; ``status`` is set if it gave up.

    Time is counted in steps of ``dt`` as an exact fraction, so the step ending at ``n`` steps
    reaches ``t = n dt`` whatever cutbacks came before, and a run never takes a sliver step.
    """
    dt = control.dt
    units = control.first_try(done, end)
    tries = 0
    while True:
        h = float(units) * dt
        outcome = stepper.attempt(h, float(done + units) * dt, control.error is not None)
        if outcome.failure is None:
            shorter = _too_large(control, units, outcome)
            if shorter is None:
                return _Try(units, outcome, tries)
            stats.rejected += 1
            log(f"step {stepper.n + 1:5d}  error above tolerance: retrying with dt = "
                f"{float(shorter) * dt:.4g}")
            units = shorter
            continue
        stats.failed_its += outcome.newton_its
        if not stepper.implicit or outcome.failure == "interrupted":
            return _Try(units, outcome, tries, outcome.failure)
        if not control.may_retry(tries) or units / 2 < SMALLEST_STEP:
            return _Try(units, outcome, tries, control.exhausted(outcome.failure))
        tries += 1
        stats.cutbacks += 1
        control.rejected(h)
        log(f"step {stepper.n + 1:5d}  {outcome.failure}: retrying with dt = {h / 2:.4g}")
        units /= 2


def run_steps(stepper: Stepper, control: StepControl, stats: RunStats, recorder: Recorder,
              log: Log = lambda line: None,
              after_step: Callable[[], None] = lambda: None,
              stop: Callable[[], str | None] = lambda: None) -> str:
    """Advance ``stepper`` to its final time; return the status.

    Each accepted step updates ``control`` and ``stats``, is recorded, logged, and followed by
    ``after_step()`` (checkpoints); then ``stop()`` may end the run with the status it returns
    (an interruption).
    """
    dt = control.dt
    done, end = in_steps(stepper.t, dt), in_steps(stepper.t_end, dt)
    stats.reasons = stepper.reasons = defaultdict(int, stats.reasons)
    while done < end:
        t_step = time.perf_counter()
        step = _step_with_cutbacks(stepper, control, stats, log, done, end)
        if step.status is not None:
            return step.status
        outcome, tries, h = step.outcome, step.tries, float(step.units) * dt
        done += step.units
        stepper.accept(h, float(done) * dt)
        control.accepted(h, tries, outcome.error, outcome.size)
        stats.newton.append(outcome.newton_its)
        stats.krylov.append(outcome.ksp_its)
        wall = time.perf_counter() - t_step
        stats.wall.append(wall)
        row = {"step": stepper.n, "t": stepper.t, "dt": h, "newton_its": outcome.newton_its,
               "ksp_its": outcome.ksp_its, "wall_s": wall, "cutbacks": tries,
               "output": control.is_output(done, end)}
        recorder.record(row, stepper.state.u, stepper.state.v, outcome.energies)
        after_step()
        status = stop()
        if status is not None:
            return status
    return "ok"
