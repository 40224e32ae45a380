"""Kinematic quantities of a displacement field, in UFL.

With the displacement ``u`` and the reference position ``X``, the current position is
``x = X + u`` and

* ``F = I + grad(u)``  (deformation gradient),
* ``C = F^T F``        (right Cauchy-Green tensor),
* ``E = (C - I) / 2``  (Green-Lagrange strain),
* ``J = det F``        (volume ratio);

and, in NumPy, the rigid rotations and ramps that prescribed motions are made of.
"""

from __future__ import annotations

from typing import Any

import ufl

__all__ = ["deformation_gradient", "first_invariant", "first_piola", "green_lagrange",
           "right_cauchy_green", "small_strain", "volume_ratio"]


def deformation_gradient(u: Any) -> Any:
    """Return ``F = I + grad(u)``."""
    d = len(u)
    return ufl.Identity(d) + ufl.grad(u)


def right_cauchy_green(F: Any) -> Any:
    """Return ``C = F^T F``."""
    return F.T * F


def green_lagrange(F: Any) -> Any:
    """Return ``E = (F^T F - I) / 2``."""
    d = F.ufl_shape[0]
    return 0.5 * (right_cauchy_green(F) - ufl.Identity(d))


def small_strain(F: Any) -> Any:
    """Return the linearised strain ``eps = sym(F - I) = sym(grad u)``."""
    d = F.ufl_shape[0]
    return ufl.sym(F - ufl.Identity(d))


def volume_ratio(F: Any) -> Any:
    """Return ``J = det F``."""
    return ufl.det(F)


def first_invariant(F: Any) -> Any:
    """Return ``I_C = tr(C) = F : F``."""
    return ufl.inner(F, F)


def first_piola(psi: Any, F: Any) -> Any:
    """Return the first Piola-Kirchhoff stress ``P = d psi / d F`` at the UFL tensor ``F``.

    ``psi`` is a strain-energy density (a material's ``psi``); ``F`` may be any UFL tensor
    expression, e.g. ``I + grad(u_exact)`` of a manufactured solution.
    """
    Fv = ufl.variable(F)
    return ufl.diff(psi(Fv), Fv)
