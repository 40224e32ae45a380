"""The spring network of a tetrahedral mesh: its springs, lumped masses, boundary and probes.

The mass-spring reference model (:mod:`solver.mass_spring`) is built from these: the mesh's
edges as springs with ``k = E sum_e V_e / l0^2`` (Van Gelder's rule), the lumped P1 masses
``m_i = rho sum_{e ∋ i} V_e / 4``, the boundary triangles (the faces of one tetrahedron only)
and the barycentric weights of the output probes.
"""

from __future__ import annotations

import numpy as np

from solver.physics.spring_terms import Springs

__all__ = ["barycentric_cells", "boundary_triangles", "lumped_masses", "spring_network",
           "tet_volumes", "triangle_areas"]

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def tet_volumes(points: np.ndarray, tets: np.ndarray) -> np.ndarray:
    """Return ``|det(x1 - x0, x2 - x0, x3 - x0)| / 6`` per tetrahedron."""
    x = points[tets]
    return np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Return ``|(x1 - x0) x (x2 - x0)| / 2`` per triangle."""
    x = points[triangles]
    return np.asarray(0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1))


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


def boundary_triangles(tets: np.ndarray) -> np.ndarray:
    """The faces of ``tets`` that belong to one tetrahedron only (the boundary)."""
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]],
                            tets[:, [1, 2, 3]]])
    key = np.sort(faces, axis=1)
    _, index, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    return np.asarray(faces[index[counts == 1]])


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
