"""Contact with rigid obstacles (:mod:`solver.obstacles`): IPC barrier, lagged friction, filter.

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
stand at the step's end time. :class:`FemContact` is the FEM's :class:`solver.terms.Term`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from mpi4py import MPI

import numpy as np

from solver.obstacles import Obstacle, describe
from solver.terms import EnergyTerm, Step

__all__ = [
    "CONTACT_COLUMNS",
    "DEFAULT_DISTANCE_FRACTION",
    "FILTER_KEEP",
    "PUSH_OUT",
    "ContactSettings",
    "FemContact",
    "PointContact",
    "StartsInside",
    "barrier",
    "contact_problems",
    "mollifier",
    "settings_for",
    "surface_weights",
]

FILTER_KEEP = 0.1
"""The fraction of a contact point's gap that every trial step keeps."""

DEFAULT_DISTANCE_FRACTION = 1e-3
"""``d_hat`` when the scene gives none: this fraction of the bounding-box diagonal."""

CONTACT_COLUMNS = ("contact_force_x", "contact_force_y", "contact_force_z", "min_distance")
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

    ``d_hat`` defaults to :data:`DEFAULT_DISTANCE_FRACTION` of the box's diagonal and the
    stiffness to ``E / d_hat`` (``youngs_modulus``: the body's small-strain ``E``). Returns the
    settings and their part of ``summary.json`` (without the number of contact points).
    """
    d_hat = spec.distance or DEFAULT_DISTANCE_FRACTION * float(np.linalg.norm(box[1] - box[0]))
    rule = "scene" if spec.stiffness > 0 else "E / d_hat"
    kappa = spec.stiffness if spec.stiffness > 0 else youngs_modulus / d_hat
    settings = ContactSettings(float(d_hat), float(kappa), float(spec.friction_velocity))
    info = {**settings.to_dict(rule), "groups": list(spec.groups) or "the whole boundary",
            "obstacles": [describe(ob) for ob in obstacles],
            "body_box": np.asarray(box).tolist()}
    return settings, info


class StartsInside(ValueError):
    """A contact point lies inside an obstacle at the start of the run."""


# -- the contact of a set of points -----------------------------------------------------------


class PointContact:
    """Barrier, friction and step filter of weighted points against rigid obstacles.

    Value, gradient (``(n, 3)``) and Hessian blocks (``(n, 3, 3)``, positive semi-definite)
    of ``B + D`` for the points this process owns; sums, minima and forces are reduced over
    ``comm`` (each point is owned by one process).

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
        n = len(self.X)
        self._lagged = [(np.zeros(n), np.zeros((n, 3, 3)), np.zeros((n, 3)))
                        for _ in self.obstacles]
        self.points = int(comm.allreduce(n, op=MPI.SUM))

    # -- per step -----------------------------------------------------------------------------

    def begin_step(self, t: float, h: float, x_start: np.ndarray) -> None:
        """Fix the step ending at ``t`` (size ``h``): friction lagged at ``x_start``, ``t - h``."""
        self.t, self.h = t, h
        s = self.settings
        self._lagged = []
        for ob in self.obstacles:
            d, n, _ = ob.distance(x_start, t - h)
            _, b1, _ = barrier(np.maximum(d, 1e-300), s.distance)
            lam = -s.stiffness * self.A * b1 if ob.friction > 0 else np.zeros(len(d))
            P = np.eye(3)[None] - n[:, :, None] * n[:, None, :]
            self._lagged.append((lam, P, x_start - h * np.asarray(ob.velocity)))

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

    # -- the energy ---------------------------------------------------------------------------

    def _local_terms(self, x: np.ndarray) -> tuple[float, float]:
        s, barrier_sum, friction_sum = self.settings, 0.0, 0.0
        for ob, (lam, P, base) in zip(self.obstacles, self._lagged, strict=True):
            d, _, _ = ob.distance(x, self.t)
            b, _, _ = barrier(d, s.distance)
            barrier_sum += float(s.stiffness * self.A @ b) if len(b) else 0.0
            if ob.friction > 0:
                y = np.linalg.norm(np.einsum("nij,nj->ni", P, x - base), axis=1)
                f0, _, _ = mollifier(y, s.friction_velocity * self.h)
                friction_sum += float(ob.friction * lam @ f0)
        return barrier_sum, friction_sum

    def terms(self, x: np.ndarray) -> dict[str, float]:
        """Return ``{"contact": B(x), "friction": D(x)}`` (reduced; ``+inf`` inside)."""
        local = self._local_terms(x)
        total = self.comm.allreduce(np.array(local), op=MPI.SUM)
        out = {"contact": float(total[0])}
        if any(ob.friction > 0 for ob in self.obstacles):
            out["friction"] = float(total[1])
        return out

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Return ``d(B + D)/dx`` at the local points, shape ``(n, 3)``."""
        s, g = self.settings, np.zeros_like(x)
        for ob, (lam, P, base) in zip(self.obstacles, self._lagged, strict=True):
            d, n, _ = ob.distance(x, self.t)
            _, b1, _ = barrier(d, s.distance)
            g += (s.stiffness * self.A * b1)[:, None] * n
            if ob.friction > 0:
                w = np.einsum("nij,nj->ni", P, x - base)
                _, f1y, _ = mollifier(np.linalg.norm(w, axis=1), s.friction_velocity * self.h)
                g += (ob.friction * lam * f1y)[:, None] * w
        return g

    def hessian(self, x: np.ndarray) -> np.ndarray:
        """Return the 3x3 blocks of the (projected, PSD) Hessian of ``B + D``, ``(n, 3, 3)``.

        Barrier: ``kappa A b'' n n^T`` (the sphere's ``kappa A b' (I - n n^T) / rho`` is
        negative and dropped, IPC's projection). Friction: ``mu lambda P (f1/y I +
        (f1' y - f1)/y^3 w w^T) P`` with ``w = P (x - x^n - v h)``, positive semi-definite.
        """
        s, H = self.settings, np.zeros((len(x), 3, 3))
        for ob, (lam, P, base) in zip(self.obstacles, self._lagged, strict=True):
            d, n, _ = ob.distance(x, self.t)
            _, _, b2 = barrier(d, s.distance)
            H += (s.stiffness * self.A * b2)[:, None, None] * n[:, :, None] * n[:, None, :]
            if ob.friction > 0:
                w = np.einsum("nij,nj->ni", P, x - base)
                _, f1y, f2 = mollifier(np.linalg.norm(w, axis=1), s.friction_velocity * self.h)
                c = ob.friction * lam
                H += (c * f1y)[:, None, None] * P + (c * f2)[:, None, None] * (
                    w[:, :, None] * w[:, None, :])
        return H

    # -- the step filter and the start ----------------------------------------------------------

    def max_fraction(self, x: np.ndarray, dx: np.ndarray) -> float:
        """The largest ``a <= 1`` with ``d(x + a' dx) >= FILTER_KEEP d(x)`` for all ``a' <= a``."""
        local = 1.0
        for ob in self.obstacles:
            if len(x):
                local = min(local, float(ob.fraction(x, dx, self.t, FILTER_KEEP).min()))
        return float(self.comm.allreduce(local, op=MPI.MIN))

    def pushed_out(self, x: np.ndarray) -> tuple[np.ndarray, int]:
        """A copy of ``x`` with every point inside an obstacle moved to ``PUSH_OUT * d_hat``.

        For the first iterate of a step whose obstacles moved into the body. Returns the new
        positions and the number of points moved (reduced).
        """
        x, moved = x.copy(), 0
        target = PUSH_OUT * self.settings.distance
        for ob in self.obstacles:
            d, n, _ = ob.distance(x, self.t)
            inside = d < target * FILTER_KEEP
            x[inside] += (target - d[inside])[:, None] * n[inside]
            moved += int(inside.sum())
        return x, int(self.comm.allreduce(moved, op=MPI.SUM))

    # -- outputs --------------------------------------------------------------------------------

    def force(self, x: np.ndarray) -> np.ndarray:
        """The total force of the obstacles on the body, ``-sum_i d(B + D)/dx_i`` (reduced)."""
        local = -self.gradient(x).sum(axis=0) if len(x) else np.zeros(3)
        return np.asarray(self.comm.allreduce(local, op=MPI.SUM))

    def min_distance(self, x: np.ndarray) -> float:
        """The smallest gap of any point to any obstacle (reduced)."""
        local = math.inf
        for ob in self.obstacles:
            if len(x):
                local = min(local, float(ob.distance(x, self.t)[0].min()))
        return float(self.comm.allreduce(local, op=MPI.MIN))

    def columns(self, x: np.ndarray) -> dict[str, float]:
        """The ``steps.csv`` columns of the state ``x``."""
        values = [*self.force(x), self.min_distance(x)]
        return {name: float(v) + 0.0 for name, v in zip(CONTACT_COLUMNS, values, strict=True)}


# -- the FEM term -----------------------------------------------------------------------------


def surface_weights(V: Any, mesh_data: Any, groups: Sequence[str]) -> np.ndarray:
    """The area ``A_i`` of each owned dof node of ``V`` on the contact surface (0 elsewhere).

    The diagonal of the surface mass ``int phi_i phi_j ds`` over the groups (the whole
    boundary if none), scaled to the surface's area (HRZ lumping: positive for P2, the row
    sums for P1).
    """
    import dolfinx.fem
    import dolfinx.fem.petsc
    import ufl

    mesh = mesh_data.mesh
    if groups:
        ds = ufl.Measure("ds", domain=mesh, subdomain_data=mesh_data.facet_tags)
        tags = []
        for group in groups:
            mesh_data.facets(group)  # a MeshError naming the groups if missing
            tags.append(mesh_data.groups[group][1])
        measure = ds(tuple(tags))
    else:
        measure = ufl.Measure("ds", domain=mesh)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    M = dolfinx.fem.petsc.assemble_matrix(dolfinx.fem.form(ufl.inner(u, v) * measure))
    M.assemble()
    diagonal = M.getDiagonal().getArray(readonly=True).reshape(-1, 3)[:, 0].copy()
    M.destroy()
    one = dolfinx.fem.Constant(mesh, np.float64(1.0))
    area = mesh.comm.allreduce(dolfinx.fem.assemble_scalar(dolfinx.fem.form(one * measure)),
                               op=MPI.SUM)
    total = mesh.comm.allreduce(diagonal.sum(), op=MPI.SUM)
    return diagonal * (area / total) if total > 0 else diagonal


def contact_problems(mesh_data: Any, obstacles: Sequence[Obstacle],
                     groups: Sequence[str]) -> list[str]:
    """The problems of a scene's contact on its mesh: unknown groups, a start inside.

    For ``validate``: the P1 contact points are checked as a run checks them.
    """
    from solver import _compat

    V = _compat.vector_function_space(mesh_data.mesh, "Lagrange", 1)
    try:
        weights = surface_weights(V, mesh_data, groups)
    except ValueError as err:  # solver.meshes.MeshError, naming the groups
        return [f"contact.groups: {err}"]
    settings = ContactSettings(1.0, 1.0, 1.0)
    term = FemContact(V, weights, obstacles, settings, np.zeros(0, dtype=np.int32))
    try:
        term.points.check_outside(term.points.X)
    except StartsInside as err:
        return [str(err)]
    return []


class FemContact(EnergyTerm):
    """The contact term of a FEM problem: :class:`PointContact` on the owned surface nodes.

    A :class:`solver.terms.Term` on the problem's PETSc vectors: undefined inside the
    obstacles (``repair`` pushes a first iterate out), a step filter, and the ``steps.csv``
    columns :data:`CONTACT_COLUMNS`; the constrained components of a contact point take no contact
    force (their rows stay Dirichlet rows).

    Args:
        V: the displacement space.
        weights: :func:`surface_weights`.
        obstacles: the obstacles.
        settings: the contact settings.
        constrained_dofs: local indices of the constrained dofs (owned, blocked numbering).
    """

    def __init__(self, V: Any, weights: np.ndarray, obstacles: Sequence[Obstacle],
                 settings: ContactSettings, constrained_dofs: np.ndarray):
        n_owned = V.dofmap.index_map.size_local
        self.nodes = np.flatnonzero(weights[:n_owned] > 0).astype(np.int32)
        X = V.tabulate_dof_coordinates()[:n_owned][self.nodes]
        free = np.ones(3 * n_owned, dtype=bool)
        free[constrained_dofs] = False
        self.free = free.reshape(-1, 3)[self.nodes].astype(float)
        self.points = PointContact(X, weights[self.nodes], obstacles, settings, V.mesh.comm)
        self.seconds = 0.0
        """Wall time spent in the contact's values, gradients and Hessians."""

    def positions(self, x: Any) -> np.ndarray:
        """The current positions ``X + u`` of the contact points of the displacement ``x``."""
        return self.points.X + x.getArray(readonly=True).reshape(-1, 3)[self.nodes]

    can_be_infinite = True
    limits_steps = True

    def begin_step(self, step: Step) -> None:
        """:meth:`PointContact.begin_step` at the step's start displacement."""
        if step.u_start is not None:
            self.points.begin_step(step.t, step.h, self.positions(step.u_start))

    def terms(self, x: Any) -> dict[str, float]:
        """``{"contact": B, "friction": D}``."""
        t0 = time.perf_counter()
        out = self.points.terms(self.positions(x))
        self.seconds += time.perf_counter() - t0
        return out

    def add_gradient(self, x: Any, b: Any) -> None:
        """Add ``d(B + D)/dx`` to the free components of the owned entries of ``b``."""
        t0 = time.perf_counter()
        rows = b.getArray().reshape(-1, 3)
        rows[self.nodes] += self.points.gradient(self.positions(x)) * self.free
        self.seconds += time.perf_counter() - t0

    def add_hessian(self, x: Any, J: Any) -> None:
        """Add the 3x3 blocks of the contact Hessian (free components only) and assemble."""
        from petsc4py import PETSc

        t0 = time.perf_counter()
        H = self.points.hessian(self.positions(x)) * (self.free[:, :, None] * self.free[:, None, :])
        active = np.flatnonzero(np.abs(H).sum(axis=(1, 2)) > 0)
        if len(active):
            idx = self.nodes[active].astype(PETSc.IntType)[:, None]
            J.setValuesBlockedLocalRCV(idx, idx, H[active].reshape(-1, 9),
                                       addv=PETSc.InsertMode.ADD_VALUES)
        J.assemble()
        self.seconds += time.perf_counter() - t0

    def max_step(self, x: Any, dx: Any) -> float:
        """:meth:`PointContact.max_fraction` of the direction ``dx``."""
        step = dx.getArray(readonly=True).reshape(-1, 3)[self.nodes]
        return self.points.max_fraction(self.positions(x), step)

    def repair(self, x: Any) -> int:
        """Move the free components of points inside an obstacle out; return how many moved."""
        from petsc4py import PETSc

        old = self.positions(x)
        new, moved = self.points.pushed_out(old)
        if moved:
            arr = x.getArray(readonly=True).copy()
            arr.reshape(-1, 3)[self.nodes] += (new - old) * self.free
            x.setArray(arr)
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        return moved

    def columns(self, x: Any) -> dict[str, float]:
        """The ``steps.csv`` contact columns of the displacement ``x``."""
        return self.points.columns(self.positions(x))

    def column_names(self) -> list[str]:
        """:data:`CONTACT_COLUMNS`."""
        return list(CONTACT_COLUMNS)
