"""Contact of the mesh's boundary surface with itself: bodies touching each other and themselves.

The surface is every boundary triangle of the mesh, with its edges and vertices (on P2 the
linear proxy through the facets' six nodes, four triangles a facet; the mass-spring network's
boundary triangles: :mod:`solver.contact.boundary`); the IPC Toolkit (``ipctk``) finds the
pairs of surface primitives closer than ``d_hat`` that share no vertex (point-triangle,
edge-edge), and gives the barrier, its gradient and its Hessian:

    B_s(x) = kappa_s sum_k w_k b(d_k^2) / d_hat^3,   b(y) = -(y - d_hat^2)^2 ln(y / d_hat^2),

``w_k`` the pair's area weight (``use_area_weighting``), ``d_k`` its distance, ``b`` the IPC
barrier in squared distances (``ipctk.BarrierPotential`` with its physical scaling ``1/d_hat^3``,
so that ``kappa_s`` is a pressure); ``kappa_s = kappa d_hat`` with the obstacles' ``kappa``
(``[contact] stiffness``, default ``E / d_hat``), so the default is ``kappa_s = E``. The step
filter is the Toolkit's continuous collision detection over the whole step (``AdditiveCCD``,
which keeps a fraction of every gap): no trial state of the line search ever intersects.

In parallel the surface's triangles are gathered on every rank once (in the global numbering
of the vertex dofs), and each evaluation gathers the surface positions (one ``Allreduce`` of
``3 n_s`` numbers). Each rank then computes only the pairs of the vertices and edges it owns,
on the triangles within their reach (:mod:`solver.contact.band`): the ranks' barriers add up
to the serial one; their gradients are summed (one ``Allreduce``), and their Hessians' rows
are sent to the rows' owners. The entries of the pairs that may come within ``d_hat`` during
a step are added to the matrix before its solve (:mod:`solver.contact.pattern`), so its
pattern stays fixed while the solver works.
"""

from __future__ import annotations

import contextlib
import math
import sys
import time
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any, Protocol, TypeVar

from mpi4py import MPI

import numpy as np
import scipy.sparse

from solver.contact.band import Band, Bands, Shares, every_pair
from solver.contact.obstacles import MeshObstacle
from solver.physics.terms import EnergyTerm, Report, Step

__all__ = ["DISTANCE_RANGE", "EXACT_NEAR", "FORCE_COLUMNS", "MAX_PIECES", "MAX_TURN",
           "Pattern", "SurfaceContact", "SurfaceDofs", "SurfaceIntersects", "one_thread"]

X = TypeVar("X")
H = TypeVar("H")
X_in = TypeVar("X_in", contravariant=True)
H_in = TypeVar("H_in", contravariant=True)

DISTANCE_RANGE = 2.0
"""``min_distance`` looks for pairs within this many ``d_hat`` (beyond: ``inf``)."""

MAX_TURN = math.pi / 8
"""The largest turn of an obstacle over one piece of a step's checked path (radians)."""

MAX_PIECES = 4096
"""The most pieces a step's path is checked in (a faster turn is cut back to fit)."""

EXACT_NEAR = 0.1
"""An iterate that moved less than this many ``d_hat`` since the last Hessian gets the exact one."""

FORCE_COLUMNS = ("contact_force_x", "contact_force_y", "contact_force_z")
"""The obstacles' force on the body (the points' contact reports the same columns)."""


@contextlib.contextmanager
def one_thread() -> Iterator[None]:
    """The IPC Toolkit on one thread within the block (a run); its count as found after it.

    The count is process-wide (TBB's). One thread per rank: ranks under ``mpirun`` share the
    cores, and a run finds the same pairs in the same order every time. Nothing to do where
    ``ipctk`` was never imported (no surface contact).
    """
    ipctk = sys.modules.get("ipctk")
    if ipctk is None:
        yield
        return
    before = ipctk.get_num_threads()
    ipctk.set_num_threads(1)
    try:
        yield
    finally:
        ipctk.set_num_threads(before)


