"""The energy terms of the mass-spring model, on NumPy arrays (:class:`solver.physics.terms.Term`).

For the nodal displacement ``u`` (flat, ``3 n``) and positions ``x = X + u``:

* :class:`SpringTerm`: ``sum_s k_s/2 (|x_j - x_i| - l0_s)^2`` (:class:`SpringEnergy`);
* :class:`DashpotTerm`: the dashpots' dissipation potential (:class:`SpringDamping`);
* :class:`NodalInertia`: ``w/2 sum_i m_i |u_i - y_i|^2``;
* :class:`NodalLoad`: ``-s f . u``;
* :class:`NodalPoints`: the contact parts of :mod:`solver.contact.rigid` (barrier, friction, filter,
  outputs) at the contact nodes;
* :class:`SpringSurface`: the network's boundary as the surface of
  :class:`solver.contact.surface.SurfaceContact` (``[contact] self``).

Each is a :data:`NodalTerm`: gradients are added into a flat array, Hessians into a
:class:`SparseSum` (the ``3n x 3n`` matrix the model assembles, as the FEM's terms add into its
PETSc matrix).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

from mpi4py import MPI

import numpy as np
import scipy.sparse

from solver.contact.nodes import NodeContact
from solver.contact.rigid import ContactPoints, PointTerm
from solver.physics.terms import EnergyTerm, Report, Step, Term

if TYPE_CHECKING:
    from solver.contact.band import Bands

__all__ = ["DashpotTerm", "NetworkTerm", "NodalInertia", "NodalLoad", "NodalPoints", "NodalTerm",
           "SparseSum", "SpringDamping", "SpringEnergy", "SpringSurface", "SpringTerm", "Springs"]


class SparseSum:
    """A ``3n x 3n`` matrix assembled from its terms' entries (the spring model's Hessian).

    Terms add COO entries (:meth:`add_entries`) or a whole SciPy matrix (:meth:`add`);
    :meth:`tocsr` sums them, repeated entries added, in one CSR matrix.
    """

    def __init__(self, n3: int):
        self.shape = (n3, n3)
        self._rows: list[np.ndarray] = []
        self._cols: list[np.ndarray] = []
        self._values: list[np.ndarray] = []

    def add_entries(self, rows: np.ndarray, cols: np.ndarray, values: np.ndarray) -> None:
        """``H[rows[k], cols[k]] += values[k]``."""
        self._rows.append(np.asarray(rows).ravel())
        self._cols.append(np.asarray(cols).ravel())
        self._values.append(np.asarray(values, dtype=float).ravel())

    def add(self, A: scipy.sparse.spmatrix) -> None:
        """``H += A``."""
        coo = scipy.sparse.coo_matrix(A)
        self.add_entries(coo.row, coo.col, coo.data)

    def tocsr(self) -> scipy.sparse.csr_matrix:
        """The sum, as a CSR matrix."""
        if not self._values:
            return scipy.sparse.csr_matrix(self.shape)
        return scipy.sparse.csr_matrix(
            (np.concatenate(self._values),
             (np.concatenate(self._rows), np.concatenate(self._cols))), shape=self.shape)


NodalTerm = Term[np.ndarray, SparseSum]
"""A term of the spring network: on its flat displacement array, its Hessian into a
:class:`SparseSum`."""
NetworkTerm = EnergyTerm[np.ndarray, SparseSum]
"""The defaults of a :data:`NodalTerm` (a spring term's base class)."""


@dataclass
class Springs:
    """Spring ``s`` joins vertices ``i[s]`` and ``j[s]`` with rest length and stiffness."""

    i: np.ndarray
    j: np.ndarray
    rest: np.ndarray
    k: np.ndarray


class SpringEnergy:
    """Value, gradient and (clamped) Hessian of ``sum_s k_s/2 (|x_j - x_i| - l0_s)^2``."""

    def __init__(self, springs: Springs, n: int):
        self.s, self.n = springs, n
        i, j = springs.i, springs.j
        rows = np.stack([3 * i, 3 * i, 3 * j, 3 * j], axis=1)  # block (a, b) pattern
        cols = np.stack([3 * i, 3 * j, 3 * i, 3 * j], axis=1)
        r = (rows[:, :, None, None] + np.arange(3)[None, None, :, None]).repeat(3, axis=3)
        c = (cols[:, :, None, None] + np.arange(3)[None, None, None, :]).repeat(3, axis=2)
        self._rows, self._cols = r.ravel(), c.ravel()

    def _geometry(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d = x[self.s.j] - x[self.s.i]
        return d, np.linalg.norm(d, axis=1)

    def value(self, x: np.ndarray) -> float:
        """Return the spring energy at positions ``x`` (shape ``(n, 3)``)."""
        _, length = self._geometry(x)
        return float(0.5 * np.sum(self.s.k * (length - self.s.rest) ** 2))

    def gradient(self, x: np.ndarray) -> np.ndarray:
        """Return ``dE/dx``, shape ``(n, 3)``."""
        d, length = self._geometry(x)
        f = (self.s.k * (length - self.s.rest) / length)[:, None] * d
        g = np.zeros((self.n, 3))
        np.add.at(g, self.s.j, f)
        np.add.at(g, self.s.i, -f)
        return g

    def hessian(self, x: np.ndarray, clamp: bool = True) -> scipy.sparse.csr_matrix:
        """Return ``d2E/dx2`` (``3n x 3n``); ``clamp`` drops the negative compressive part."""
        d, length = self._geometry(x)
        nn = d[:, :, None] * d[:, None, :] / (length**2)[:, None, None]
        t = 1.0 - self.s.rest / length
        if clamp:
            t = np.maximum(t, 0.0)
        B = self.s.k[:, None, None] * (t[:, None, None] * (np.eye(3) - nn) + nn)
        blocks = np.stack([B, -B, -B, B], axis=1)
        n3 = 3 * self.n
        return scipy.sparse.coo_matrix((blocks.ravel(), (self._rows, self._cols)),
                                       shape=(n3, n3)).tocsr()


class SpringDamping:
    """Dashpots along the springs: the force ``-c (n . dv) n`` on the relative velocity.

    In an implicit step of size ``h`` from the positions ``x_n`` it is the Rayleigh
    dissipation potential ``D(x) = c/(2h) sum_s (n_s . (d_s(x) - d_s(x_n)))^2`` with the spring
    vector ``d_s = x_j - x_i`` and its direction ``n_s`` at ``x_n`` (added to ``g``; convex).
    """

    def __init__(self, energy: SpringEnergy, c: float):
        self.energy, self.c = energy, c
        self.d0 = np.zeros((len(energy.s.k), 3))
        self.n0 = np.zeros_like(self.d0)

    def begin(self, x: np.ndarray) -> None:
        """Freeze the spring vectors and directions of the step's start ``x``."""
        self.d0, _ = self.energy._geometry(x)
        self.n0 = self.d0 / np.linalg.norm(self.d0, axis=1)[:, None]

    def _rate(self, x: np.ndarray) -> np.ndarray:
        d, _ = self.energy._geometry(x)
        return np.einsum("si,si->s", self.n0, d - self.d0)

    def value(self, x: np.ndarray, h: float) -> float:
        """Return ``D(x)``."""
        return float(0.5 * self.c / h * np.sum(self._rate(x) ** 2))

    def gradient(self, x: np.ndarray, h: float) -> np.ndarray:
        """Return ``dD/dx``, shape ``(n, 3)``."""
        f = (self.c / h * self._rate(x))[:, None] * self.n0
        g = np.zeros((self.energy.n, 3))
        np.add.at(g, self.energy.s.j, f)
        np.add.at(g, self.energy.s.i, -f)
        return g

    def force(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Return the dashpot forces ``-c (n . (v_j - v_i)) n`` at ``x`` (explicit use)."""
        d, length = self.energy._geometry(x)
        n = d / length[:, None]
        s = self.energy.s
        r = self.c * np.einsum("si,si->s", n, v[s.j] - v[s.i])
        f = np.zeros((self.energy.n, 3))
        np.add.at(f, s.j, -r[:, None] * n)
        np.add.at(f, s.i, r[:, None] * n)
        return f

    def hessian(self, h: float) -> scipy.sparse.csr_matrix:
        """Return ``d2D/dx2`` (constant within a step)."""
        B = self.c / h * self.n0[:, :, None] * self.n0[:, None, :]
        blocks = np.stack([B, -B, -B, B], axis=1)
        n3 = 3 * self.energy.n
        return scipy.sparse.coo_matrix(
            (blocks.ravel(), (self.energy._rows, self.energy._cols)), shape=(n3, n3)).tocsr()


class SpringTerm(NetworkTerm):
    """The springs' energy as a term (``clamp``: the Hessian's compressive part dropped)."""

    def __init__(self, energy: SpringEnergy, X: np.ndarray):
        self.energy, self.X, self.clamp = energy, X, True

    def _x(self, u: np.ndarray) -> np.ndarray:
        return self.X + u.reshape(-1, 3)

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """``{"elastic": E(X + u)}``."""
        return {"elastic": self.energy.value(self._x(u))}

    def add_gradient(self, u: np.ndarray, g: np.ndarray) -> None:
        """``g += dE/du``."""
        g += self.energy.gradient(self._x(u)).ravel()

    def add_hessian(self, u: np.ndarray, H: SparseSum) -> None:
        """``H += d2E/du2`` (clamped if ``clamp``)."""
        H.add(self.energy.hessian(self._x(u), clamp=self.clamp))


class NodalLoad(NetworkTerm):
    """``-s f . u`` for the nodal forces ``f`` (shape ``(n, 3)``)."""

    def __init__(self, force: np.ndarray):
        self.force, self.factor = force, 1.0

    def begin_step(self, step: Step[np.ndarray]) -> None:
        """The step's load factor."""
        self.factor = step.load_factor

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """``{"potential": -s f . u}``."""
        return {"potential": -self.factor * float(self.force.ravel() @ u)}

    def add_gradient(self, u: np.ndarray, g: np.ndarray) -> None:
        """``g -= s f``."""
        g -= self.factor * self.force.ravel()


class NodalInertia(NetworkTerm):
    """``w/2 sum_i m_i |u_i - y_i|^2`` (absent while ``w = 0``)."""

    def __init__(self, m3: np.ndarray):
        self.m3, self.y, self.weight = m3, np.zeros(len(m3)), 0.0

    def begin_step(self, step: Step[np.ndarray]) -> None:
        """The step's weight and predictor."""
        self.weight = step.weight
        if step.predictor is not None:
            self.y[:] = step.predictor

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """``{"inertia": w/2 |u - y|_m^2}``."""
        if not self.weight:
            return {}
        w = u - self.y
        return {"inertia": 0.5 * self.weight * float(w @ (self.m3 * w))}

    def add_gradient(self, u: np.ndarray, g: np.ndarray) -> None:
        """``g += w m (u - y)``."""
        if self.weight:
            g += self.weight * self.m3 * (u - self.y)

    def add_hessian(self, u: np.ndarray, H: SparseSum) -> None:
        """``H += w diag(m)``."""
        if self.weight:
            dofs = np.arange(len(self.m3))
            H.add_entries(dofs, dofs, self.weight * self.m3)


class DashpotTerm(NetworkTerm):
    """:class:`SpringDamping`'s potential, frozen at the step's start (implicit steps only)."""

    def __init__(self, damping: SpringDamping, X: np.ndarray):
        self.damping, self.X, self.h, self.active = damping, X, 0.0, False

    def begin_step(self, step: Step[np.ndarray]) -> None:
        """Freeze the spring directions at the start; active where the step has inertia."""
        self.h, self.active = step.h, bool(step.weight)
        if step.u_start is not None:
            self.damping.begin(self.X + step.u_start.reshape(-1, 3))

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """``{"damping": D(u)}``."""
        if not self.active:
            return {}
        return {"damping": self.damping.value(self.X + u.reshape(-1, 3), self.h)}

    def add_gradient(self, u: np.ndarray, g: np.ndarray) -> None:
        """``g += dD/du``."""
        if self.active:
            g += self.damping.gradient(self.X + u.reshape(-1, 3), self.h).ravel()

    def add_hessian(self, u: np.ndarray, H: SparseSum) -> None:
        """``H += d2D/du2``."""
        if self.active:
            H.add(self.damping.hessian(self.h))


class NodalPoints(NodeContact[np.ndarray, SparseSum]):
    """The contact parts at the contact nodes of the spring network (``n`` nodes in all)."""

    def __init__(self, points: ContactPoints, parts: Sequence[PointTerm], n: int,
                 nodes: np.ndarray, free: np.ndarray, info: Report | None = None):
        super().__init__(points, parts, nodes, free, info)
        self.n = n

    def entries(self, x: np.ndarray, writable: bool = False) -> np.ndarray:
        """The flat array itself."""
        return x

    def write(self, x: np.ndarray, flat: np.ndarray) -> None:
        """``x[:] = flat``."""
        x[:] = flat

    def add_blocks(self, blocks: np.ndarray, H: SparseSum) -> None:
        """Add the blocks at the nodes' dofs."""
        dofs = 3 * self.nodes[:, None] + np.arange(3)[None, :]
        H.add_entries(np.repeat(dofs, 3, axis=1), np.tile(dofs, (1, 3)), blocks)


class SpringSurface:
    """The network's boundary triangles, for the surface contact (the FEM's ``Surface``'s members).

    Args:
        points: the network's reference positions ``(n, 3)``.
        triangles: the boundary triangles (node indices).
        fixed: per dof (``3 n``), whether it is constrained.
    """

    comm = MPI.COMM_SELF

    def __init__(self, points: np.ndarray, triangles: np.ndarray, fixed: np.ndarray):
        self.n = len(points)
        self.vertices = np.unique(triangles)
        self.faces = np.searchsorted(self.vertices, triangles).astype(np.int32)
        self.X = points[self.vertices]
        self.free = (~fixed.reshape(-1, 3)[self.vertices]).astype(float)
        self.face_labels = np.full(len(triangles), -1)
        """No volume groups (the network has no cell tags)."""
        self._dofs = (3 * self.vertices[:, None] + np.arange(3)).ravel()

    def displacement(self, x: np.ndarray) -> np.ndarray:
        """The surface nodes' displacements ``(n_s, 3)`` in the flat array ``x``."""
        return x.reshape(-1, 3)[self.vertices]

    def add_rows(self, values: np.ndarray, g: np.ndarray) -> None:
        """Add the surface rows ``values`` (free components) to the flat gradient ``g``."""
        g.reshape(-1, 3)[self.vertices] += values.reshape(-1, 3) * self.free

    def add_matrix(self, hess: Any, free: np.ndarray, H: SparseSum) -> None:
        """Add the surface's free rows and columns of ``hess`` at their dofs."""
        n = len(self._dofs)
        sub = scipy.sparse.csr_matrix(hess)[:n, :n].tocoo()
        keep = (free[sub.row] > 0) & (free[sub.col] > 0)
        H.add_entries(self._dofs[sub.row[keep]], self._dofs[sub.col[keep]], sub.data[keep])

    def finish(self, H: SparseSum) -> None:
        """Nothing: the model assembles the sum."""

    def step_pattern(self, ipc: ModuleType, bands: Bands, free: np.ndarray,
                     distance: float) -> _NoPattern:
        """No reservation: each Hessian is a new SciPy matrix."""
        return _NoPattern()


class _NoPattern:
    """A SciPy matrix has no pattern to keep."""

    def begin(self, states: Any) -> None:
        """Nothing to keep."""

    def reserve(self, H: Any) -> None:
        """Nothing to reserve."""
