"""The recorder of a run: one :meth:`Recorder.record` per state, one :meth:`Recorder.close`.

A row of ``steps.csv`` holds the step's counters, the energies, momentum and centre of mass of
the state, the probe values and, with obstacles, the contact force and smallest gap; the
fields go to the model's field writer where the row says ``output`` (the time loop's output
times: every ``output.every`` steps of ``dt`` and the final time); the progress bar and the
``--log`` line follow.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from petsc4py import PETSc

import numpy as np

from solver.io.console import ProgressBar
from solver.io.output import StepLog, probe_columns

__all__ = ["FieldWriter", "Observed", "Recorder"]


class FieldWriter(Protocol):
    """Writes the fields ``(u, v)`` at time ``t`` (XDMF)."""

    def write(self, u: PETSc.Vec, v: PETSc.Vec, t: float) -> None:
        """Write one time step."""
        ...

    def close(self) -> None:
        """Finish the files."""
        ...


class Observed(Protocol):
    """What the recorder reads of a model."""

    def energies(self, u: PETSc.Vec, v: PETSc.Vec) -> dict[str, float]:
        """The energy, momentum and centre-of-mass columns of a state."""
        ...

    def probe_values(self, u: PETSc.Vec) -> np.ndarray:
        """The displacement at the probes, shape ``(n_probes, 3)``, on every rank."""
        ...

    def term_columns(self, u: PETSc.Vec) -> dict[str, float]:
        """The energy terms' columns of a state (contact force, smallest gap, ...)."""
        ...


class Recorder:
    """Rows, fields, probes and progress of accepted states.

    Args:
        model: the model (energies and probe values).
        steps: the ``steps.csv`` log.
        probe_names: the probes, in column order.
        writer: the field writer.
        bar: the progress display.
        log: prints one line (``--log``), or ``None``.
        timer: ``timer(seconds)`` of the output work.
        cutbacks: the cutbacks before the first row (those of the run a restart continues).
    """

    def __init__(self, model: Observed, steps: StepLog, probe_names: Sequence[str],
                 writer: FieldWriter, bar: ProgressBar,
                 log: Callable[[str], None] | None = None,
                 timer: Callable[[float], None] = lambda s: None, cutbacks: int = 0):
        self.model, self.steps, self.names = model, steps, list(probe_names)
        self.writer, self.bar = writer, bar
        self.log, self.timer = log, timer
        self.probe_values = np.zeros((len(self.names), 3))
        self.cutbacks = cutbacks

    def observe(self, u: PETSc.Vec) -> None:
        """The probe values of ``u`` without a row (a restored state, whose row is written)."""
        self.probe_values = self.model.probe_values(u)

    def record(self, row: dict[str, Any], u: PETSc.Vec, v: PETSc.Vec,
               energies: dict[str, float] | None = None) -> None:
        """Append the row of the state ``(u, v)`` (``energies``: already computed for it)."""
        t0 = time.perf_counter()
        full: dict[str, Any] = {k: row[k] for k in ("step", "t", "dt", "newton_its", "ksp_its")}
        full.update(energies or self.model.energies(u, v))
        full["wall_s"] = row["wall_s"]
        self.probe_values = self.model.probe_values(u)
        full.update(zip(probe_columns(self.names), map(float, self.probe_values.ravel()),
                        strict=True))
        full.update(self.model.term_columns(u))
        full["total_energy"] += full.get("contact_energy", 0.0)  # the barriers' stored energy
        full["cutbacks"] = row["cutbacks"]
        self.steps.append(full)
        step, t = int(row["step"]), float(row["t"])
        if row["output"]:
            self.writer.write(u, v, t)
        self.timer(time.perf_counter() - t0)
        self.cutbacks += int(row["cutbacks"])
        if step > 0:
            self.bar.update(step, t, int(row["newton_its"]), self.cutbacks)
            if self.log is not None:
                self.log(f"step {step:5d}  t = {t:.5g}  dt = {row['dt']:.4g}  newton "
                         f"{int(row['newton_its']):2d}  E = {full['total_energy']:.6e}")

    def close(self) -> None:
        """Close the progress bar, ``steps.csv`` and the field files."""
        self.bar.close()
        self.steps.close()
        self.writer.close()
