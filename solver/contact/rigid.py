"""Contact with rigid obstacles (:mod:`solver.contact.obstacles`): IPC barrier, friction, filter.

A body touches an obstacle at its *contact points* ``x_i = X_i + u_i`` (the boundary dof nodes
of the contact groups: the vertices for P1, vertices and edge midpoints for P2; the boundary
vertices for the mass-spring model), each carrying the area ``A_i`` of its share of the
surface (vertex quadrature of the surface: HRZ-lumped surface mass). For the signed distance
``d_io`` of point ``i`` to obstacle ``o`` (positive on the side the body stays on) the step's
potential ``g`` gains

    B(x) = kappa sum_i A_i sum_o b(d_io),    b(d) = -(d - d_hat)^2 ln(d / d_hat)  (0 < d < d_hat),

zero for ``d >= d_hat`` and ``+inf`` for ``d <= 0`` (the IPC log barrier of Li et al. 2020, as
a vertex quadrature of ``kappa int_Gamma b(d) dA``, so it converges under refinement), and the
lagged friction potential

    D(x) = sum_io mu_o lambda_io f0(|P_io ((x_i - x_i^n) - v_o h)|),

with the normal force ``lambda_io = -kappa A_i b'(d_io^n)`` and tangent projector
``P_io = I - n_io n_io^T`` frozen at the step's start ``x^n`` (obstacle at ``t_n``), the slip
measured against the obstacle's own motion ``v_o h``, and IPC's mollifier
``f0(y) = -y^3/(3 eps^2) + y^2/eps + eps/3`` for ``y < eps = friction_velocity * h``, ``y``
above (``f0' = 1``: Coulomb's ``|f_T| = mu lambda`` once sliding).

**Stiffness** (``[contact] stiffness = 0``): ``kappa = E / d_hat``. The barrier pressure at the
gap ``s d_hat`` is then ``p = E |beta(s)|`` with ``beta(s) = b'(s d_hat) / d_hat``: the layer of
thickness ``d_hat`` is as stiff as the material, a pressure ``p << E`` leaves the gap at
``d_hat (1 - sqrt(p / (3E)))``, and the barrier's Hessian ``kappa A b''`` stays comparable to
the elastic Hessian of the surface elements whatever the units or the scene.

**Step filter**: no trial point of a line search may close more than ``1 - FILTER_KEEP`` of any
gap: the direction is scaled by the largest fraction that keeps ``d >= FILTER_KEEP d_now`` for
every point and obstacle (linear in the step for a plane, a quadratic for a sphere), so every
iterate is strictly outside every obstacle and ``B`` is finite wherever the search looks.

Obstacles move rigidly, ``position = start + velocity t``; within a step's minimisation they
stand at the step's end time.

The parts are separate terms (:data:`PointTerm`) over the positions ``(n, 3)`` of
the contact points (:class:`ContactPoints`): :class:`Barrier` (``B``), :class:`Friction` (``D``),
:class:`ContactFilter` (the step filter and the push-out of a first iterate) and
:class:`ContactOutputs` (the ``steps.csv`` columns); gradients add into ``(n, 3)`` arrays,
Hessians into ``(n, 3, 3)`` blocks. :func:`contact_parts` makes the list a scene needs; the FEM
(:mod:`solver.contact.dof_terms`) and the mass-spring model (:mod:`solver.physics.spring_terms`)
carry it to their own unknowns.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI

import numpy as np

from solver.contact.obstacles import Obstacle, describe
from solver.physics.terms import EnergyTerm, Step, Term

__all__ = [
    "CONTACT_COLUMNS",
    "DEFAULT_DISTANCE_FRACTION",
    "FILTER_KEEP",
    "MAX_DISTANCE_FRACTION",
    "PUSH_OUT",
    "Barrier",
    "ContactFilter",
    "ContactOutputs",
    "ContactPoints",
    "ContactSettings",
    "Friction",
    "PointPart",
    "PointTerm",
    "StartsInside",
    "barrier",
    "contact_parts",
    "distance_problem",
    "mollifier",
    "settings_for",
]

PointTerm = Term[np.ndarray, np.ndarray]
"""A contact part: on the positions ``(n, 3)`` of the contact points, its gradient added to an
``(n, 3)`` array and its Hessian to ``(n, 3, 3)`` blocks (one per point)."""
PointPart = EnergyTerm[np.ndarray, np.ndarray]
"""The defaults of a :data:`PointTerm` (a contact part's base class)."""

FILTER_KEEP = 0.1
"""The fraction of a contact point's gap that every trial step keeps."""

DEFAULT_DISTANCE_FRACTION = 1e-3
"""``d_hat`` when the scene gives none: this fraction of the bounding-box diagonal."""

MAX_DISTANCE_FRACTION = 0.1
"""The largest ``d_hat``, as a fraction of the bounding-box diagonal: a barrier that reaches
across the body acts on it at rest, and pairs its whole surface with itself (the candidate
search grows as the square of the surface; ``distance = 1e9`` ran for minutes)."""

CONTACT_COLUMNS = ("contact_force_x", "contact_force_y", "contact_force_z", "min_distance",
                   "contact_energy")
"""The ``steps.csv`` columns of a scene with obstacles (the one list)."""

PUSH_OUT = 0.5
"""A first iterate's point inside an obstacle is moved to ``PUSH_OUT * d_hat`` outside it."""


# -- the scalar functions ---------------------------------------------------------------------


def barrier(d: np.ndarray, d_hat: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``b(d)``, ``b'(d)``, ``b''(d)`` of the IPC log barrier (0 for ``d >= d_hat``).

    ``b = -(d - d_hat)^2 ln(d/d_hat)``, ``b' = -2 (d - d_hat) ln(d/d_hat) - (d - d_hat)^2 / d``,
    ``b'' = -2 ln(d/d_hat) + (d_hat - d)(3 d + d_hat) / d^2``; ``b = +inf`` for ``d <= 0``.
    """
    d = np.asarray(d, dtype=float)
    active = d < d_hat
    safe = np.where(active & (d > 0), d, d_hat)
    r = safe - d_hat
    log = np.log(safe / d_hat)
    b = np.where(active, -r * r * log, 0.0)
    b1 = np.where(active, -2.0 * r * log - r * r / safe, 0.0)
    b2 = np.where(active, -2.0 * log - r * (3.0 * safe + d_hat) / safe**2, 0.0)
    inside = d <= 0
    return np.where(inside, np.inf, b), np.where(inside, -np.inf, b1), np.where(inside, np.inf, b2)


def mollifier(y: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return IPC's friction mollifier ``f0(y)``, ``f1(y)/y`` and ``(f1'(y) y - f1(y))/y^3``.

    ``f0 = -y^3/(3 eps^2) + y^2/eps + eps/3`` and ``f1 = f0' = 2y/eps - y^2/eps^2`` below
    ``eps``; ``f0 = y``, ``f1 = 1`` above. So ``f1/y = 2/eps - y/eps^2`` (``1/y`` above) and
    the last factor is ``-1/(eps^2 y)`` (``-1/y^3`` above); it only multiplies ``w w^T`` with
    ``|w| = y``, so it is returned as 0 at ``y = 0``.
    """
    y = np.asarray(y, dtype=float)
    small = y < eps
    safe = np.where(y > 0, y, 1.0)
    f0 = np.where(small, -y**3 / (3 * eps**2) + y**2 / eps + eps / 3, y)
    f1_over_y = np.where(small, 2.0 / eps - y / eps**2, 1.0 / safe)
    f2 = np.where(small, -1.0 / (eps**2 * safe), -1.0 / safe**3)
    return f0, f1_over_y, np.where(y > 0, f2, 0.0)


@dataclass(frozen=True)
class ContactSettings:
    """``d_hat`` (m), the barrier stiffness ``kappa`` and the friction velocity ``eps_v``."""

    distance: float
    stiffness: float
    friction_velocity: float

    def to_dict(self, rule: str) -> dict[str, Any]:
        """The settings as ``summary.json`` reports them."""
        return {"distance": self.distance, "stiffness": self.stiffness,
                "stiffness_rule": rule, "friction_velocity": self.friction_velocity}


def settings_for(spec: Any, youngs_modulus: float, obstacles: Sequence[Obstacle],
                 box: np.ndarray) -> tuple[ContactSettings, dict[str, Any]]:
    """The contact settings of a ``[contact]`` spec for a body in ``box`` (``[lo, hi]``).

    ``d_hat`` defaults to :data:`DEFAULT_DISTANCE_FRACTION` of the box's diagonal (at most
    :data:`MAX_DISTANCE_FRACTION` of it, else a ValueError naming the key) and the
    stiffness to ``E / d_hat`` (``youngs_modulus``: the body's small-strain ``E``). Returns the
    settings and their part of ``summary.json`` (without the number of contact points).
    """
    problem = distance_problem(spec.distance, box)
    if problem is not None:
        raise ValueError(problem)
    d_hat = spec.distance or DEFAULT_DISTANCE_FRACTION * float(np.linalg.norm(box[1] - box[0]))
    rule = "scene" if spec.stiffness > 0 else "E / d_hat"
    kappa = spec.stiffness if spec.stiffness > 0 else youngs_modulus / d_hat
    settings = ContactSettings(float(d_hat), float(kappa), float(spec.friction_velocity))
    info = {**settings.to_dict(rule), "groups": list(spec.groups) or "the whole boundary",
            "obstacles": [describe(ob) for ob in obstacles],
            "body_box": np.asarray(box).tolist()}
    return settings, info


def distance_problem(distance: float | None, box: np.ndarray) -> str | None:
    """Why ``[contact] distance`` cannot be ``d_hat`` for a mesh in ``box``, or ``None``.

    It may be at most :data:`MAX_DISTANCE_FRACTION` of the box's diagonal.
    """
    largest = MAX_DISTANCE_FRACTION * float(np.linalg.norm(box[1] - box[0]))
    if distance is None or distance <= largest:
        return None
    return (f"contact.distance must be at most {MAX_DISTANCE_FRACTION:g} of the mesh's "
            f"bounding-box diagonal ({largest:.4g} m), got {distance:g}: the barrier would act "
            "across the body at rest")


class StartsInside(ValueError):
    """A contact point lies inside an obstacle at the start of the run."""


# -- the parts over a set of points -------------------------------------------------------------


class ContactPoints:
    """Weighted points against rigid obstacles, and the step's times (shared by the parts).

    Sums, minima and forces are reduced over ``comm`` (each point is owned by one process).

    Args:
        X: reference positions, shape ``(n, 3)``.
        weights: the area ``A_i`` of each point.
        obstacles: the obstacles.
        settings: ``d_hat``, ``kappa``, ``eps_v``.
        comm: the communicator the points are distributed over.
    """

    def __init__(self, X: np.ndarray, weights: np.ndarray, obstacles: Sequence[Obstacle],
                 settings: ContactSettings, comm: MPI.Comm = MPI.COMM_SELF):
        self.X, self.A = np.asarray(X, dtype=float).reshape(-1, 3), np.asarray(weights, float)
        self.obstacles, self.settings, self.comm = tuple(obstacles), settings, comm
        self.t, self.h = 0.0, 1.0
        self.points = int(comm.allreduce(len(self.X), op=MPI.SUM))
        self.seconds = 0.0
        """Wall time spent in the parts' values, gradients and Hessians (the FEM counts it)."""

    def check_outside(self, x: np.ndarray, t: float = 0.0) -> None:
        """Raise :class:`StartsInside` naming the obstacle and the first point not outside it."""
        for k, ob in enumerate(self.obstacles):
            d, _, _ = ob.distance(x, t)
            inside = np.flatnonzero(d <= 0)
            first = self.X[inside[0]] if len(inside) else None
            found = self.comm.allgather(first)
            where = next((p for p in found if p is not None), None)
            if where is not None:
                raise StartsInside(
                    f"obstacle[{k}] ({ob.shape}): the body starts inside it, e.g. at the point "
                    f"({where[0]:.6g}, {where[1]:.6g}, {where[2]:.6g})")

    def total(self, local: float) -> float:
        """``local`` summed over the ranks."""
        return float(self.comm.allreduce(local, op=MPI.SUM))


class Barrier(PointPart):
    """``B(x) = kappa sum_i A_i sum_o b(d_io)``: infinite inside an obstacle."""

    can_be_infinite = True

    def __init__(self, points: ContactPoints):
        self.p = points

    def begin_step(self, step: Step[np.ndarray]) -> None:
        """The obstacles stand at the step's end time ``t``."""
        self.p.t, self.p.h = step.t, step.h

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """``{"contact": B(x)}`` (reduced; ``+inf`` inside)."""
        p, s, local = self.p, self.p.settings, 0.0
        for ob in p.obstacles:
            b, _, _ = barrier(ob.distance(x, p.t)[0], s.distance)
            local += float(s.stiffness * p.A @ b) if len(b) else 0.0
        return {"contact": p.total(local)}

    def add_gradient(self, x: np.ndarray, g: np.ndarray) -> None:
        """``g += kappa A b'(d) n`` per obstacle.

        Inside an obstacle ``b' = -inf``: the components along ``n`` are infinite, the others
        (``n_c = 0``) zero, not ``-inf * 0 = nan`` (a solver's trial point may lie there).
        """
        p, s = self.p, self.p.settings
        for ob in p.obstacles:
            d, n, _ = ob.distance(x, p.t)
            slope = (s.stiffness * p.A * barrier(d, s.distance)[1])[:, None]
            g += np.where(n != 0.0, slope * np.where(n != 0.0, n, 1.0), 0.0)

    def add_hessian(self, x: np.ndarray, H: np.ndarray) -> None:
        """``H += kappa A b'' n n^T`` (the sphere's negative curvature term dropped: PSD)."""
        p, s = self.p, self.p.settings
        for ob in p.obstacles:
            d, n, _ = ob.distance(x, p.t)
            b2 = barrier(d, s.distance)[2]
            H += (s.stiffness * p.A * b2)[:, None, None] * n[:, :, None] * n[:, None, :]


class Friction(PointPart):
    """``D(x) = sum_io mu_o lambda_io f0(|P_io ((x_i - x_i^n) - v_o h)|)``, lagged.

    The normal forces ``lambda`` and the projectors ``P`` are taken at the step's start
    (:meth:`begin_step`), or at ``x`` by :meth:`update_lagging`.
    """

    def __init__(self, points: ContactPoints):
        self.p = points
        n = len(points.X)
        self._lagged = [(np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3)))
                        for _ in points.obstacles]
        self._x_start = np.zeros((n, 3))

    def begin_step(self, step: Step[np.ndarray]) -> None:
        """Friction lagged at the start positions ``step.u_start``, obstacles at ``t - h``."""
        self._x_start = np.asarray(step.u_start)
        self._lag(self._x_start, step.t - step.h, step.h)

    def update_lagging(self, x: np.ndarray) -> float:
        """Normal forces and tangents at ``x``, obstacles at the step's end.

        Returns the largest change of a normal force relative to the largest one (reduced).
        """
        before = [lam for lam, _, _ in self._lagged]
        self._lag(x, self.p.t, self.p.h)
        change = scale = 0.0
        for old, (lam, _, _) in zip(before, self._lagged, strict=True):
            if len(lam):
                change = max(change, float(np.abs(lam - old).max()))
                scale = max(scale, float(np.abs(lam).max()))
        change, scale = (float(self.p.comm.allreduce(v, op=MPI.MAX)) for v in (change, scale))
        return change / scale if scale > 0 else 0.0

    def _lag(self, x: np.ndarray, t: float, h: float) -> None:
        s = self.p.settings
        self._lagged = []
        for ob in self.p.obstacles:
            d, n, _ = ob.distance(x, t)
            _, b1, _ = barrier(np.maximum(d, 1e-300), s.distance)
            lam = -s.stiffness * self.p.A * b1 if ob.friction > 0 else np.zeros(len(d))
            P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
            # the slip is the motion relative to the obstacle: (x - x^n) - v h
            self._lagged.append((lam, P, self._x_start + h * np.asarray(ob.velocity)))

    def _slips(self, x: np.ndarray) -> Any:
        """Per obstacle with friction: ``mu``, ``lambda``, ``P``, the slip ``w`` and ``eps``."""
        eps = self.p.settings.friction_velocity * self.p.h
        for ob, (lam, P, base) in zip(self.p.obstacles, self._lagged, strict=True):
            if ob.friction > 0:
                yield ob.friction, lam, P, np.einsum("nij,nj->ni", P, x - base), eps

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """``{"friction": D(x)}`` (reduced)."""
        local = 0.0
        for mu, lam, _, w, eps in self._slips(x):
            local += float(mu * lam @ mollifier(np.linalg.norm(w, axis=1), eps)[0])
        return {"friction": self.p.total(local)}

    def add_gradient(self, x: np.ndarray, g: np.ndarray) -> None:
        """``g += mu lambda f1(y)/y w``."""
        for mu, lam, _, w, eps in self._slips(x):
            f1y = mollifier(np.linalg.norm(w, axis=1), eps)[1]
            g += (mu * lam * f1y)[:, None] * w

    def add_hessian(self, x: np.ndarray, H: np.ndarray) -> None:
        """``H += mu lambda P (f1/y I + (f1' y - f1)/y^3 w w^T) P``, positive semi-definite."""
        for mu, lam, P, w, eps in self._slips(x):
            _, f1y, f2 = mollifier(np.linalg.norm(w, axis=1), eps)
            c = mu * lam
            H += (c * f1y)[:, None, None] * P + (c * f2)[:, None, None] * (
                w[:, :, None] * w[:, None, :])


