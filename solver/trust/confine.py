"""Confinement of the process that meshes a scene's ``.geo`` (Linux; no extra packages, root too).

Defence in depth behind the allow-list of :mod:`solver.trust.geo_check`: should a command slip
through it, the meshing child still cannot start programs or write outside its temporary
folder, and cannot outlive the solver or its limits. :func:`confine` (called by the child
before gmsh starts) applies, in order:

* ``prctl(PR_SET_PDEATHSIG, SIGKILL)``: the kernel kills the child when its parent dies (a
  solver killed by a timeout or the OOM killer leaves no gmsh behind);
* resource limits: CPU seconds, address space, file size, no core files;
* Landlock (Linux >= 5.13; ``landlock_create_ruleset``, ``landlock_add_rule``,
  ``landlock_restrict_self``): executing any file is denied (``execve`` of a shell or a
  program fails with ``EACCES``) and writing, creating, removing or renaming files is denied
  outside the given folder. Landlock needs no privilege and binds root as well; with
  ``no_new_privs`` the restriction is inherited and cannot be lifted.

:func:`landlock_abi` says whether the kernel has Landlock; without it the child runs with the
limits only (the trust page of the docs says so).
"""

from __future__ import annotations

import ctypes
import os
import resource
import signal
import struct
from pathlib import Path

__all__ = ["confine", "landlock_abi", "lowered"]

_PR_SET_PDEATHSIG = 1
_PR_SET_NO_NEW_PRIVS = 38
_SYS_CREATE_RULESET, _SYS_ADD_RULE, _SYS_RESTRICT_SELF = 444, 445, 446
_CREATE_RULESET_VERSION = 1
_RULE_PATH_BENEATH = 1

_EXECUTE = 1 << 0
_WRITE_FILE = 1 << 1
_REMOVE_DIR, _REMOVE_FILE = 1 << 4, 1 << 5
_MAKE = sum(1 << b for b in range(6, 13))  # char, dir, reg, sock, fifo, block, sym
_REFER, _TRUNCATE = 1 << 13, 1 << 14  # ABI 2, ABI 3

_libc = ctypes.CDLL(None, use_errno=True)
_libc.syscall.restype = ctypes.c_long


def landlock_abi() -> int:
    """The kernel's Landlock ABI version, or 0 without Landlock."""
    abi = int(_libc.syscall(_SYS_CREATE_RULESET, None, ctypes.c_size_t(0),
                            ctypes.c_uint32(_CREATE_RULESET_VERSION)))
    return max(abi, 0)


def _writes(abi: int) -> int:
    """The write-like access rights of Landlock ABI ``abi``."""
    rights = _WRITE_FILE | _REMOVE_DIR | _REMOVE_FILE | _MAKE
    if abi >= 2:
        rights |= _REFER
    if abi >= 3:
        rights |= _TRUNCATE
    return rights


def _check(result: int, what: str) -> int:
    if result < 0:
        err = ctypes.get_errno()
        raise OSError(err, f"{what}: {os.strerror(err)}")
    return result


def _landlock(folder: Path, abi: int) -> None:
    """No execution anywhere; writes only beneath ``folder``."""
    handled = _writes(abi) | _EXECUTE
    attr = ctypes.create_string_buffer(struct.pack("=Q", handled))
    ruleset = _check(int(_libc.syscall(_SYS_CREATE_RULESET, attr, ctypes.c_size_t(8),
                                       ctypes.c_uint32(0))), "landlock_create_ruleset")
    fd = os.open(folder, os.O_PATH | os.O_DIRECTORY)
    try:
        rule = ctypes.create_string_buffer(struct.pack("=Qi", _writes(abi), fd))
        _check(int(_libc.syscall(_SYS_ADD_RULE, ruleset, _RULE_PATH_BENEATH, rule,
                                 ctypes.c_uint32(0))), "landlock_add_rule")
        _check(int(_libc.prctl(_PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0)), "no_new_privs")
        _check(int(_libc.syscall(_SYS_RESTRICT_SELF, ruleset, ctypes.c_uint32(0))),
               "landlock_restrict_self")
    finally:
        os.close(fd)
        os.close(ruleset)


def lowered(current: tuple[int, int], value: int) -> tuple[int, int]:
    """``(soft, hard)`` limits of at most ``value`` and never above ``current``'s.

    A process may only lower its hard limit: a limit the solver already runs under
    (``ulimit -t``, ``-f``, ``-v``) stays the child's where it is the smaller.
    """
    soft, hard = current
    cap = value if hard == resource.RLIM_INFINITY else min(value, hard)
    return (cap if soft == resource.RLIM_INFINITY else min(cap, soft), cap)


def confine(folder: Path, parent: int, cpu_s: int, memory_bytes: int,
            landlock: bool = True) -> bool:
    """Confine this process: die with ``parent``, limits, Landlock beneath ``folder``.

    Args:
        folder: the only folder the process may write in.
        parent: the pid of the process it must not outlive.
        cpu_s: CPU seconds (``RLIMIT_CPU``; SIGXCPU, then SIGKILL).
        memory_bytes: address space (``RLIMIT_AS``); files are limited to the same size.
        landlock: apply Landlock (``--trust-scene`` lifts it: the user vouches for the
            script's commands; the limits stay).

    Returns:
        Whether Landlock applies (False: a kernel without it; the limits still do).
    """
    _check(int(_libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)), "pdeathsig")
    if os.getppid() != parent:  # the parent died before the request was made
        os._exit(1)
    for limit, value in ((resource.RLIMIT_CPU, cpu_s), (resource.RLIMIT_AS, memory_bytes),
                         (resource.RLIMIT_FSIZE, memory_bytes), (resource.RLIMIT_CORE, 0)):
        resource.setrlimit(limit, lowered(resource.getrlimit(limit), value))
    abi = landlock_abi() if landlock else 0
    if abi:
        _landlock(folder, abi)
    return bool(abi)
