"""Energy terms: the one sum of a model's terms, and a new term through the derivative checks.

The term is the example of the architecture page (docs/architecture.md): a newcomer's term is
one class and one ``add_term``; its value, gradient and Hessian must agree the way every term's do.
"""

from __future__ import annotations

import math

from petsc4py import PETSc

import numpy as np
import pytest
from conftest import make_problem, make_scene
from test_problem import orders, random_vec, taylor_remainders

from solver.physics.fem_terms import FemTerm
from solver.physics.terms import EnergyTerm, Step, Terms


class Tether(FemTerm):
    """g_k = k/2 |x - a|^2 over the free dofs (the Dirichlet rows stay the problem's)."""

    def __init__(self, k, anchor, constrained):  # anchor: a Vec like x
        self.k, self.a, self.w = k, anchor, anchor.duplicate()
        self.diagonal = anchor.duplicate()
        self.diagonal.set(k)
        self.diagonal.getArray()[constrained] = 0.0

    def terms(self, x):
        self.w.waxpy(-1.0, self.a, x)
        return {"tether": 0.5 * self.k * self.w.dot(self.w)}

    def add_gradient(self, x, b):  # b += k (x - a)
        self.w.waxpy(-1.0, self.a, x)
        b.axpy(self.k, self.w)

    def add_hessian(self, x, J):  # J += k I off the Dirichlet rows
        J.setDiagonal(self.diagonal, addv=PETSc.InsertMode.ADD_VALUES)


class Quiet(EnergyTerm):
    """A term with no value: only the defaults of :class:`EnergyTerm`."""

    def terms(self, x):
        return {}

    def add_gradient(self, x, g):
        pass


class Wall(EnergyTerm):
    """A fake term that is undefined below ``x = 0`` and limits steps to stay above half of x."""

    can_be_infinite = limits_steps = True

    def __init__(self, name: str):
        self.name, self.started = name, None

    def begin_step(self, step: Step) -> None:
        self.started = step.t

    def terms(self, x):
        return {self.name: -math.log(x) if x > 0 else math.inf}

    def add_gradient(self, x, g):
        g.append(-1.0 / x)

    def max_step(self, x, dx):
        return 1.0 if dx >= 0 else min(1.0, 0.5 * x / -dx)

    def repair(self, x):
        return 1 if x <= 0 else 0

    def columns(self, x):
        return {f"{self.name}_gap": x}

    def column_names(self):
        return [f"{self.name}_gap"]


def test_the_sum_of_terms_keeps_order_hooks_limits_and_columns():
    plain, a, b = Quiet(), Wall("a"), Wall("b")
    terms = Terms([plain, a])
    terms.add(b)
    terms.begin_step(Step(t=0.25, h=0.05))
    assert (a.started, b.started) == (0.25, 0.25), "every term's hook runs"
    assert list(terms.values(2.0)) == ["a", "b"] and terms.values(2.0)["a"] == -math.log(2.0)
    grads: list[float] = []
    terms.add_gradient(2.0, grads)
    assert grads == [-0.5, -0.5]
    assert terms.max_step(1.0, -4.0) == 0.125, "the most limiting term decides"
    assert Terms([plain]).max_step(1.0, -4.0) == 1.0 and not Terms([plain]).limits_steps
    assert terms.can_be_infinite and not Terms([plain]).can_be_infinite
    assert terms.repair(-1.0) == 2 and terms.repair(1.0) == 0
    assert terms.column_names() == ["a_gap", "b_gap"] == list(terms.columns(3.0))


@pytest.mark.parametrize("degree", [1, 2])
def test_a_new_term_joins_the_potential_with_consistent_derivatives(degree):
    scene = make_scene(discretization={"degree": degree},
                       mesh={"generator": "box", "size": [1.0, 0.2, 0.2], "resolution": 0.2})
    p = make_problem(scene)
    anchor = random_vec(p, 0.01, 7)
    x = random_vec(p, 0.002, 1)
    p.apply_dirichlet(x)
    p.begin_step(Step(0.0, 0.0, load_factor=1.0, weight=3600.0, predictor=random_vec(p, 0.01, 2)))
    before = p.objective(None, x)
    k = 1e4
    p.add_term(Tether(k, anchor, p.constrained_dofs))

    w = np.asarray(x.getArray(readonly=True)) - anchor.getArray(readonly=True)
    expected = 0.5 * k * p.comm.allreduce(float(w @ w))
    assert p.terms(x)["tether"] == pytest.approx(expected, rel=1e-12)
    assert p.objective(None, x) == pytest.approx(before + expected, rel=1e-12)

    _, _, _, r_obj, r_res = taylor_remainders(p, x, random_vec(p, 0.002, 3))
    assert min(orders(r_obj)) > 1.9, f"objective remainder orders {orders(r_obj)}"
    assert min(orders(r_res)) > 1.9, f"residual remainder orders {orders(r_res)}"
