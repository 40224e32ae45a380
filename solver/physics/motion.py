"""Prescribed motions without UFL: rigid rotations and linear ramps (NumPy only).

Used by the FEM's Dirichlet values and by the mass-spring model alike.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Placement", "placement_of", "ramp_factor", "rotation_displacement",
           "rotation_matrix"]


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


@dataclass(frozen=True)
class Placement:
    """Where a mesh file's points go in a scene: ``x' = q + R (c + s (x - c) - q) + t``.

    ``s`` is :attr:`scale` about the points' centre ``c`` (the centre of their bounding box),
    ``R`` the rotation by :attr:`angle` degrees about :attr:`axis` through ``q`` (:attr:`center`,
    default ``c``) and ``t`` :attr:`translate`.
    """

    translate: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    angle: float = 0.0
    center: tuple[float, float, float] | None = None
    scale: float = 1.0

    @property
    def identity(self) -> bool:
        """Whether it leaves every point where it is."""
        return self.scale == 1.0 and self.angle % 360.0 == 0.0 and not any(self.translate)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """The placed ``points`` (shape ``(n, 3)``)."""
        x = np.asarray(points, dtype=float)
        if self.identity or len(x) == 0:
            return x.copy()
        c = 0.5 * (x.min(axis=0) + x.max(axis=0))
        q = c if self.center is None else np.asarray(self.center, dtype=float)
        scaled = c + self.scale * (x - c)
        R = rotation_matrix(self.axis, np.radians(self.angle))
        return np.asarray(q + (scaled - q) @ R.T + np.asarray(self.translate, dtype=float))

    def to_dict(self) -> dict[str, Any]:
        """Its scene keys (``translate``, ``rotate``, ``scale``)."""
        rotate: dict[str, Any] = {"axis": list(self.axis), "angle": self.angle}
        if self.center is not None:
            rotate["center"] = list(self.center)
        return {"translate": list(self.translate), "rotate": rotate, "scale": self.scale}


def placement_of(table: dict[str, Any]) -> Placement:
    """The :class:`Placement` of a scene table's ``translate``, ``rotate`` and ``scale``."""
    rotate = table.get("rotate") or {}
    center = rotate.get("center")
    return Placement(
        _triple(table.get("translate", (0.0, 0.0, 0.0))), _triple(rotate.get("axis", (0, 0, 1))),
        float(rotate.get("angle", 0.0)), None if center is None else _triple(center),
        float(table.get("scale", 1.0)))


def _triple(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