class ContactFilter(PointPart):
    """The step filter, and the push-out of a first iterate inside an obstacle (no energy)."""

    limits_steps = True

    def __init__(self, points: ContactPoints):
        self.p = points

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """No energy."""
        return {}

    def add_gradient(self, x: np.ndarray, g: np.ndarray) -> None:
        """No energy."""

    def max_step(self, x: np.ndarray, dx: np.ndarray) -> float:
        """The largest ``a <= 1`` with ``d(x + a' dx) >= FILTER_KEEP d(x)`` for all ``a' <= a``."""
        local = 1.0
        for ob in self.p.obstacles:
            if len(x):
                local = min(local, float(ob.fraction(x, dx, self.p.t, FILTER_KEEP).min()))
        return float(self.p.comm.allreduce(local, op=MPI.MIN))

    def repair(self, x: np.ndarray) -> int:
        """Move every point inside an obstacle to ``PUSH_OUT * d_hat`` (in place; reduced count).

        For the first iterate of a step whose obstacles moved into the body.
        """
        moved, target = 0, PUSH_OUT * self.p.settings.distance
        for ob in self.p.obstacles:
            d, n, _ = ob.distance(x, self.p.t)
            inside = d < target * FILTER_KEEP
            x[inside] += (target - d[inside])[:, None] * n[inside]
            moved += int(inside.sum())
        return int(self.p.comm.allreduce(moved, op=MPI.SUM))


