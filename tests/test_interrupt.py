"""The stop handler belongs to one run: installed and removed by it, its flag cleared.

A notebook or a test session runs several scenes in one process: a stop request of the first
run must not end the next one, and a SIGTERM after a run must act as it did before it (end the
process), not be taken for a stop request of a run that is over.
"""

from __future__ import annotations

import os
import signal

from mpi4py import MPI

from conftest import beam_scene, make_scene, write_scene

from solver import interrupt, simulation
from solver.cli import main
from solver.simulation import RunOptions, run


def _signal_after_first_step(monkeypatch):
    """Rank 0 sends itself SIGTERM once, after the first step (the run's checkpoint hook)."""
    real = simulation._Run._checkpoint
    sent: list[bool] = []

    def checkpoint_then_signal(self):
        real(self)
        if not sent and MPI.COMM_WORLD.rank == 0:
            sent.append(True)
            os.kill(os.getpid(), signal.SIGTERM)

    monkeypatch.setattr(simulation._Run, "_checkpoint", checkpoint_then_signal)


def test_two_runs_in_one_process_the_first_interrupted(shared_tmp, monkeypatch):
    before = signal.getsignal(signal.SIGTERM)
    scene = make_scene()
    _signal_after_first_step(monkeypatch)
    first = run(scene, shared_tmp / "first", options=RunOptions(handle_signals=True))
    assert first.status == "interrupted"
    assert first.summary["interrupted_by"] == "SIGTERM"
    assert first.summary["steps"] == 1
    assert signal.getsignal(signal.SIGTERM) is before, "the run left its handler installed"
    assert not interrupt.active() and interrupt.received() == 0, "the stop request outlived it"
    monkeypatch.undo()
    second = run(scene, shared_tmp / "second", options=RunOptions(handle_signals=True))
    assert second.status == "ok"
    assert second.summary["steps"] == 5


def test_the_command_line_run_puts_back_the_handlers_it_found(shared_tmp, monkeypatch):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGPIPE)}
    path = write_scene(shared_tmp / "beam.toml", beam_scene())
    _signal_after_first_step(monkeypatch)
    assert main(["run", str(path), "--out", str(shared_tmp / "a")]) == 128 + signal.SIGTERM
    assert {s: signal.getsignal(s) for s in before} == before
    monkeypatch.undo()
    assert main(["run", str(path), "--out", str(shared_tmp / "b")]) == 0
    assert {s: signal.getsignal(s) for s in before} == before
