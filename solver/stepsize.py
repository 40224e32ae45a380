"""The step-size policy of the time loop (pure Python, no PETSc): one place for every rule.

Time is counted in steps of ``dt`` as exact fractions (:func:`in_steps`). :class:`StepControl`
cuts a failed step back by halves, grows it back by at most a factor 2 per converged step
without retrying a size that just failed, and shortens steps to land on the output times;
with ``[time] tolerance`` an :class:`ErrorControl` chooses the sizes from the scheme's local
error estimate as well.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

__all__ = ["HOLD_STEPS", "LONGEST_HOLD", "SIZE_FLOOR", "SMALLEST_STEP", "ErrorControl",
           "StepControl", "in_steps"]

HOLD_STEPS = 4
"""Good steps after a failure at ``h`` before ``h`` is tried again (doubled per repeat)."""

LONGEST_HOLD = 16
"""The most good steps a size that keeps failing is held off for."""

SAFETY, LARGEST_GROWTH, SMALLEST_SHRINK = 0.9, 2.0, 0.2
"""The error controller's ``h_new = h min(2, max(0.2, 0.9 e^(-1/(p+1))))``."""

SIZE_FLOOR = 1e-3
"""Displacements below this fraction of the body's size are measured against it."""


@dataclass
class ErrorControl:
    """Steps chosen by a local error estimate (``[time] tolerance``).

    ``e = |err|_inf / (tol max(U, |u_{n+1}|_inf, SIZE_FLOOR L))``, with ``err`` the scheme's
    estimate (:meth:`ImplicitScheme.local_error`), ``U`` the largest displacement so far and
    ``L`` the body's size. A step with ``e > 1`` is taken again with ``h f(e)``, and the next
    step after an accepted one is ``h f(e)``, ``f(e) = min(2, max(0.2, 0.9 e^(-1/(p+1))))``
    for a method of order ``p``.

    Args:
        tolerance: ``tol``, relative.
        order: ``p``.
        length: ``L`` (m).
        scale: ``U`` (m), the largest ``|u|_inf`` of the accepted steps.
    """

    tolerance: float
    order: int
    length: float
    scale: float = 0.0

    def ratio(self, error: float | None, size: float) -> float:
        """``e`` of a step whose estimate is ``error`` and ``|u_{n+1}|_inf`` is ``size``."""
        if not error:
            return 0.0
        return error / (self.tolerance * max(self.scale, size, SIZE_FLOOR * self.length))

    def factor(self, e: float) -> float:
        """``f(e)``: the next step over this one."""
        if e <= 0.0:
            return LARGEST_GROWTH
        return min(LARGEST_GROWTH, max(SMALLEST_SHRINK, SAFETY * e ** (-1.0 / (self.order + 1))))

    def retry(self, units: Fraction, e: float) -> Fraction | None:
        """The shorter size to take a step of ``e > 1`` again with (``None``: keep it)."""
        if e <= 1.0:
            return None
        shorter = Fraction(round(units * self.factor(e) * 2**40), 2**40)
        return shorter if SMALLEST_STEP <= shorter < units else None


class StepControl:
    """The step-size policy: cutbacks, regrowth without a sawtooth, landing on output times.

    Sizes are in steps of ``dt`` (exact fractions, see :func:`in_steps`). A failure at ``h``
    is retried at ``h/2``; after the step that worked, ``h`` is twice the step taken before it
    (at most ``dt``) but stays below the size that failed for ``hold`` good steps
    (:data:`HOLD_STEPS`, doubled up to :data:`LONGEST_HOLD` each time that size fails again,
    reset once it succeeds).

    Args:
        dt: the largest step (the scene's ``dt``).
        max_cutbacks: halvings allowed in a row for one step.
        every: output every ``every`` steps of ``dt``: no step crosses an output time.
        error: steps chosen by a tolerance too (``None``: ``dt`` where the solves allow).
    """

    def __init__(self, dt: float, max_cutbacks: int, every: int = 1,
                 error: ErrorControl | None = None):
        self.dt, self.max_cutbacks, self.every, self.error = dt, max_cutbacks, every, error
        self.h = dt
        self.failed = float("inf")  # the size that failed last (inf: none since it worked)
        self.hold, self.penalty = 0, HOLD_STEPS

    def to_dict(self) -> dict[str, float]:
        """The policy's state (checkpoints)."""
        return {"h": self.h, "failed": self.failed, "hold": self.hold, "penalty": self.penalty,
                "scale": self.error.scale if self.error else 0.0}

    def restore(self, data: dict[str, float]) -> None:
        """The inverse of :meth:`to_dict` (a checkpoint without the keys: the defaults).

        Raises:
            ValueError: for a step ``h`` outside ``[dt SMALLEST_STEP, dt]``.
        """
        h = float(data.get("h", self.dt))
        if not float(SMALLEST_STEP) * self.dt <= h <= self.dt * (1 + 1e-12):
            raise ValueError(f"h = {h:g} is not a step of this scene (from dt/2^40 to "
                             f"dt = {self.dt:g})")
        self.h = h
        self.failed = float(data.get("failed", float("inf")))
        self.hold, self.penalty = int(data.get("hold", 0)), int(data.get("penalty", HOLD_STEPS))
        if self.error:
            self.error.scale = float(data.get("scale", 0.0))

    def error_ratio(self, error: float | None, size: float) -> float:
        """The error controller's ``e`` of a successful attempt (0 without one)."""
        return self.error.ratio(error, size) if self.error else 0.0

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

    def accepted(self, h: float, tries: int, error: float | None = None,
                 size: float = 0.0) -> None:
        """A step of size ``h`` succeeded after ``tries`` cutbacks: the next size.

        Twice the step taken (shortened to land, or not); with a tolerance ``f(e)`` times it
        (``error``: the step's estimate, ``size``: ``|u_{n+1}|_inf``).
        """
        factor = LARGEST_GROWTH
        if self.error is not None:
            factor = self.error.factor(self.error_ratio(error, size))
            self.error.scale = max(self.error.scale, size)
        if tries:
            self.h, self.hold = min(h, factor * h), self.penalty
            return
        if h >= self.failed:
            self.failed, self.penalty = float("inf"), HOLD_STEPS
        self.hold = max(self.hold - 1, 0)
        grown = min(factor * h, self.dt)
        if self.hold == 0 or grown < self.failed:
            self.h = grown


SMALLEST_STEP = Fraction(1, 2**40)
"""The smallest step, in steps of ``dt``: time is counted in multiples of it (:func:`in_steps`);
a step that would have to be halved below it ends the run with ``cutback-limit``."""


def in_steps(t: float, dt: float) -> Fraction:
    """The time ``t`` in steps of ``dt``, as a multiple of ``2^-40``.

    Steps are never halved below :data:`SMALLEST_STEP`; rounding to the nearest multiple undoes
    the rounding of ``t`` itself.
    """
    return Fraction(round(Fraction(t) / Fraction(dt) * 2**40), 2**40)