class ContactOutputs(PointPart):
    """The ``steps.csv`` columns: the force of the obstacles on the body and the smallest gap."""

    def __init__(self, points: ContactPoints, energies: Sequence[PointTerm]):
        self.p, self.energies = points, tuple(energies)

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """No energy."""
        return {}

    def add_gradient(self, x: np.ndarray, g: np.ndarray) -> None:
        """No energy."""

    def force(self, x: np.ndarray) -> np.ndarray:
        """``-sum_i d(B + D)/dx_i`` (reduced)."""
        g = np.zeros_like(x)
        for term in self.energies:
            term.add_gradient(x, g)
        local = -g.sum(axis=0) if len(x) else np.zeros(3)
        return np.asarray(self.p.comm.allreduce(local, op=MPI.SUM))

    def min_distance(self, x: np.ndarray) -> float:
        """The smallest gap of any point to any obstacle (reduced)."""
        local = math.inf
        for ob in self.p.obstacles:
            if len(x):
                local = min(local, float(ob.distance(x, self.p.t)[0].min()))
        return float(self.p.comm.allreduce(local, op=MPI.MIN))

    def columns(self, x: np.ndarray) -> dict[str, float]:
        """:data:`CONTACT_COLUMNS` of the positions ``x``."""
        barrier = sum(t.terms(x).get("contact", 0.0) for t in self.energies)
        values = [*self.force(x), self.min_distance(x), barrier]
        return {name: float(v) + 0.0 for name, v in zip(CONTACT_COLUMNS, values, strict=True)}

    def column_names(self) -> list[str]:
        """:data:`CONTACT_COLUMNS`."""
        return list(CONTACT_COLUMNS)


def contact_parts(points: ContactPoints) -> list[PointTerm]:
    """The parts a set of points needs, in this order: barrier, friction, filter, outputs.

    Friction only where some obstacle has a friction coefficient.
    """
    energies: list[PointTerm] = [Barrier(points)]
    if any(ob.friction > 0 for ob in points.obstacles):
        energies.append(Friction(points))
    return [*energies, ContactFilter(points), ContactOutputs(points, energies)]
