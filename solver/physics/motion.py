"""Prescribed motions without UFL: rigid rotations and linear ramps (NumPy only).

Used by the FEM's Dirichlet values and by the mass-spring model alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["ramp_factor", "rotation_displacement", "rotation_matrix"]


def rotation_matrix(axis: Any, angle: float) -> np.ndarray:
    """Return the rotation by ``angle`` about ``axis`` (Rodrigues' formula).

    ``R = I + sin(angle) K + (1 - cos(angle)) K^2`` with ``K`` the cross-product matrix of the
    unit axis.
    """
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def rotation_displacement(X: np.ndarray, axis: Any, center: Any, angle: float) -> np.ndarray:
    """Return the displacement ``R (X - c) + c - X`` of points ``X`` (shape ``(n, 3)``)."""
    R = rotation_matrix(axis, angle)
    c = np.asarray(center)
    return np.asarray((X - c) @ R.T + c - X)


def ramp_factor(t: float, ramp: float) -> float:
    """Return ``min(1, t / ramp)`` (1 for ``ramp <= 0``: at full value at once)."""
    return 1.0 if ramp <= 0.0 else min(1.0, t / ramp)
