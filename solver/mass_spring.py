"""The mass-spring reference discretisation, on the same gmsh meshes as the FEM.

Nodes are the mesh vertices with the lumped P1 masses ``m_i = rho sum_{e ∋ i} V_e / 4`` (the
FEM's lumped P1 mass); springs are the mesh edges with the rest lengths of the reference
configuration and the energy

    E_ij = k_ij / 2 (|x_j - x_i| - l0_ij)^2,    k_ij = E sum_{e ∋ ij} V_e / l0_ij^2,

(optionally with dashpots along the springs, ``[discretization] spring_damping = c``), with
the volume-over-squared-length rule of Van Gelder (1998, "Approximate simulation of elastic
membranes by triangulated spring meshes", J. Graphics Tools 3(2), in its three-dimensional
form). For a mesh whose edge directions are isotropically distributed this reproduces Young's
modulus in uniaxial stress. Known limits: a central-force network obeys the Cauchy relation
``lambda = mu``, so its Poisson ratio is 1/4 whatever ``nu`` the scene gives (Golec et al.
2019); real meshes are not isotropic, so the effective modulus depends on the mesh; bending and
shear are only approximated. Gravity and tractions are nodal forces (``m_i g``; ``t A / 3`` per
vertex of each loaded triangle).

Time stepping uses the integrators of :mod:`solver.integrators` on the same incremental
potential; the implicit ones minimise it with Newton and an Armijo backtracking line search on
``g`` (the seed's Algorithm 2): the exact Hessian's direction where it descends, else that of
the Hessian made positive semi-definite by clamping the springs' compressive term
``(1 - l0/l)`` at zero; near the round-off floor of ``g`` the FEM solver's residual switch.
Assembly is vectorised NumPy/SciPy (no Python loop
over springs or vertices). Under ``mpirun`` the model is computed on rank 0 while the other
ranks wait; every rank returns the same result.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import scipy.sparse
import scipy.sparse.linalg

from solver.integrators import ExplicitEuler, ImplicitEuler, State, make_integrator
from solver.meshes import MeshError, RawMesh, raw_from_spec
from solver.nonlinear import GRADIENT_SWITCH, POLISH_MAX_IT, POLISH_STEP
from solver.output import StepLog, iteration_stats, versions, write_summary
from solver.problem import rotation_matrix
from solver.scene import Scene

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
ARMIJO = 1e-4
"""Sufficient-decrease constant of the backtracking line search."""


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return ``|det(x1 - x0, x2 - x0, x3 - x0)| / 6`` per tetrahedron."""
    x = points[tets]
    return np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0


@dataclass
class Springs:
    """Spring ``s`` joins vertices ``i[s]`` and ``j[s]`` with rest length and stiffness."""

    i: np.ndarray
    j: np.ndarray
    rest: np.ndarray
    k: np.ndarray


def spring_network(points: np.ndarray, tets: np.ndarray, youngs_modulus: float) -> Springs:
    """Return the edges of ``tets`` as springs with ``k = E sum_e V_e / l0^2``."""
    pairs = np.sort(tets[:, _EDGES].reshape(-1, 2), axis=1)
    edges, inverse = np.unique(pairs, axis=0, return_inverse=True)
    volume = np.bincount(inverse.ravel(), weights=np.repeat(tet_volumes(points, tets), 6),
                         minlength=len(edges))
    rest = np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)
    return Springs(edges[:, 0], edges[:, 1], rest, youngs_modulus * volume / rest**2)


def lumped_masses(points: np.ndarray, tets: np.ndarray, density: float) -> np.ndarray:
    """Return ``m_i = rho sum_{e ∋ i} V_e / 4``."""
    return np.bincount(tets.ravel(), weights=np.repeat(density * tet_volumes(points, tets) / 4, 4),
                       minlength=len(points))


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


