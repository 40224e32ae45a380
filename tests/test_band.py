"""Each rank's share of the surface contact (:mod:`solver.contact.band`), checked on one process.

Two plates of triangles 0.6 mm apart, the upper one shifted, tilted and jittered so that its
vertices meet the lower one's faces, edges and vertices (``d_hat`` = 1 mm); its vertices are
given to two, three or four "ranks" (a comm that only names the rank), by slabs. The ranks'
bands must add up to the whole mesh's barrier, gradient and Hessian, hold every pair (by its
key), and find the whole mesh's collision-free step, while each holds fewer vertices and
pairs than the whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import ipctk
import numpy as np
import pytest

from solver.contact.band import Bands, can_weigh, every_pair

D_HAT = 1e-3

pytestmark = pytest.mark.skipif(
    not can_weigh(ipctk),
    reason="this ipctk (1.6.0, Debian 13's Python) cannot set a band's areas: rank 0 "
           "computes every pair there")


@dataclass
class Rank:
    """A communicator as the bands see it: a rank among ``size``."""

    rank: int
    size: int


def _plates(n=24):
    """Two ``n x n`` grids of triangles, the upper 0.6 mm above, shifted and tilted."""
    xs = np.linspace(0.0, 0.1, n)
    X, Y = np.meshgrid(xs, xs)
    P = np.c_[X.ravel(), Y.ravel(), np.zeros(n * n)]
    cells = [(i * n + j, i * n + j + 1, (i + 1) * n + j + 1, (i + 1) * n + j)
             for i in range(n - 1) for j in range(n - 1)]
    F = np.array([t for a, b, c, d in cells for t in ((a, b, c), (a, c, d))])
    Q = P.copy()
    Q[:, :2] += 0.37 * (xs[1] - xs[0])
    Q[:, 2] = 6e-4 + 2e-4 * Q[:, 0] / 0.1  # tilted: from 0.6 to 0.8 mm
    # jittered: on the exact grids the Toolkit's distance types tie (a closest point at an
    # edge's end), and a tie may fall either way with the order the pairs are found in
    Q += np.random.default_rng(1).uniform(-1.0, 1.0, Q.shape) * [1e-4, 1e-4, 5e-5]
    V = np.asfortranarray(np.vstack([P, Q]))
    faces = np.asfortranarray(np.vstack([F, F[:, ::-1] + len(P)]).astype(np.int32))
    return ipctk.CollisionMesh(V, ipctk.edges(faces), faces), V


def _whole(mesh, V):
    barrier = ipctk.BarrierPotential(D_HAT, 1.0, True)
    c = ipctk.NormalCollisions()
    c.use_area_weighting = True
    c.build(mesh, V, D_HAT)
    return barrier, c


@pytest.mark.parametrize("size", [2, 3, 4])
def test_the_ranks_bands_add_up_to_the_whole_barrier_and_count_each_pair_once(size):
    mesh, V = _plates()
    barrier, c = _whole(mesh, V)
    value = barrier(c, mesh, V)
    grad = barrier.gradient(c, mesh, V)
    hess = barrier.hessian(c, mesh, V, ipctk.PSDProjectionMethod.NONE).toarray()
    assert len(c) > 500 and value > 0
    total, g, h, keys = 0.0, np.zeros_like(grad), np.zeros_like(hess), []
    for r in range(size):
        bands = Bands(ipctk, mesh, Rank(r, size))
        band = bands.band(V, D_HAT)
        share = ipctk.NormalCollisions()
        share.use_area_weighting = True
        share.build(band.mesh, band.at(V), D_HAT)
        total += barrier(share, band.mesh, band.at(V))
        g += band.vector(barrier.gradient(share, band.mesh, band.at(V)))
        h += band.matrix(barrier.hessian(share, band.mesh, band.at(V),
                                         ipctk.PSDProjectionMethod.NONE)).toarray()
        keys.append(bands.pair_keys(band, every_pair(share)))
        assert len(band.ids) < len(V) and len(share) < len(c), "a share, not the whole"
    assert total == pytest.approx(value, rel=1e-12)
    assert np.abs(g - grad).max() <= 1e-12 * np.abs(grad).max()
    assert np.abs(h - hess).max() <= 1e-12 * np.abs(hess).max()
    assert len(np.unique(np.vstack(keys), axis=0)) == len(every_pair(c)), "each pair once"


@pytest.mark.parametrize("size", [2, 4])
def test_the_smallest_of_the_ranks_collision_free_steps_is_the_whole_meshs(size):
    mesh, V0 = _plates()
    V1 = V0.copy()
    V1[len(V0) // 2:, 2] -= 2e-3  # the upper plate pushed 2 mm down, through the lower
    V1 = np.asfortranarray(V1)
    ccd = ipctk.AdditiveCCD()
    whole = ipctk.compute_collision_free_stepsize(mesh, V0, V1, 0.0, None, ccd)
    assert 0.2 < whole < 0.4
    steps = []
    for r in range(size):
        band = Bands(ipctk, mesh, Rank(r, size)).band(V0, 0.0, V1, kind="path")
        steps.append(ipctk.compute_collision_free_stepsize(
            band.mesh, band.at(V0), band.at(V1), 0.0, None, ccd))
    assert min(steps) == pytest.approx(whole, rel=1e-12)


def test_a_band_is_kept_while_the_mesh_moves_less_than_its_margin_and_found_anew_after():
    mesh, V = _plates()
    bands = Bands(ipctk, mesh, Rank(0, 2))
    first = bands.band(V, D_HAT)
    W = V.copy()
    W[:, 2] += 1e-5
    assert bands.band(np.asfortranarray(W), D_HAT) is first, "kept for a small motion"
    W[:, 0] += 0.03  # further than the longest edge: the band is found anew
    assert bands.band(np.asfortranarray(W), D_HAT) is not first


def test_a_new_step_finds_its_band_anew_and_a_narrow_query_drops_a_wide_band():
    """A band is the step's: :meth:`Bands.renew` drops it, and so does a far narrower query.

    A trial state that moves the upper plate by 20 mm has a band of every triangle; kept for
    the next Newton iterate's plain query (``d_hat``), every pair of the whole plates would be
    looked for on each rank again.
    """
    mesh, V = _plates()
    bands = Bands(ipctk, mesh, Rank(0, 2))
    first = bands.band(V, D_HAT)
    bands.renew()
    assert bands.band(V, D_HAT) is not first, "a new step: found anew"
    V1 = V.copy()
    V1[len(V1) // 2:, 0] += 0.02  # a wild trial move of the upper plate
    wide = bands.band(V, D_HAT, np.asfortranarray(V1))
    assert len(wide.ids) > len(first.ids)
    narrow = bands.band(V, D_HAT)
    assert narrow is not wide and len(narrow.ids) == len(first.ids)