def _near(last: np.ndarray | None, V: np.ndarray, d_hat: float, comm: MPI.Comm) -> bool:
    """Whether the iterate ``V`` moved less than :data:`EXACT_NEAR` ``d_hat`` since ``last``.

    Then the pairs' Hessians are exact; else each is projected to be positive semi-definite
    (IPC's ``CLAMP``). Projected throughout, the curved surfaces' negative curvature was lost
    and Newton converged linearly through an impact (21 iterations a step on the demo
    collision); exact throughout, the first steps from a pressed start went astray (51 where
    projected took 13, ``make surface``'s plates).
    """
    moved = np.inf if last is None or last.shape != V.shape else float(np.abs(V - last).max())
    return bool(comm.allreduce(moved, op=MPI.MAX) < EXACT_NEAR * d_hat)


class Clock:
    """Seconds of the contact's work by part, summed over a run (``summary.json`` ``wall_s_parts``).

    ``gather``: the surface positions from the dofs (an ``Allreduce`` under ``mpirun``);
    ``pairs``: the rank's band and the Toolkit's pairs on it within ``d_hat``; ``barrier``: the
    barrier, its gradient and Hessian; ``communication``: the ranks' gradients summed and their
    Hessians' rows sent to the rows' owners; ``assembly``: the rows added to the vector and the
    matrix; ``reserve``: each step's pattern (:mod:`.pattern`); ``ccd``: the collision-free
    step fractions.
    """

    PARTS = ("gather", "pairs", "barrier", "communication", "assembly", "reserve", "ccd")

    def __init__(self) -> None:
        self.seconds = dict.fromkeys(self.PARTS, 0.0)

    @contextlib.contextmanager
    def __call__(self, part: str) -> Iterator[None]:
        """Time the block as ``part``."""
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[part] += time.perf_counter() - t0

    @property
    def total(self) -> float:
        """Every part's seconds."""
        return sum(self.seconds.values())


class Pattern(Protocol[H_in]):
    """The reservation of a step's pairs in a model's matrix (:class:`.pattern.StepPattern`)."""

    def begin(self, states: list[np.ndarray] | None) -> None:
        """The step's states (start, midpoint, predictor) whose pairs are reserved."""
        ...

    def reserve(self, H: H_in) -> None:
        """Add the reserved entries to ``H``, as zeros."""
        ...


class SurfaceDofs(Protocol[X_in, H_in]):
    """A model's boundary surface and its dofs, as the surface contact sees them.

    The FEM's :class:`solver.contact.boundary.Surface` (PETSc Vec and Mat, gathered on every
    rank) and the spring network's :class:`solver.physics.spring_terms.SpringSurface` (NumPy
    arrays, a :class:`solver.physics.spring_terms.SparseSum`) are the two.
    """

    X: np.ndarray
    """The surface vertices' reference positions ``(n_s, 3)``."""
    faces: np.ndarray
    vertices: np.ndarray
    free: np.ndarray
    """Per surface vertex and component, 1 for a free dof and 0 for a constrained one."""
    face_labels: np.ndarray

    @property
    def comm(self) -> MPI.Comm:
        """The model's communicator (the surface is whole on each of its ranks)."""
        ...

    def displacement(self, x: X_in) -> np.ndarray:
        """The surface vertices' displacements ``(n_s, 3)`` in the model's vector ``x``."""
        ...

    def add_rows(self, values: np.ndarray, g: X_in) -> None:
        """Add the surface rows ``values`` (``3 n_s``, free components) to ``g``."""
        ...

    def add_matrix(self, hess: scipy.sparse.csr_matrix, free: np.ndarray, H: H_in) -> None:
        """Add a collision-mesh matrix's free rows and columns to ``H`` (any rank's rows)."""
        ...

    def finish(self, H: H_in) -> None:
        """``H`` after the additions (assembled)."""
        ...

    def step_pattern(self, ipc: ModuleType, bands: Bands, free: np.ndarray,
                     distance: float) -> Pattern[H_in]:
        """The reservation of each step's pairs within ``distance`` in the model's matrix."""
        ...


class SurfaceIntersects(ValueError):
    """The surface intersects itself (at the start, or a surface brought by a user)."""


