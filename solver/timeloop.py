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
3. a failed attempt (solver reason, non-finite values) leaves the state unchanged.
   :class:`StepControl` retries it with ``h/2``, at most ``max_cutbacks`` times in a row; after
   a success ``h`` doubles per good step, never beyond ``dt`` and never back to a size that
   failed within the last :data:`HOLD_STEPS` steps (twice as many each time it fails again),
   and every step is shortened to land on the next output time (``every`` steps of ``dt``),
   so the output times are the scene's whatever happened between them. An explicit step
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
    update_velocity,
)

__all__ = ["BLOWUP_FACTOR", "HOLD_STEPS", "SMALLEST_STEP", "Model", "Outcome", "Recorder",
           "RunStats", "Solved", "StepControl", "Stepper", "in_steps", "run_steps"]

BLOWUP_FACTOR = 1e3
"""Energy growth (in units of ``E_ref``) at which an explicit run counts as blown up."""

HOLD_STEPS = 4
"""Good steps after a failure at ``h`` before ``h`` is tried again (doubled per repeat)."""

LONGEST_HOLD = 16
"""The most good steps a size that keeps failing is held off for."""


class StepControl:
    """The step-size policy: cutbacks, regrowth without a sawtooth, landing on output times.

    Sizes are in steps of ``dt`` (exact fractions, see :func:`in_steps`). A failure at ``h``
    is retried at ``h/2``; after the step that worked, ``h`` is twice the step taken before it
    (at most ``dt``) but stays
    below the size that failed for ``hold`` good steps (:data:`HOLD_STEPS`, doubled up to
    :data:`LONGEST_HOLD` each time that size fails again, reset once it succeeds).

    Args:
        dt: the largest step (the scene's ``dt``).
        max_cutbacks: halvings allowed in a row for one step.
        every: output every ``every`` steps of ``dt``: no step crosses an output time.
    """

    def __init__(self, dt: float, max_cutbacks: int, every: int = 1):
        self.dt, self.max_cutbacks, self.every = dt, max_cutbacks, every
        self.h = dt
        self.failed = float("inf")  # the size that failed last (inf: none since it worked)
        self.hold, self.penalty = 0, HOLD_STEPS

    def to_dict(self) -> dict[str, float]:
        """The policy's state (checkpoints)."""
        return {"h": self.h, "failed": self.failed, "hold": self.hold, "penalty": self.penalty}

    def restore(self, data: dict[str, float]) -> None:
        """The inverse of :meth:`to_dict` (a checkpoint without the keys: the defaults)."""
        self.h = float(data.get("h", self.dt))
        self.failed = float(data.get("failed", float("inf")))
        self.hold, self.penalty = int(data.get("hold", 0)), int(data.get("penalty", HOLD_STEPS))

    def first_try(self, done: Fraction, end: Fraction) -> Fraction:
        """The size of the next step from ``done`` (steps of ``dt``).

        ``h``, never past the next output time or ``end``.
        """
        next_output = (done // self.every + 1) * self.every
        return min(in_steps(self.h, self.dt), end - done, next_output - done)

    def is_output(self, done: Fraction, end: Fraction) -> bool:
        """Whether the state after ``done`` steps of ``dt`` is written (every ``every``, end)."""
        return done % self.every == 0 or done >= end

    def is_output_time(self, t: float, t_end: float) -> bool:
        """:meth:`is_output` of the time ``t`` of a run ending at ``t_end``."""
        return self.is_output(in_steps(t, self.dt), in_steps(t_end, self.dt))

    def may_retry(self, tries: int) -> bool:
        """True while a failed step may be halved once more."""
        return tries < self.max_cutbacks

    def exhausted(self, failure: str) -> str:
        """The status of a run whose step failed ``max_cutbacks`` times in a row."""
        return failure if self.max_cutbacks == 0 else "cutback-limit"

    def rejected(self, h: float) -> None:
        """A step of size ``h`` failed (and is retried smaller)."""
        if h >= self.failed:
            self.penalty = min(2 * self.penalty, LONGEST_HOLD)
        self.failed = h

    def accepted(self, h: float, tries: int) -> None:
        """A step of size ``h`` succeeded after ``tries`` cutbacks: the next size."""
        if tries:
            self.h, self.hold = h, self.penalty
            return
        if h >= self.failed:
            self.failed, self.penalty = float("inf"), HOLD_STEPS
        self.hold = max(self.hold - 1, 0)
        grown = min(2.0 * h, self.dt)  # twice the step taken (shortened to land, or not)
        if self.hold == 0 or grown < self.failed:
            self.h = grown


@dataclass
class RunStats:
    """Counts of a run: per-step iterations and walls, cutbacks, failed work, solver reasons."""

    newton: list[int] = field(default_factory=list)
    krylov: list[int] = field(default_factory=list)
    wall: list[float] = field(default_factory=list)
    cutbacks: int = 0
    failed_its: int = 0
    reasons: dict[str, int] = field(default_factory=lambda: defaultdict(int))

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able copy (checkpoints)."""
        return {"newton": list(self.newton), "krylov": list(self.krylov),
                "wall": list(self.wall), "cutbacks": self.cutbacks,
                "failed_its": self.failed_its, "reasons": dict(self.reasons)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunStats:
        """The inverse of :meth:`to_dict`."""
        return cls(list(data["newton"]), list(data["krylov"]), list(data["wall"]),
                   int(data["cutbacks"]), int(data["failed_its"]),
                   defaultdict(int, data["reasons"]))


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

    def begin_step(self, t: float, h: float, load_factor: float, state: State,
                   weight: float = 0.0, predictor: PETSc.Vec | None = None,
                   velocity: tuple[float, PETSc.Vec] | None = None) -> None:
        """Set up ``g`` (or the acceleration) for the step of size ``h`` that ends at ``t``.

        ``velocity = (c, base)``: the scheme's ``v_{n+1} = c/h (u_{n+1} - base)``.
        """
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
        self.state = state if state is not None else State(
            *(model.new_vector() for _ in range(4)))
        self.t, self.n = t, n
        self.x, self.v_new = model.new_vector(), model.new_vector()
        self._y, self._work, self._base = (model.new_vector() for _ in range(3))
        self.implicit = isinstance(scheme, ImplicitScheme)
        self.reasons: dict[str, int] = defaultdict(int)
        self._blowup: float | None = None

    def watch_energy(self, first: dict[str, float]) -> None:
        """Set the blow-up bound of explicit steps from the first row's energies."""
        self._blowup = first["total_energy"] + BLOWUP_FACTOR * self.model.reference_energy(first)

    def attempt(self, h: float, t_new: float | None = None) -> Outcome:
        """Try the step ``t -> t + h`` into ``(x, v_new)``; the state is left unchanged.

        ``t_new`` is the time reached (default ``t + h``; the loop passes ``n dt`` exactly).
        """
        t_new = self.t + h if t_new is None else t_new
        s = self.scheme.load_factor(t_new, self.t_end)
        if self.implicit:
            return self._implicit(h, t_new, s)
        return self._explicit(h, t_new, s)

    def _implicit(self, h: float, t_new: float, s: float) -> Outcome:
        scheme, state, model, x = self.scheme, self.state, self.model, self.x
        assert isinstance(scheme, ImplicitScheme)
        scheme.predictor(state, h, self._y)
        rate = scheme.velocity_map(state, h, self._base)
        model.begin_step(t_new, h, s, state, scheme.inertia_weight(state, h), self._y,
                         (rate, self._base))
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
        return Outcome(None, its, kits)

    def _explicit(self, h: float, t_new: float, s: float) -> Outcome:
        scheme, state, model, x, v_new = self.scheme, self.state, self.model, self.x, self.v_new
        assert isinstance(scheme, ExplicitScheme)
        t0 = time.perf_counter()
        model.begin_step(t_new, h, s, state)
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


SMALLEST_STEP = Fraction(1, 2**40)
"""The smallest step, in steps of ``dt``: time is counted in multiples of it (:func:`in_steps`);
a step that would have to be halved below it ends the run with ``cutback-limit``."""


def in_steps(t: float, dt: float) -> Fraction:
    """The time ``t`` in steps of ``dt``, as a multiple of ``2^-40``.

    Steps are never halved below :data:`SMALLEST_STEP`; rounding to the nearest multiple undoes
    the rounding of ``t`` itself.
    """
    return Fraction(round(Fraction(t) / Fraction(dt) * 2**40), 2**40)


@dataclass
class _Try:
    """One step being tried: its size in steps of ``dt`` (exact) and what it gave."""

    units: Fraction
    outcome: Outcome
    tries: int = 0
    status: str | None = None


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
        outcome = stepper.attempt(h, float(done + units) * dt)
        if outcome.failure is None:
            return _Try(units, outcome, tries)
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
        control.accepted(h, tries)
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