def barycentric_cells(points: np.ndarray, tets: np.ndarray, probes: np.ndarray,
                      names: list[str]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Return, per probe, the vertices of a containing tetrahedron and the weights."""
    x = points[tets]
    T = np.transpose(x[:, 1:] - x[:, :1], (0, 2, 1))
    Tinv = np.linalg.inv(T)
    out = []
    for name, p in zip(names, probes, strict=True):
        lam = np.einsum("mij,mj->mi", Tinv, p - x[:, 0])
        weights = np.column_stack([1.0 - lam.sum(axis=1), lam])
        inside = np.flatnonzero(weights.min(axis=1) >= -1e-10)
        if len(inside) == 0:
            raise ValueError(f"output.probes: {name} lie(s) outside the mesh (at {list(p)})")
        out.append((tets[inside[0]], weights[inside[0]]))
    return out


class MassSpringModel:
    """The incremental potential ``g`` on a spring network (serial, NumPy).

    ``g(u) = w/2 sum_i m_i |u_i - y_i|^2 + sum_s E_s(X + u) - s f.u`` over the free dofs.
    """

    def __init__(self, points: np.ndarray, springs: Springs, mass: np.ndarray):
        """A network of ``springs`` between ``points`` with nodal ``mass``; no loads, no BCs."""
        n = len(points)
        self.X, self.n, self.springs = points, n, springs
        self.energy = SpringEnergy(springs, n)
        self.mass = mass
        self.m3 = np.repeat(mass, 3)
        self.force = np.zeros((n, 3))
        self.constraints: list[tuple[Any, np.ndarray, np.ndarray, np.ndarray]] = []
        self.fixed = np.zeros(3 * n, dtype=bool)
        self.free = np.arange(3 * n)
        self.y = np.zeros(3 * n)
        self.inertia_weight = 0.0
        self.load_factor = 1.0
        self.damping: SpringDamping | None = None
        self.h = 1.0

    def set_damping(self, c: float) -> None:
        """Add dashpots of coefficient ``c`` (N s/m) along every spring (0: none)."""
        self.damping = SpringDamping(self.energy, c) if c > 0.0 else None

    def begin_step(self, u: np.ndarray, h: float) -> None:
        """Start a step of size ``h`` from the displacement ``u`` (freezes the dashpots)."""
        self.h = h
        if self.damping is not None:
            self.damping.begin(self.X + u.reshape(-1, 3))

    @classmethod
    def from_scene(cls, scene: Scene, raw: RawMesh) -> MassSpringModel:
        """The network, masses, loads and Dirichlet groups of ``scene`` on ``raw``."""
        m = scene.material
        model = cls(raw.points, spring_network(raw.points, raw.tets, m.youngs_modulus),
                    lumped_masses(raw.points, raw.tets, m.density))
        model._loads_and_constraints(scene, raw)
        model.set_damping(scene.discretization.spring_damping)
        return model

    def _loads_and_constraints(self, scene: Scene, raw: RawMesh) -> None:
        n = self.n
        if scene.gravity is not None:
            self.force += self.mass[:, None] * np.asarray(scene.gravity)
        for t in scene.traction:
            raw.facet_vertices(t.group)
            tri = raw.facets[t.group]
            x = raw.points[tri]
            area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
            np.add.at(self.force, tri.ravel(), np.repeat(area / 3, 3)[:, None] * t.value)
        fixed = np.zeros(3 * n, dtype=bool)
        for d in scene.dirichlet:
            nodes = raw.facet_vertices(d.group)
            comps = (0, 1, 2) if d.rotation is not None else d.components
            dofs = (3 * nodes[:, None] + np.asarray(comps)[None, :]).ravel()
            fixed[dofs] = True
            self.constraints.append((d, nodes, np.asarray(comps), dofs))
        self.fixed = fixed
        self.free = np.flatnonzero(~fixed)

    def prescribed(self, u: np.ndarray, t: float, factor: float) -> None:
        """Write the Dirichlet values at time ``t`` into the displacement ``u`` (flat)."""
        for d, nodes, comps, dofs in self.constraints:
            if d.rotation is not None:
                rot = d.rotation
                R = rotation_matrix(np.asarray(rot.axis), rot.rate * t)
                c = np.asarray(rot.center)
                X = self.X[nodes]
                u[dofs] = ((X - c) @ R.T + c - X).ravel()
            else:
                ramp = 1.0 if d.ramp <= 0.0 else min(1.0, t / d.ramp)
                value = factor * ramp * np.asarray(d.displacement)[comps]
                u[dofs] = np.tile(value, len(nodes))

    def terms(self, u: np.ndarray) -> dict[str, float]:
        """The terms of ``g(u)``: inertia, elastic (springs) and potential."""
        out = {"elastic": self.energy.value(self.X + u.reshape(-1, 3)),
               "potential": -self.load_factor * float(self.force.ravel() @ u)}
        if self.inertia_weight:
            w = u - self.y
            out["inertia"] = 0.5 * self.inertia_weight * float(w @ (self.m3 * w))
            if self.damping is not None:
                out["damping"] = self.damping.value(self.X + u.reshape(-1, 3), self.h)
        return out

    def objective(self, u: np.ndarray) -> float:
        """Return ``g(u)``."""
        return sum(self.terms(u).values())

    def gradient(self, u: np.ndarray) -> np.ndarray:
        """Return ``dg/du`` (flat)."""
        g = self.energy.gradient(self.X + u.reshape(-1, 3)).ravel() - self.load_factor * (
            self.force.ravel())
        if self.inertia_weight:
            g += self.inertia_weight * self.m3 * (u - self.y)
            if self.damping is not None:
                g += self.damping.gradient(self.X + u.reshape(-1, 3), self.h).ravel()
        return g

    def hessian(self, u: np.ndarray, clamp: bool = True) -> scipy.sparse.csr_matrix:
        """Return ``d2g/du2``; ``clamp``: the springs' compressive part dropped (PSD)."""
        H = self.energy.hessian(self.X + u.reshape(-1, 3), clamp=clamp)
        if self.inertia_weight:
            H = H + scipy.sparse.diags(self.inertia_weight * self.m3)
            if self.damping is not None:
                H = H + self.damping.hessian(self.h)
        return H

    def acceleration(self, u: np.ndarray, v: np.ndarray | None = None) -> np.ndarray:
        """Return ``M^{-1} (s f - dE + dashpot forces)``, zero on constrained dofs."""
        x = self.X + u.reshape(-1, 3)
        f = self.load_factor * self.force.ravel() - self.energy.gradient(x).ravel()
        if self.damping is not None and v is not None:
            f += self.damping.force(x, v.reshape(-1, 3)).ravel()
        a = f / self.m3
        a[self.fixed] = 0.0
        return a

    def newton(self, u: np.ndarray, rtol: float = 1e-9, max_it: int = 100) -> tuple[bool, int]:
        """Minimise ``g`` over the free dofs from ``u`` (in place): Newton + Armijo on ``g``.

        Returns:
            ``(converged, iterations)``. Convergence: ``||dg|| <= rtol ||dg_0||``, or a Newton
            decrement at the round-off of ``g`` (``<= 1e-13`` of the magnitudes of its terms).
        """
        free = self.free
        g0 = None
        for it in range(max_it + 1):
            grad = self.gradient(u)[free]
            norm = float(np.linalg.norm(grad))
            g0 = norm if g0 is None else g0
            if norm <= rtol * g0 or norm == 0.0:
                return True, it
            if it == max_it:
                return False, it
            du, slope = self._direction(u, grad)
            terms = self.terms(u)
            value, scale = sum(terms.values()), sum(abs(v) for v in terms.values())
            if -slope <= 1e-13 * scale:
                return True, it
            alpha, trial = 1.0, u.copy()
            while True:
                trial[free] = u[free] + alpha * du
                new = self.objective(trial)
                if np.isfinite(new) and new <= value + ARMIJO * alpha * slope:
                    break
                alpha *= 0.5
                if alpha < 1e-12:
                    if -slope > GRADIENT_SWITCH * scale:
                        return False, it + 1
                    # at the round-off floor of g: the FEM solver's residual switch
                    done, extra = self._polish(u, rtol * g0)
                    return done, it + 1 + extra
            u[free] = trial[free]
        return False, max_it

    def implicit_step(self, integrator: ImplicitEuler, state: State, h: float, y: PETSc.Vec,
                      x: np.ndarray, t_new: float = 0.0, factor: float = 1.0,
                      rtol: float = 1e-9) -> tuple[bool, int]:
        """Solve one implicit step into ``x``: ``x = argmin g``, from the predictor ``y``.

        Sets the integrator's inertia weight and predictor (into the vector ``y``), starts
        Newton from ``y`` with the Dirichlet values of time ``t_new`` (:meth:`prescribed`) and
        returns :meth:`newton`'s ``(converged, iterations)``.
        """
        self.inertia_weight = integrator.inertia_weight(state, h)
        integrator.predictor(state, h, y)
        self.y[:] = y.getArray(readonly=True)
        x[:] = self.y
        self.prescribed(x, t_new, factor)
        return self.newton(x, rtol=rtol)

    def _direction(self, u: np.ndarray, grad: np.ndarray) -> tuple[np.ndarray, float]:
        """The Newton direction on the free dofs and its slope ``dg . du < 0``.

        The exact Hessian first (quadratic convergence; the mass term usually keeps it positive
        definite); where its direction is not a descent direction, the clamped (positive
        semi-definite) Hessian's.
        """
        free = self.free
        for clamp in (False, True):
            H = self.hessian(u, clamp=clamp)[free][:, free]
            du = scipy.sparse.linalg.spsolve(H.tocsc(), -grad)
            slope = float(grad @ du)
            if np.all(np.isfinite(du)) and slope < 0.0:
                return du, slope
        return -du, -slope

    def _polish(self, u: np.ndarray, target: float) -> tuple[bool, int]:
        """Full Newton steps accepted while ``||dg||`` decreases (see ``solver.nonlinear``).

        Converged when ``||dg|| <= target``, or when ``||dg||`` stops decreasing (its own
        round-off floor) with a correction below ``POLISH_STEP ||u||``.
        """
        free = self.free
        grad = self.gradient(u)[free]
        norm = float(np.linalg.norm(grad))
        for k in range(POLISH_MAX_IT):
            if norm <= target:
                return True, k
            H = self.hessian(u)[free][:, free]
            du = scipy.sparse.linalg.spsolve(H.tocsc(), -grad)
            trial = u.copy()
            trial[free] = u[free] + du
            new_grad = self.gradient(trial)[free]
            new = float(np.linalg.norm(new_grad))
            if not new < norm:
                return float(np.linalg.norm(du)) <= POLISH_STEP * float(np.linalg.norm(u)), k + 1
            u[free], grad, norm = trial[free], new_grad, new
        return norm <= target, POLISH_MAX_IT


def _vec(arr: np.ndarray) -> PETSc.Vec:
    return PETSc.Vec().createWithArray(arr, comm=PETSc.COMM_SELF)


def _serial_run(scene: Scene, out: Path, log: bool) -> dict[str, Any]:
    t_start = time.perf_counter()
    wall: dict[str, float] = {}
    t0 = time.perf_counter()
    raw = raw_from_spec(scene.mesh)
    wall["mesh"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = MassSpringModel.from_scene(scene, raw)
    probes = scene.output.probes
    names = list(probes)
    cells = barycentric_cells(raw.points, raw.tets, np.array([probes[k] for k in names]).reshape(
        -1, 3), names) if names else []
    integrator = make_integrator(scene.time.integrator)
    wall["compile"] = time.perf_counter() - t0
    n3 = 3 * model.n
    arrays = {k: np.zeros(n3) for k in ("u", "v", "u_prev", "v_prev", "x", "v_new", "a", "y")}
    state = State(*(_vec(arrays[k]) for k in ("u", "v", "u_prev", "v_prev")))
    x, v_new, y = (_vec(arrays[k]) for k in ("x", "v_new", "y"))
    v = arrays["v"].reshape(-1, 3)
    if scene.initial_velocity is not None:
        v += np.asarray(scene.initial_velocity)
    if scene.initial_spin is not None:
        omega, center = (np.asarray(a) for a in scene.initial_spin)
        v += np.cross(omega, raw.points - center)
    arrays["v"][model.fixed] = 0.0

    columns = [f"{name}_u{c}" for name in names for c in "xyz"]
    steplog = StepLog(out / "steps.csv", MPI.COMM_SELF, columns)
    total_mass = float(model.mass.sum())
    frames: list[tuple[float, np.ndarray, np.ndarray]] = []
    newton: list[int] = []
    status, t, n, h_max = "ok", 0.0, 0, scene.time.dt
    t_end = scene.time.end
    solve_time = 0.0

    def record(step: int, t_now: float, dt: float, its: int, wall_s: float) -> None:
        u_, v_ = arrays["u"], arrays["v"]
        row: dict[str, float] = {"step": step, "t": t_now, "dt": dt, "newton_its": its,
                                 "ksp_its": its}
        model_terms = model.terms(u_)
        kinetic = 0.5 * float(v_ @ (model.m3 * v_))
        row.update(kinetic=kinetic, elastic=model_terms["elastic"],
                   potential=model_terms["potential"])
        row["total_energy"] = kinetic + row["elastic"] + row["potential"]
        p = (model.m3 * v_).reshape(-1, 3).sum(axis=0)
        com = (model.mass[:, None] * (raw.points + u_.reshape(-1, 3))).sum(axis=0) / total_mass
        for c, comp in enumerate("xyz"):
            row[f"momentum_{comp}"] = float(p[c])
            row[f"com_{comp}"] = float(com[c])
        row["wall_s"] = wall_s
        for name, (verts, w) in zip(names, cells, strict=True):
            value = w @ u_.reshape(-1, 3)[verts]
            for c, comp in enumerate("xyz"):
                row[f"{name}_u{comp}"] = float(value[c])
        row["cutbacks"] = 0
        steplog.append(row)
        if scene.output.xdmf and (step % scene.output.every == 0 or t_now >= t_end * (1 - 1e-12)):
            frames.append((t_now, u_.reshape(-1, 3).copy(), v_.reshape(-1, 3).copy()))

    record(0, 0.0, 0.0, 0, 0.0)
    while t < t_end - 1e-12 * h_max:
        t_step = time.perf_counter()
        h = min(h_max, t_end - t)
        s = integrator.load_factor(t + h, t_end)
        model.load_factor = s
        model.begin_step(arrays["u"], h)
        if isinstance(integrator, ImplicitEuler):
            ok, its = model.implicit_step(integrator, state, h, y, arrays["x"], t + h, s)
            if not ok or not np.all(np.isfinite(arrays["x"])):
                status = "diverged:NEWTON"
                break
            integrator.velocity(state, h, x, v_new)
        else:
            assert isinstance(integrator, ExplicitEuler)
            its = 0

            def accel(u_vec: PETSc.Vec, a_vec: PETSc.Vec) -> None:
                a_vec.setArray(model.acceleration(u_vec.getArray(readonly=True), arrays["v"]))

            integrator.step(state, h, accel, _vec(arrays["a"]), x, v_new)
            model.prescribed(arrays["x"], t + h, s)
            fx = model.fixed
            arrays["v_new"][fx] = (arrays["x"][fx] - arrays["u"][fx]) / h
            if not (np.all(np.isfinite(arrays["x"])) and np.all(np.isfinite(arrays["v_new"]))):
                status = "blew-up"
                break
        state.advance(x, v_new, h)
        t, n = t + h, n + 1
        newton.append(its)
        wall_s = time.perf_counter() - t_step
        solve_time += wall_s
        record(n, t, h, its, wall_s)
        if isinstance(integrator, ExplicitEuler):
            first, last = steplog.rows[0], steplog.rows[-1]
            scale = max(first["kinetic"] + abs(first["elastic"]) + np.abs(model.force).sum()
                        * float(np.ptp(raw.points, axis=0).max()), 1e-300)
            if last["total_energy"] > first["total_energy"] + 1e3 * scale:
                status = "blew-up"
                break
        if log:
            print(f"step {n:5d}  t = {t:.5g}  newton {its:2d}  "
                  f"E = {steplog.rows[-1]['total_energy']:.6e}", flush=True)
    steplog.close()
    t0 = time.perf_counter()
    if scene.output.xdmf and frames:
        import meshio

        with meshio.xdmf.TimeSeriesWriter(str(out / "displacement.xdmf")) as writer:
            writer.write_points_cells(raw.points, [("tetra", raw.tets)])
            for t_frame, u_frame, v_frame in frames:
                writer.write_data(t_frame, point_data={"displacement": u_frame,
                                                       "velocity": v_frame})
    wall.update(assemble=solve_time, solve=0.0, output=time.perf_counter() - t0)
    wall["total"] = time.perf_counter() - t_start
    last = steplog.rows[-1]
    return {
        "status": status, "cells": len(raw.tets), "dofs": n3, "springs": len(model.springs.k),
        "steps": n, "t": t, "t_end": t_end, "dt": h_max, "cutbacks": 0,
        "integrator": scene.time.integrator, "wall_s": wall,
        "newton_its": iteration_stats(newton),
        "ksp_its": iteration_stats(newton),  # one direct (SciPy) solve per Newton iteration
        "probes": {name: [last[f"{name}_u{c}"] for c in "xyz"] for name in names},
        "rows": steplog.rows,
    }


def run(scene: Scene, out: str | Path, comm: MPI.Comm = MPI.COMM_WORLD,
        log: bool = False) -> Any:
    """Run ``scene`` with the mass-spring model (rank 0 computes) and write the outputs.

    Returns:
        A :class:`solver.simulation.RunResult` (``displacement`` is ``None``), the same on
        every rank.
    """
    from solver.output import prepare_directory
    from solver.simulation import RunResult

    out = prepare_directory(out, comm)
    result: dict[str, Any] | None = None
    error: tuple[str, str] | None = None
    if comm.rank == 0:
        try:
            result = _serial_run(scene, out, log)
        except (MeshError, ValueError) as err:
            error = (type(err).__name__, str(err))
    error = comm.bcast(error, root=0)
    if error is not None:
        raise (MeshError if error[0] == "MeshError" else ValueError)(error[1])
    result = comm.bcast(result, root=0)
    assert result is not None
    rows = result.pop("rows")
    summary = {"scene": {"path": scene.path, **scene.raw}, "versions": versions(comm),
               "method": "mass-spring", "computed_on": "rank 0", **result}
    write_summary(out / "summary.json", summary, comm)
    return RunResult(summary["status"], summary, rows, None)

