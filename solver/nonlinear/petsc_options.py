"""PETSc's options database for the step solver: a preset and the user's options, read once.

:func:`apply_options` sets a preset's options (:data:`solver.nonlinear.presets.PRESETS`) and the
user's over them under the solver's prefix, lets the SNES and its KSP read them, and removes what it
added, so two solvers in one process never see each other's options.
"""

from __future__ import annotations

from petsc4py import PETSc

from solver import _compat
from solver.nonlinear.presets import PRESETS, unprefixed

__all__ = ["KEPT", "apply_options", "unread_options"]

_PETSC_ERRORS = {56: "not supported", 62: "an invalid argument", 63: "a value out of range",
                 86: "an unknown type"}
"""The PETSc error codes a bad option value gives, as words."""

KEPT = ("mat_", "pc_gamg_")
"""The options read again after the first set-up: MUMPS reads ``mat_mumps_*`` when it
factorises; GAMG is made anew from ``pc_gamg_*`` when contact changes the Jacobian's pattern."""


def apply_options(snes: PETSc.SNES, prefix: str, preset: str,
                  user: dict[str, str]) -> tuple[dict[str, str], list[str], list[str]]:
    """Set the preset's and the user's options under ``prefix``, read them into ``snes``.

    Options already in PETSc's database under the prefix (e.g. given to the process directly)
    win over both; the options added here are removed again after reading, except the
    :data:`KEPT` ones, read again later, which the solver removes when it is destroyed.

    Returns:
        The options in effect (name without prefix -> value), the user's options PETSc did
        not read (misspelt, or meant for another solver type), and the full names kept.
    """
    opts = PETSc.Options()
    merged = {**PRESETS[preset], **{unprefixed(k, prefix): v for k, v in user.items()}}
    added = []
    for key, value in merged.items():
        full = prefix + key
        if not opts.hasName(full):
            opts.setValue(full, value)
            added.append(full)
    try:
        snes.setFromOptions()
        snes.getKSP().setFromOptions()
    except PETSc.Error as err:
        named = user or PRESETS[preset]
        given = " ".join(f"-{prefix}{unprefixed(k, prefix)} {v}".rstrip()
                         for k, v in named.items())
        why = _PETSC_ERRORS.get(err.ierr, f"PETSc error {err.ierr}")
        raise ValueError(f"PETSc refused the solver options ({why}): {given}") from None
    finally:
        unread = unread_options(prefix, [unprefixed(k, prefix) for k in user])
        effective = {k: opts.getString(prefix + k, "") for k in merged if k not in unread}
        kept = [full for full in added if full.startswith(tuple(prefix + k for k in KEPT))]
        for full in added:
            if full not in kept:
                opts.delValue(full)
    return effective, unread, kept


def unread_options(prefix: str, names: list[str]) -> list[str]:
    """The options ``prefix + name`` that PETSc's database holds but nothing has read.

    Asked through ``PetscOptionsUsed`` (petsc4py does not wrap it); ``mat_*`` options are
    read only when a factorisation is set up and are not judged. An empty list where the
    library cannot be asked.
    """
    return [name for name in names
            if not name.startswith("mat_") and _compat.option_used(prefix + name) is False]
