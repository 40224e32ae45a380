"""Rigid obstacles: analytic planes and spheres that translate, meshed surfaces that also turn.

Each obstacle gives the signed distance ``d`` of points to it (positive on the side the body
stays on), its gradient and curvature, and the largest fraction of a displacement that keeps
``d >= keep d_now`` (the contact step filter, :mod:`solver.contact.rigid`). Obstacles move rigidly,
``position = start + velocity t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from solver.physics.motion import placement_of

__all__ = [
    "MAX_SURFACE_BYTES",
    "MAX_SURFACE_TRIANGLES",
    "AnyObstacle",
    "MeshObstacle",
    "Obstacle",
    "Plane",
    "Sphere",
    "describe",
    "make_obstacle",
    "read_surface",
    "surface",
]


@dataclass(frozen=True)
class Plane:
    """The half-space ``(x - p(t)) . n >= 0`` with ``p(t) = point + velocity t``."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: float = 0.0
    shape = "plane"

    def origin(self, t: float) -> np.ndarray:
        """The point of the plane at time ``t``."""
        return np.asarray(self.point) + t * np.asarray(self.velocity)

    def distance(self, x: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``d``, its gradient ``n`` (rows) and curvature ``0`` at the points ``x``."""
        n = np.asarray(self.normal)
        d = (x - self.origin(t)) @ n
        return d, np.broadcast_to(n, x.shape), np.zeros(len(x))

    def fraction(self, x: np.ndarray, dx: np.ndarray, t: float, keep: float) -> np.ndarray:
        """The largest ``a <= 1`` per point with ``d(x + a dx) >= keep d(x)``."""
        d, _, _ = self.distance(x, t)
        rate = dx @ np.asarray(self.normal)
        out = np.ones(len(x))
        closing = rate < 0
        out[closing] = np.minimum(1.0, (1.0 - keep) * d[closing] / -rate[closing])
        return out


@dataclass(frozen=True)
class Sphere:
    """The outside of the ball ``|x - c(t)| >= radius`` with ``c(t) = center + velocity t``."""

    center: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: float = 0.0
    shape = "sphere"

    def origin(self, t: float) -> np.ndarray:
        """The centre at time ``t``."""
        return np.asarray(self.center) + t * np.asarray(self.velocity)

    def distance(self, x: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``d = |x - c| - r``, its gradient ``(x - c)/|x - c|`` and curvature ``1/|x - c|``.

        The Hessian of ``d`` is ``(I - n n^T) / |x - c|``.
        """
        p = x - self.origin(t)
        rho = np.linalg.norm(p, axis=1)
        safe = np.where(rho > 0, rho, 1.0)
        return rho - self.radius, p / safe[:, None], 1.0 / safe

    def fraction(self, x: np.ndarray, dx: np.ndarray, t: float, keep: float) -> np.ndarray:
        """The largest ``a <= 1`` per point with ``d(x + a dx) >= keep d(x)``.

        The first root of ``|p + a dx|^2 = (r + keep d)^2`` (``p = x - c``), a quadratic.
        """
        p = x - self.origin(t)
        d = np.linalg.norm(p, axis=1) - self.radius
        target = self.radius + keep * d
        a = np.einsum("ij,ij->i", dx, dx)
        b = 2.0 * np.einsum("ij,ij->i", p, dx)
        c = np.einsum("ij,ij->i", p, p) - target**2  # > 0 outside
        disc = b * b - 4.0 * a * c
        hits = (b < 0) & (disc >= 0) & (a > 0)
        out = np.ones(len(x))
        root = 2.0 * c[hits] / (-b[hits] + np.sqrt(disc[hits]))  # the smaller root, stably
        out[hits] = np.minimum(1.0, root)
        return out


@dataclass(frozen=True)
class MeshObstacle:
    """A rigid triangulated surface (``.stl``, ``.obj`` or ``.msh``) that translates and turns.

    Its points at time ``t`` are ``R(rate t) (X - center) + center + velocity t``, ``X`` the
    file's points placed by ``placement`` (:class:`solver.physics.motion.Placement`). Its
    contact is the IPC Toolkit's, between its triangles and the body's
    (:mod:`solver.contact.surface`).
    """

    file: str
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction: float = 0.0
    rotation: tuple[tuple[float, float, float], tuple[float, float, float], float] | None = None
    placement: Any = None
    shape = "mesh"

    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Its points (placed) and triangles at rest (:func:`read_surface`)."""
        points, triangles = read_surface(self.file)
        return (points if self.placement is None else self.placement.apply(points)), triangles

    def positions(self, X: np.ndarray, t: float) -> np.ndarray:
        """The points ``X`` of the surface at time ``t``."""
        from solver.physics import motion

        out = np.asarray(X, dtype=float) + t * np.asarray(self.velocity)
        if self.rotation is not None:
            axis, center, rate = self.rotation
            out = out + motion.rotation_displacement(X, axis, center, rate * t)
        return out

    @property
    def moves(self) -> bool:
        """Whether it moves at all."""
        return any(self.velocity) or (self.rotation is not None and self.rotation[2] != 0)


MAX_SURFACE_TRIANGLES = 500_000
"""The most triangles a surface file may have (a body's is remeshed at its resolution; an
obstacle's are searched at every Newton iteration): decimate a larger scan first."""

MAX_SURFACE_BYTES = 256 * 2**20
"""The largest surface file read (checked before reading: ASCII STL takes about 250 bytes per
triangle, so this is above :data:`MAX_SURFACE_TRIANGLES` in any format)."""


def read_surface(path: str) -> tuple[np.ndarray, np.ndarray]:
    """The points and triangles of a surface file, the unused points dropped.

    At most :data:`MAX_SURFACE_BYTES` and :data:`MAX_SURFACE_TRIANGLES`.

    Raises:
        ValueError: for a file meshio cannot read, one without triangles or over the limits.
    """
    import os

    import meshio

    if os.path.getsize(path) > MAX_SURFACE_BYTES:
        raise ValueError(f"{path!r} is larger than {MAX_SURFACE_BYTES // 2**20} MiB; decimate "
                         f"it to at most {MAX_SURFACE_TRIANGLES} triangles")
    try:
        mesh = meshio.read(path)
    except Exception as err:  # meshio raises many kinds on garbage
        raise ValueError(f"cannot read {path!r} as a surface ({type(err).__name__})") from None
    tris = [np.asarray(c.data) for c in mesh.cells if c.type == "triangle"]
    if not tris:
        raise ValueError(f"{path!r} has no triangles")
    triangles = np.concatenate(tris).astype(np.int64)
    if len(triangles) > MAX_SURFACE_TRIANGLES:
        raise ValueError(f"{path!r} has {len(triangles)} triangles, more than the limit of "
                         f"{MAX_SURFACE_TRIANGLES}; decimate it (a body's surface is remeshed at "
                         "its resolution anyway)")
    if triangles.min() < 0 or triangles.max() >= len(mesh.points):  # OBJ's 0, -1, a huge one
        raise ValueError(f"{path!r}: a face names a vertex it does not have (vertices are "
                         f"numbered 1 to {len(mesh.points)})")
    used, inverse = np.unique(triangles, return_inverse=True)
    points = np.asarray(mesh.points, dtype=float)[used]
    if points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ValueError(f"{path!r}: its points must be finite and 3-D")
    return points, inverse.reshape(-1, 3).astype(np.int32)


Obstacle = Plane | Sphere
"""An analytic obstacle (the points' contact, :mod:`solver.contact.rigid`)."""

AnyObstacle = Plane | Sphere | MeshObstacle
"""What ``[[obstacle]]`` declares."""

def make_obstacle(spec: dict[str, Any]) -> AnyObstacle:
    """The obstacle of a validated ``[[obstacle]]`` table (normal already unit)."""
    velocity = tuple(spec.get("velocity", (0.0, 0.0, 0.0)))
    mu = float(spec.get("friction", 0.0))
    if spec["shape"] == "plane":
        return Plane(tuple(spec["point"]), tuple(spec["normal"]), velocity, mu)  # type: ignore[arg-type]
    if spec["shape"] == "mesh":
        rot = spec.get("rotation")
        rotation = None if rot is None else (tuple(rot["axis"]), tuple(rot["center"]),
                                             float(rot["rate"]))
        placed = {"translate", "rotate", "scale"} & set(spec)
        return MeshObstacle(spec["file"], velocity, mu, rotation,  # type: ignore[arg-type]
                            placement_of(spec) if placed else None)
    return Sphere(tuple(spec["center"]), float(spec["radius"]), velocity, mu)  # type: ignore[arg-type]


def describe(obstacle: AnyObstacle) -> dict[str, Any]:
    """A JSON-able description of an obstacle (``summary.json``)."""
    out: dict[str, Any] = {"shape": obstacle.shape}
    if isinstance(obstacle, Plane):
        out.update(point=list(obstacle.point), normal=list(obstacle.normal))
    elif isinstance(obstacle, MeshObstacle):
        out.update(file=obstacle.file, rotation=None if obstacle.rotation is None else {
            "axis": list(obstacle.rotation[0]), "center": list(obstacle.rotation[1]),
            "rate": obstacle.rotation[2]})
        if obstacle.placement is not None:
            out.update(obstacle.placement.to_dict())
    else:
        out.update(center=list(obstacle.center), radius=obstacle.radius)
    out.update(velocity=list(obstacle.velocity), friction=obstacle.friction)
    return out


def surface(obstacle: AnyObstacle, t: float, lo: np.ndarray,
            hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points and triangles of the obstacle at time ``t`` for drawing (ParaView).

    A plane is drawn as a square patch of twice the body's bounding-box diagonal around the
    projection of the box centre ``(lo + hi)/2``; a sphere as a 32 x 16 latitude-longitude
    mesh.
    """
    if isinstance(obstacle, MeshObstacle):
        points, triangles = obstacle.surface()
        return obstacle.positions(points, t), triangles
    if isinstance(obstacle, Plane):
        n = np.asarray(obstacle.normal)
        p = obstacle.origin(t)
        c = (lo + hi) / 2
        c = c - ((c - p) @ n) * n
        a = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        r = float(np.linalg.norm(hi - lo)) or 1.0
        points = np.array([c + r * (s * a + q * b) for s, q in ((-1, -1), (1, -1), (1, 1),
                                                                  (-1, 1))])
        return points, np.array([[0, 1, 2], [0, 2, 3]])
    theta, phi = np.meshgrid(np.linspace(0, np.pi, 17), np.linspace(0, 2 * np.pi, 33),
                             indexing="ij")
    unit = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)],
                    axis=-1).reshape(-1, 3)
    points = obstacle.origin(t) + obstacle.radius * unit
    i, j = np.meshgrid(np.arange(16), np.arange(32), indexing="ij")
    k = (i * 33 + j).ravel()
    triangles = np.concatenate([np.stack([k, k + 33, k + 34], axis=1),
                                np.stack([k, k + 34, k + 1], axis=1)])
    return points, triangles
