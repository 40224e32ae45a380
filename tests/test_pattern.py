"""The surface contact's reserved Jacobian pattern (:func:`solver.contact.pattern.step_couplings`).

A point over a triangle couples its vertex with the triangle's three: the reservation holds the
whole 3x3 blocks of those four vertices, in any of the step's states, and nothing of a vertex
no pair reaches.
"""

from __future__ import annotations

from mpi4py import MPI

import ipctk
import numpy as np

from solver.contact.band import Bands
from solver.contact.pattern import step_couplings

TRIANGLE = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def _mesh_and_states(heights):
    """A triangle, a point above it at each height (one state each), and a far point."""
    faces = np.array([[0, 1, 2]])
    edges = ipctk.edges(faces)
    rest = np.vstack([TRIANGLE, [[0.2, 0.2, 1.0], [5.0, 5.0, 5.0]]])
    mesh = ipctk.CollisionMesh(rest, edges, faces)
    states = []
    for h in heights:
        V = rest.copy()
        V[3, 2] = h
        states.append(np.asfortranarray(V))
    return Bands(ipctk, mesh, MPI.COMM_SELF), states


def test_a_point_near_a_triangle_reserves_the_whole_blocks_of_its_four_vertices():
    mesh, states = _mesh_and_states([1.0, 0.01])  # far at the start, near at the predictor
    C = step_couplings(ipctk, mesh, states, 0.1).toarray()
    near = np.zeros(15, bool)
    near[:12] = True
    assert (C[np.ix_(near, near)] == 1.0).all(), "every entry of the four vertices' blocks"
    assert not C[~near].any() and not C[:, ~near].any(), "nothing of the far vertex"


def test_no_pair_within_the_distance_in_any_state_reserves_nothing():
    mesh, states = _mesh_and_states([1.0, 0.5])
    assert step_couplings(ipctk, mesh, states, 0.1) is None
