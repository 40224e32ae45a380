"""SIGINT and SIGTERM as a request to stop at the end of the current step.

:func:`handling` (a run enters it, the command line around the whole ``run``) makes the first
SIGINT or SIGTERM set a flag that the time loop reads after every step, collectively
(:func:`stop_requested`), so every rank stops at the same step, writes ``summary.json`` with the
status ``interrupted`` and the last complete step in ``steps.csv``; the command exits with
``128 + signal``. A second SIGINT interrupts at once (``KeyboardInterrupt``).

A block may keep a ``record``: a file to which every signal adds one byte, its number, written
by Python's C-level handler at once (:func:`signal.set_wakeup_fd`), so also while this process
is in a long call of PETSc or MPI. ``mpirun`` kills the ranks soon after it forwards SIGTERM
(1 s in Open MPI 4, 0.25 s in Open MPI 5), often before the step ends; the record still says
the run was asked to stop (:mod:`solver.io.run_state`). The handlers and
the flag belong to the run: entering clears the flag, leaving puts back the handlers that were
there before and clears it again, so a second run in the same process (a notebook, a test
session) starts with no stop request and a signal after the run acts as it did before it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from mpi4py import MPI

__all__ = ["Interrupted", "active", "handling", "received", "reinstate", "signal_name",
           "stop_requested"]

_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGPIPE)
_received: list[int] = []
_depth: list[int] = [0]


class Interrupted(Exception):
    """A stop request that ended a wait before the run began (meshing a ``.geo``)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    def __str__(self) -> str:
        return f"interrupted by {signal_name(self.signum)} while meshing"


def _handler(signum: int, frame: FrameType | None) -> None:
    if _received and signum == signal.SIGINT:
        raise KeyboardInterrupt
    _received.append(signum)


def _install() -> None:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)
    # PETSc's handler turns SIGPIPE (a reader gone: --log | head) into MPI_Abort; ignored,
    # a closed stdout is an error Python reports (solver.io.console.say stops printing)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)


def _on_main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def handling(record: Path | None = None) -> Iterator[None]:
    """Handle SIGINT and SIGTERM by a stop request for the duration of the block.

    Off the main thread, where Python cannot set handlers, the block runs unhandled. Nested
    blocks share the outer one's handlers and flag.

    Args:
        record: a file that gets one byte per signal, its number, the moment it arrives
            (emptied here first).
    """
    if not _on_main_thread():
        yield
        return
    with _recording(record):
        yield from _handled()


@contextlib.contextmanager
def _recording(record: Path | None) -> Iterator[None]:
    """The signals' numbers written to ``record`` by the C-level handler (a regular file)."""
    if record is None:
        yield
        return
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND | os.O_CLOEXEC | os.O_NOFOLLOW
    fd = os.open(record, flags | os.O_NONBLOCK, 0o644)  # (set_wakeup_fd asks for O_NONBLOCK)
    before = signal.set_wakeup_fd(fd, warn_on_full_buffer=False)
    try:
        yield
    finally:
        signal.set_wakeup_fd(before)
        os.close(fd)


def _handled() -> Iterator[None]:
    outer = _depth[0] == 0
    before: dict[int, Callable[..., Any] | int | None] = {}
    if outer:
        before = {sig: signal.getsignal(sig) for sig in _SIGNALS}
        _received.clear()
    _depth[0] += 1
    _install()
    try:
        yield
    finally:
        _depth[0] -= 1
        if outer:
            for sig, handler in before.items():
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
            _received.clear()


def active() -> bool:
    """Whether a :func:`handling` block is open in this process."""
    return _depth[0] > 0


def reinstate() -> None:
    """Install the handlers again inside :func:`handling` (a library reset them: gmsh)."""
    if active() and _on_main_thread():
        _install()


def stop_requested(comm: MPI.Comm) -> int:
    """The signal number that asked this job to stop (on any rank), or 0; collective."""
    mine = _received[0] if _received else 0
    return int(comm.allreduce(mine, op=MPI.MAX)) if comm.size > 1 else mine


def received() -> int:
    """The first signal this process received, or 0."""
    return _received[0] if _received else 0


def signal_name(signum: int) -> str:
    """``SIGTERM`` for 15."""
    return signal.Signals(signum).name