class SurfaceContact(EnergyTerm[X, H]):
    """The barrier ``B_s`` between surface primitives, its CCD filter and its columns.

    Without ``obstacle`` the pairs are the body surface's with itself (``[contact] self``);
    with a :class:`solver.contact.obstacles.MeshObstacle` they are those between the body surface
    and the obstacle's triangles (appended to the collision mesh, placed at the step's times;
    ipctk's patch filter keeps the body's and the obstacle's own pairs out).

    Args:
        surface: the model's surface (:class:`SurfaceDofs`: the FEM's or the network's).
        d_hat: the activation distance (m).
        kappa: ``kappa_s`` (Pa).
        obstacle: ``(index, obstacle)`` of a mesh obstacle.
        info: the settings as ``summary.json`` reports them (with ``distance``, ``stiffness``).
    """

    limits_steps = True
    can_be_infinite = True

    def __init__(self, surface: SurfaceDofs[X, H], d_hat: float, kappa: float,
                 obstacle: tuple[int, MeshObstacle] | None = None, info: Report | None = None):
        import ipctk  # (on one thread while a run evaluates it: one_thread)

        self.ipc, self.s, self.d_hat, self.kappa = ipctk, surface, d_hat, kappa
        self.obstacle, self.t, self.t0 = obstacle, 0.0, 0.0
        X, faces, n_o = surface.X, surface.faces, 0
        if obstacle is not None:
            self._P, tris = obstacle[1].surface()
            n_o = len(self._P)
            X = np.vstack([X, self._P])
            faces = np.vstack([faces, tris + len(surface.X)])
        faces = np.asfortranarray(faces.astype(np.int32))
        self.mesh = ipctk.CollisionMesh(np.asfortranarray(X), ipctk.edges(faces), faces)
        patches = None
        if obstacle is not None:
            patches = np.r_[np.zeros(len(surface.X)), np.ones(n_o)].astype(np.int32)
            self.mesh.can_collide = ipctk.make_vertex_patches_filter(patches)
        self.bands = Bands(ipctk, self.mesh, surface.comm, patches)
        self.clock = Clock()
        self.shares = Shares(surface.comm, 3 * len(X), self.clock)
        self.name = "self_contact" if obstacle is None else f"obstacle_{obstacle[0]}_contact"
        self.barrier = ipctk.BarrierPotential(d_hat, kappa, True)
        self.ccd = ipctk.AdditiveCCD()
        self._cache: tuple[bytes, tuple[Band, Any]] | None = None
        self._most = (0, 0)  # pairs and band vertices of this rank at a step's end
        self._per_rank: list[tuple[int, int]] = []
        self._free = np.r_[surface.free.ravel(), np.zeros(3 * n_o)]
        self._n = 3 * len(surface.X)
        self.pattern = surface.step_pattern(ipctk, self.bands, self._free, DISTANCE_RANGE * d_hat)
        self._last_hessian: np.ndarray | None = None
        self.info: Report = dict(info or {})
        """The settings as ``summary.json`` reports them."""

    def begin_step(self, step: Step[X]) -> None:
        """The obstacle at ``t`` (``t - h`` at the start); start, predictor, midpoint kept."""
        self.t, self.t0 = step.t, step.t - step.h
        self._last_hessian = None
        self.bands.renew()
        if step.u_start is None or step.predictor is None:
            self.pattern.begin(None)
            return
        V0, V1 = self.positions(step.u_start, self.t0), self.positions(step.predictor)
        self.pattern.begin([V0, np.asfortranarray(0.5 * (V0 + V1)), V1])

    def positions(self, x: X, t: float | None = None) -> np.ndarray:
        """The collision mesh's current positions (Fortran order, as ipctk wants them)."""
        with self.clock("gather"):
            V = self.s.X + self.s.displacement(x)
        if self.obstacle is not None:
            V = np.vstack([V, self.obstacle[1].positions(self._P, self.t if t is None else t)])
        return np.asfortranarray(V)

    def collisions(self, V: np.ndarray, d_hat: float | None = None) -> tuple[Band, Any]:
        """This rank's band and its pairs closer than ``d_hat`` at ``V`` (the last set kept)."""
        d = self.d_hat if d_hat is None else d_hat
        key = V.tobytes() + np.float64(d).tobytes()
        if self._cache is None or self._cache[0] != key:
            c = self.ipc.NormalCollisions()
            c.use_area_weighting = True
            with self.clock("pairs"):
                band = self.bands.band(V, d)
                c.build(band.mesh, band.at(V), d)
            self._cache = (key, (band, c))
        return self._cache[1]

    def terms(self, x: X) -> dict[str, float]:
        """``{name: B_s(x)}``."""
        V = self.positions(x)
        band, c = self.collisions(V)
        with self.clock("barrier"):
            value = float(self.barrier(c, band.mesh, band.at(V)))
        return {self.name: self.shares.total(value)}

    def gradient(self, V: np.ndarray) -> np.ndarray:
        """``dB_s/dV`` over the whole collision mesh (``3 n``), the ranks' shares summed."""
        band, c = self.collisions(V)
        with self.clock("barrier"):
            grad = np.asarray(self.barrier.gradient(c, band.mesh, band.at(V)))
        return self.shares.rows(band, grad)

    def add_gradient(self, x: X, g: X) -> None:
        """``g += dB_s/dx`` at the owned surface vertices (free components)."""
        grad = self.gradient(self.positions(x))
        self.bands.observe(grad)
        self.add_rows(grad, g)

    def add_rows(self, grad: np.ndarray, g: X) -> None:
        """Add the body's rows of a collision-mesh gradient to ``g`` (owned, free entries)."""
        with self.clock("assembly"):
            self.s.add_rows(grad[: self._n], g)

    def add_hessian(self, x: X, H: H) -> None:
        """``H += d2B_s/dx2`` (each pair's projected, or exact: :func:`_near`), rows to owners."""
        V = self.positions(x)
        band, c = self.collisions(V)
        self.reserve(H)  # (before the run's first Jacobian it could not)
        if self.shares.anywhere(len(c) > 0):
            near = _near(self._last_hessian, V, self.d_hat, self.s.comm)
            self._last_hessian = V
            method = self.ipc.PSDProjectionMethod
            with self.clock("barrier"):
                hess = self.barrier.hessian(c, band.mesh, band.at(V),
                                            method.NONE if near else method.CLAMP)
            self.insert(band.matrix(hess), H)
        with self.clock("assembly"):
            self.s.finish(H)

    def insert(self, hess: scipy.sparse.csr_matrix, H: H) -> None:
        """Add the free rows and free columns of ``hess`` (any rank's rows) to ``H``."""
        with self.clock("assembly"):
            self.s.add_matrix(hess, self._free, H)

    def reserve(self, H: H) -> None:
        """The pairs within the step's reach in ``H``, as zeros (:class:`.pattern.StepPattern`)."""
        with self.clock("reserve"):
            self.pattern.reserve(H)

    def _step(self, V0: np.ndarray, V1: np.ndarray) -> float:
        with self.clock("ccd"):
            band = self.bands.band(V0, 0.0, V1, kind="path")
            alpha = float(self.ipc.compute_collision_free_stepsize(
                band.mesh, band.at(V0), band.at(V1), 0.0, None, self.ccd))
            return min(1.0, float(self.s.comm.allreduce(alpha, op=MPI.MIN)))

    def max_step(self, x: X, dx: X) -> float:
        """The largest fraction of ``dx`` whose whole path is intersection-free (CCD)."""
        V0 = self.positions(x)
        V1 = V0.copy()
        with self.clock("gather"):
            V1[: len(self.s.X)] += self.s.displacement(dx)
        return self._step(V0, np.asfortranarray(V1))

    def start_fraction(self, u: X, dx: X) -> float:
        """:meth:`max_step` from the start ``u`` to the first guess ``u + dx`` (:class:`_Path`)."""
        ob = None if self.obstacle is None else self.obstacle[1]
        path = _Path(ob, self._P if ob is not None else None, self.t0, self.t)
        return path.free_fraction(self._step, self.s.X + self.s.displacement(u),
                                  self.s.displacement(dx))

    def force(self, x: X, grad: np.ndarray | None = None) -> np.ndarray:
        """The force of the obstacle on the body: ``sum`` of ``dB/dx`` over its vertices."""
        if grad is None:
            grad = self.gradient(self.positions(x))
        return grad[self._n:].reshape(-1, 3).sum(axis=0)

    def columns(self, x: X) -> dict[str, float]:
        """The smallest gap, the barrier energy; active pairs, or the obstacle's force."""
        V, comm = self.positions(x), self.s.comm
        band, near = self.collisions(V, DISTANCE_RANGE * self.d_hat)
        gap = near.compute_minimum_distance(band.mesh, band.at(V)) if len(near) else math.inf
        gap = math.sqrt(comm.allreduce(gap, op=MPI.MIN))
        out = {"min_distance": gap, "contact_energy": self.terms(x)[self.name]}
        if self.obstacle is None:
            band, c = self.collisions(V)
            out["self_contacts"] = float(self.bands.count(band, every_pair(c)))
            if len(c):  # (a band before any pair may be wide: nothing to share yet)
                self._most = (max(self._most[0], len(c)), max(self._most[1], len(band.ids)))
        else:
            out.update(zip(FORCE_COLUMNS, map(float, self.force(x)), strict=True))
        self._per_rank = comm.allgather(self._most)
        return comm.bcast(out, root=0)

    def column_names(self) -> list[str]:
        """``min_distance``, ``contact_energy`` and ``self_contacts`` or the force."""
        extra = ["self_contacts"] if self.obstacle is None else list(FORCE_COLUMNS)
        return ["min_distance", "contact_energy", *extra]

    def summary(self) -> Report | None:
        """``{"self_contact": settings}``, or an obstacle's ``{"contact": settings}``."""
        if self.obstacle is not None:
            return {"contact": {**self.info, "surface_stiffness": self.kappa}}
        return {"self_contact": {**self.info, "distance": self.d_hat, "stiffness": self.kappa,
                                 "surface_vertices": len(self.s.vertices),
                                 "surface_triangles": len(self.s.faces),
                                 "pairs_per_rank": [p for p, _ in self._per_rank],
                                 "surface_vertices_per_rank": [v for _, v in self._per_rank],
                                 "wall_s": self.clock.total,
                                 "wall_s_parts": dict(self.clock.seconds)}}


