"""SIGINT and SIGTERM as a request to stop at the end of the current step.

:func:`install` (the command line calls it) makes the first SIGINT or SIGTERM set a flag that
the time loop reads after every step, collectively (:func:`stop_requested`), so every rank
stops at the same step, writes ``summary.json`` with the status ``interrupted`` and the last
complete step in ``steps.csv``; the command exits with ``128 + signal``. A second SIGINT
interrupts at once (``KeyboardInterrupt``).
"""

from __future__ import annotations

import signal
from types import FrameType

from mpi4py import MPI

__all__ = ["install", "received", "signal_name", "stop_requested"]

_received: list[int] = []


def _handler(signum: int, frame: FrameType | None) -> None:
    if _received and signum == signal.SIGINT:
        raise KeyboardInterrupt
    _received.append(signum)


def install() -> None:
    """Handle SIGINT and SIGTERM by a stop request (main thread only)."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)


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
