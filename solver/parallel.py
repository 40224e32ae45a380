"""MPI helpers: rank-0 work whose result, or exception, every rank receives.

A file operation done by rank 0 alone must not leave the other ranks waiting at a barrier when
it fails: :func:`on_rank0` runs it on rank 0 and raises the same exception on every rank.
:func:`free_dropped` destroys the PETSc objects petsc4py has set aside, collectively.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TypeVar

from mpi4py import MPI
from petsc4py import PETSc

__all__ = ["T", "free_dropped", "on_rank0"]

T = TypeVar("T")


def free_dropped(comm: PETSc.Comm) -> None:
    """Destroy the PETSc objects of ``comm`` and ``COMM_SELF`` that Python no longer holds.

    petsc4py (3.18 and later) does not destroy an object when its last Python reference goes:
    destruction is collective, so it keeps the object in its communicator's garbage until
    ``PETSc.garbage_cleanup(comm)``, which every rank of ``comm`` must call. The time loop
    calls this after every step; without it each temporary (the ``Vec.copy()`` of its start
    that every solve makes) lived to the end of the run.
    """
    PETSc.garbage_cleanup(comm)
    PETSc.garbage_cleanup(PETSc.COMM_SELF)


def on_rank0(comm: MPI.Comm, fn: Callable[[], T]) -> T:
    """Run ``fn()`` on rank 0 of ``comm``; return its result on every rank.

    Raises:
        Exception: the exception ``fn`` raised, on every rank (re-created from its type and
            message where it cannot be sent whole).
    """
    result: T | None = None
    error: BaseException | None = None
    if comm.rank == 0:
        try:
            result = fn()
        except Exception as err:
            error = err
    if comm.size == 1:
        if error is not None:
            raise error
        return result  # type: ignore[return-value]
    error = comm.bcast(_sendable(error), root=0)
    if error is not None:
        raise error
    return comm.bcast(result, root=0)  # type: ignore[no-any-return]


def _sendable(error: BaseException | None) -> BaseException | None:
    """``error`` if it pickles, else a RuntimeError with its text."""
    if error is None:
        return None
    import pickle

    try:
        pickle.loads(pickle.dumps(error))
    except Exception:
        return RuntimeError(f"{type(error).__name__}: {error}")
    return error