class _Path:
    """The path of a step from ``t0`` to ``t``: the body along its move, the obstacle in time."""

    def __init__(self, obstacle: MeshObstacle | None, points: np.ndarray | None, t0: float,
                 t: float):
        self.obstacle, self.points, self.t0, self.t = obstacle, points, t0, t

    def free_fraction(self, step: Callable[[np.ndarray, np.ndarray], float], body0: np.ndarray,
                      move: np.ndarray) -> float:
        """The fraction of the step free along the path (``step``: one straight piece's).

        The predictor may carry a surface through another one within one step; a moving
        obstacle goes from its place at the step's start to its place at the end. A turning
        obstacle's path is no straight line: it is cut into pieces of at most
        :data:`MAX_TURN` each (a full turn per step would otherwise look like no motion),
        each piece checked in turn.
        """
        for a, b in self.pieces():
            alpha = step(self.at(body0 + a * move, a), self.at(body0 + b * move, b))
            if alpha < 1.0:
                return a + alpha * (b - a)
        return 1.0

    def pieces(self) -> list[tuple[float, float]]:
        """``(a, b)`` fractions of the step, each turning the obstacle by at most MAX_TURN."""
        turn = 0.0
        if self.obstacle is not None and self.obstacle.rotation is not None:
            turn = abs(self.obstacle.rotation[2]) * (self.t - self.t0)
        n = max(1, min(MAX_PIECES, math.ceil(turn / MAX_TURN)))
        return [(j / n, (j + 1) / n) for j in range(n)]

    def at(self, body: np.ndarray, s: float) -> np.ndarray:
        """The collision mesh's positions: the body's vertices ``body``, the obstacle at ``s``."""
        if self.obstacle is None or self.points is None:
            return np.asfortranarray(body)
        t = self.t0 + s * (self.t - self.t0)
        return np.asfortranarray(np.vstack([body, self.obstacle.positions(self.points, t)]))
