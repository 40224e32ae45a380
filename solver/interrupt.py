"""SIGINT and SIGTERM as a request to stop at the end of the current step.

:func:`install` (the command line calls it) makes the first SIGINT or SIGTERM set a flag that
the time loop reads after every step, collectively (:func:`stop_requested`), so every rank
stops at the same step, writes ``summary.json`` with the status ``interrupted`` and the last
complete step in ``steps.csv``; the command exits with ``128 + signal``. A second SIGINT
interrupts at once (``KeyboardInterrupt``).
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

from mpi4py import MPI

__all__ = ["Interrupted", "install", "received", "reinstate", "signal_name",
           "stop_requested"]

_received: list[int] = []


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


_installed: list[bool] = []


def install() -> None:
    """Handle SIGINT and SIGTERM by a stop request (main thread only)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)
    # PETSc's handler turns SIGPIPE (a reader gone: --log | head) into MPI_Abort; ignored,
    # a closed stdout is an error Python reports (solver.io.console.say stops printing)
    signal.signal(signal.SIGPIPE, signal.SIG_IGN)
    _installed[:] = [True]


def reinstate() -> None:
    """Install the handlers again if :func:`install` did (a library reset them: gmsh)."""
    if _installed and threading.current_thread() is threading.main_thread():
        install()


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
