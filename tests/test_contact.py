"""Contact with rigid obstacles: derivatives, the step filter, and the physics of runs.

The barrier and friction against their finite differences, the step filter against its closed
form, and runs against the physics they must reproduce (a resting body carries its weight, a
block slides down a slope with ``g (sin - mu cos)`` or sticks, Hertz's force, nothing ever
penetrates), on the FEM and the mass-spring model.
"""

from __future__ import annotations

import math
import warnings

from mpi4py import MPI

import numpy as np
import pytest
from conftest import ROOT, run_cli

from solver.contact import rigid as contact
from solver.contact.obstacles import Plane, Sphere
from solver.contact.rigid import ContactPoints, barrier, contact_parts, mollifier
from solver.nonlinear.presets import PRESET_NAMES
from solver.physics.terms import Step, Terms
from solver.scene import load_scene, parse_scene, with_changes
from solver.simulation import run

D_HAT = 1e-3


def test_the_barrier_derivatives_match_finite_differences_and_vanish_at_d_hat():
    d = np.array([1e-5, 1e-4, 3e-4, 7e-4, 9.9e-4])
    b, b1, b2 = barrier(d, D_HAT)
    step = 1e-9
    bp, b1p, _ = barrier(d + step, D_HAT)
    bm, b1m, _ = barrier(d - step, D_HAT)
    assert np.allclose(b1, (bp - bm) / (2 * step), rtol=1e-6)
    assert np.allclose(b2, (b1p - b1m) / (2 * step), rtol=1e-5)
    # C2 at d_hat, zero above, infinite inside
    near = barrier(np.array([D_HAT * (1 - 1e-6)]), D_HAT)
    assert all(abs(float(v[0])) < 1e-5 for v in near)  # b, b' and b'' -> 0
    assert all(float(v[0]) == 0.0 for v in barrier(np.array([2 * D_HAT]), D_HAT))
    assert barrier(np.array([0.0]), D_HAT)[0][0] == math.inf
    assert np.all(b > 0) and np.all(b1 < 0) and np.all(b2 > 0)


def test_the_friction_mollifier_is_c1_and_its_derivatives_match():
    eps = 1e-3
    y = np.array([1e-5, 3e-4, 8e-4, 2e-3])
    _, f1y, f2 = mollifier(y, eps)
    step = 1e-9
    f0p, f1yp, _ = mollifier(y + step, eps)
    f0m, f1ym, _ = mollifier(y - step, eps)
    f1 = f1y * y
    assert np.allclose(f1, (f0p - f0m) / (2 * step), rtol=1e-6)
    dfy = ((f1yp * (y + step)) - (f1ym * (y - step))) / (2 * step)  # f1'
    assert np.allclose(f2, (dfy * y - f1) / y**3, rtol=1e-5)
    lo, hi = mollifier(np.array([eps * (1 - 1e-9), eps * (1 + 1e-9)]), eps)[:2]
    assert abs(lo[0] - lo[1]) < 1e-9 and abs(hi[0] * eps - 1.0) < 1e-6  # f0 and f1 continuous


class PointSum:
    """The contact parts' value, gradient and Hessian at point positions (one Terms sum)."""

    def __init__(self, points: ContactPoints):
        self.parts = Terms(contact_parts(points))

    def begin_step(self, t, h, x_start):
        self.parts.begin_step(Step(t, h, u_start=x_start))

    def terms(self, x):
        return self.parts.values(x)

    def gradient(self, x):
        g = np.zeros_like(x)
        self.parts.add_gradient(x, g)
        return g

    def hessian(self, x):
        H = np.zeros((len(x), 3, 3))
        self.parts.add_hessian(x, H)
        return H


def _points_near(obstacle_list, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (12, 3))
    X[:, 2] = rng.uniform(2e-4, 9e-4, 12)  # within d_hat above z = 0
    settings = contact.ContactSettings(D_HAT, 1e4, 1e-2)
    pc = PointSum(ContactPoints(X, rng.uniform(0.5, 1.5, 12), obstacle_list, settings))
    x_start = X + rng.normal(scale=1e-5, size=X.shape)
    x_start[:, 2] = np.abs(x_start[:, 2])
    pc.begin_step(0.1, 0.05, x_start)
    return pc, X + rng.normal(scale=2e-5, size=X.shape)


@pytest.mark.parametrize("mu", [0.0, 0.4])
def test_contact_gradient_and_hessian_match_finite_differences(mu):
    plane = Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.01, 0.0, 0.0), friction=mu)
    pc, x = _points_near([plane])
    g, H = pc.gradient(x), pc.hessian(x)
    step = 1e-10
    for k in range(3):
        e = np.zeros_like(x)
        e[:, k] = step
        value = [sum(pc.terms(x + s * e).values()) for s in (1, -1)]
        # the sum of the per-point partial derivatives, each point independent
        assert np.isclose((value[0] - value[1]) / (2 * step), g[:, k].sum(), rtol=1e-5)
        dg = (pc.gradient(x + e) - pc.gradient(x - e)) / (2 * step)
        assert np.allclose(dg, H[:, :, k], rtol=1e-4, atol=1e-6 * np.abs(H).max())
    assert np.all(np.linalg.eigvalsh(H) >= -1e-9 * np.abs(H).max())


def test_the_gradient_inside_an_obstacle_is_infinite_along_its_normal_and_never_nan():
    """A solver's trial point may lie inside (nonlinear CG): ``-inf`` along ``n``, 0 across."""
    plane = Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    pc, x = _points_near([plane])
    x[:3, 2] = -1e-4  # three points below the plane
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "invalid value encountered" from -inf * 0
        g = pc.gradient(x)
    assert not np.isnan(g).any()
    assert np.all(g[:3, 2] == -np.inf) and np.all(g[:3, :2] == 0.0)
    assert np.all(np.isfinite(g[3:]))


def test_the_sphere_hessian_is_the_psd_part_of_the_exact_one():
    sphere = Sphere((0.0, 0.0, -1.0), 1.0)
    X = np.array([[0.0, 0.0, 5e-4], [0.3, 0.1, 0.0]])
    X[1] = np.array([0.0, 0.0, -1.0]) + (1.0 + 4e-4) * np.array([0.6, 0.0, 0.8])
    pc = PointSum(ContactPoints(X, np.ones(2), [sphere], contact.ContactSettings(D_HAT, 1.0, 1e-3)))
    pc.begin_step(0.0, 1.0, X)
    H = pc.hessian(X)
    n = (X - [0, 0, -1.0]) / np.linalg.norm(X - [0, 0, -1.0], axis=1)[:, None]
    _, _, b2 = barrier(np.linalg.norm(X - [0, 0, -1.0], axis=1) - 1.0, D_HAT)
    assert np.allclose(H, b2[:, None, None] * n[:, :, None] * n[:, None, :])


def test_the_filter_keeps_a_tenth_of_every_gap_for_a_plane_and_a_sphere():
    keep = contact.FILTER_KEEP
    plane = Plane((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    x, dx = np.array([[0.0, 0.0, 1.0]]), np.array([[0.3, 0.0, -2.0]])
    a = plane.fraction(x, dx, 0.0, keep)[0]
    assert a == pytest.approx((1 - keep) * 1.0 / 2.0)
    assert plane.fraction(x, -dx, 0.0, keep)[0] == 1.0  # moving away: no limit
    sphere = Sphere((0.0, 0.0, -2.0), 1.0)
    a = sphere.fraction(x, dx, 0.0, keep)[0]
    d_new = np.linalg.norm(x + a * dx - [0, 0, -2.0]) - 1.0
    assert d_new == pytest.approx(keep * 2.0, rel=1e-12)
    # a grazing direction that misses the sphere is not limited
    assert sphere.fraction(x, np.array([[5.0, 0.0, 0.0]]), 0.0, keep)[0] == 1.0


BOX = 0.2


def block_scene(**changes):
    """A 0.2 m neo-Hookean cube resting on (or dropped on) the plane ``z = -gap``."""
    data = {
        "mesh": {"generator": "box", "size": [BOX] * 3, "resolution": 0.05},
        "material": {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
                     "density": 1000.0},
        "time": {"integrator": "implicit-euler", "dt": 1 / 60, "steps": 45},
        "gravity": {"acceleration": [0.0, 0.0, -9.81]},
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -0.02], "normal": [0.0, 0.0, 1.0]}],
        "output": {"xdmf": False},
    }
    for dotted, value in changes.items():
        section, _, key = dotted.partition(".")
        if key:
            target = data[section][0] if isinstance(data[section], list) else data[section]
            target[key] = value
        else:
            data[section] = value
    return parse_scene(data, ROOT)


WEIGHT = 1000.0 * BOX**3 * 9.81


@pytest.mark.parametrize("method", ["fem", "mass-spring"])
def test_a_dropped_block_never_penetrates_and_rests_on_its_weight(method, tmp_path):
    changes = {} if method == "fem" else {"discretization": {"method": "mass-spring"}}
    result = run(block_scene(**changes), tmp_path / "out", MPI.COMM_WORLD)
    rows = result.rows
    assert result.status == "ok"
    assert min(r["min_distance"] for r in rows) > 0
    assert result.summary["contact"]["min_distance"] == pytest.approx(
        min(r["min_distance"] for r in rows))
    assert max(r["contact_force_z"] for r in rows) > 2 * WEIGHT  # the impact
    assert rows[-1]["contact_force_z"] == pytest.approx(WEIGHT, rel=0.01)
    assert abs(rows[-1]["momentum_z"]) < 1e-3 * 1000.0 * BOX**3  # at rest: |v| < 1 mm/s


SLOPE = math.radians(30.0)
G_SLOPE = [9.81 * math.sin(SLOPE), 0.0, -9.81 * math.cos(SLOPE)]


def _slope(mu, tmp_path, steps=30):
    """The block on a 30 degree slope (gravity tilted), starting at its resting gap."""
    scene = block_scene(**{"gravity.acceleration": G_SLOPE, "time.steps": steps,
                           "obstacle.friction": mu, "obstacle.point": [0.0, 0.0, -3.2e-4],
                           "output.probes": {"foot": [0.1, 0.1, 0.0]}})
    return run(scene, tmp_path / f"mu{mu}", MPI.COMM_WORLD).rows


@pytest.mark.parametrize("mu", [0.0, 0.2, 0.4])
def test_a_block_slides_down_a_slope_with_g_sin_minus_mu_cos(mu, tmp_path):
    rows = _slope(mu, tmp_path)
    mass = 1000.0 * BOX**3
    t = np.array([r["t"] for r in rows])
    v = np.array([r["momentum_x"] for r in rows]) / mass
    late = t >= 0.2  # after the contact has formed
    a = np.polyfit(t[late], v[late], 1)[0]
    expected = 9.81 * (math.sin(SLOPE) - mu * math.cos(SLOPE))
    assert a == pytest.approx(expected, rel=0.03)
    assert min(r["min_distance"] for r in rows) > 0


def test_a_block_sticks_where_mu_exceeds_tan_theta(tmp_path):
    """Mu = 0.8 > tan 30: the foot of the block creeps slower than ``friction_velocity``.

    That is 1 mm/s, once the shear wave of the suddenly tilted load has passed.
    """
    rows = _slope(0.8, tmp_path, steps=40)
    late = [r for r in rows if r["t"] >= 0.4]
    creep = (late[-1]["foot_ux"] - late[0]["foot_ux"]) / (late[-1]["t"] - late[0]["t"])
    assert abs(creep) < 1e-3
    sliding = _slope(0.4, tmp_path, steps=40)  # the same block sliding: metres per second
    assert sliding[-1]["foot_ux"] - sliding[0]["foot_ux"] > 100 * abs(
        rows[-1]["foot_ux"] - rows[0]["foot_ux"])


def test_a_moving_sphere_pushes_the_block_and_its_force_opposes_the_motion(tmp_path):
    """A sphere moving along x at 0.3 m/s meets the resting block; the block is pushed."""
    scene = block_scene(**{
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -3.2e-4], "normal": [0, 0, 1.0]},
                     {"shape": "sphere", "center": [-0.06, 0.1, 0.1], "radius": 0.05,
                      "velocity": [0.3, 0.0, 0.0]}],
        "time.steps": 30})
    rows = run(scene, tmp_path / "out", MPI.COMM_WORLD).rows
    assert min(r["min_distance"] for r in rows) > 0
    assert rows[-1]["com_x"] > rows[0]["com_x"] + 0.01
    assert max(r["contact_force_x"] for r in rows) > 1.0  # the sphere pushes along +x


def test_the_fem_step_potential_with_contact_friction_and_damping_is_consistent():
    """``g``'s residual is its derivative and the Jacobian the residual's.

    Directional finite differences, with the barrier, friction and Rayleigh terms active, on 1
    or 2 ranks.
    """
    from solver import fem
    from solver.physics.integrators import BDF2, State

    scene = block_scene(**{"obstacle.point": [0.0, 0.0, -2e-4], "obstacle.friction": 0.5,
                           "obstacle.velocity": [0.01, 0.0, 0.0],
                           "damping": {"mass": 2.0, "stiffness": 0.01}})
    model = fem.build(scene, MPI.COMM_WORLD, implicit=True, petsc_options={})
    problem = model.problem
    state = State(*(model.new_vector() for _ in range(4)))
    rng = np.random.default_rng(MPI.COMM_WORLD.rank)
    state.v.setArray(rng.normal(scale=1e-3, size=state.v.getLocalSize()))
    scheme, h = BDF2(), 1 / 60
    y, base = model.new_vector(), model.new_vector()
    scheme.predictor(state, h, y)
    rate = scheme.velocity_map(state, h, base)
    model.begin_step(Step(h, h, 1.0, scheme.inertia_weight(state, h), state.u, y, (rate, base),
                          state.v))
    terms = problem.terms(state.u)
    assert {"contact", "friction", "damping"} <= set(terms) and terms["contact"] > 0
    x = model.new_vector()
    x.setArray(rng.normal(scale=2e-5, size=x.getLocalSize()))
    problem.apply_dirichlet(x)
    direction = model.new_vector()
    direction.setArray(rng.normal(scale=1e-5, size=x.getLocalSize()))
    direction.array[model.constrained_dofs] = 0.0
    b, b2 = model.new_vector(), model.new_vector()
    problem.residual(None, x, b)
    eps = 1e-4
    plus, minus = x.copy(), x.copy()
    plus.axpy(eps, direction)
    minus.axpy(-eps, direction)
    fd = (problem.objective(None, plus) - problem.objective(None, minus)) / (2 * eps)
    assert fd == pytest.approx(b.dot(direction), rel=1e-5)
    problem.jacobian(None, x, problem.J, problem.J)
    Jd = model.new_vector()
    problem.J.mult(direction, Jd)
    problem.residual(None, plus, b)
    problem.residual(None, minus, b2)
    b.axpy(-1.0, b2)
    b.scale(1 / (2 * eps))
    b.axpy(-1.0, Jd)
    assert b.norm() < 1e-4 * Jd.norm()


def hertz_force(delta, E=1e6, nu=0.3, R=0.5):
    """Hertz's force of a rigid sphere on an elastic half-space."""
    return 4.0 / 3.0 * E / (1 - nu**2) * math.sqrt(R) * delta**1.5


def test_a_sphere_pressed_into_a_slab_follows_hertz(tmp_path):
    """Quasi-static indentation on the graded quarter slab (P1) against Hertz.

    The force within 10% of Hertz's and its exponent 1.5 +- 0.1; no penetration.
    """
    from solver.scene import load_scene

    scene = load_scene(ROOT / "demos" / "scenes" / "hertz.toml")
    result = run(scene, tmp_path / "out", MPI.COMM_WORLD)
    assert result.status == "ok"
    rows = result.rows[1:]
    delta = np.array([-r["tip_uz"] for r in rows])
    force = np.array([-4.0 * r["contact_force_z"] for r in rows])  # four quarters
    assert np.all(np.abs(force / hertz_force(delta) - 1.0) < 0.10), force / hertz_force(delta)
    exponent = np.polyfit(np.log(delta[1:]), np.log(force[1:]), 1)[0]
    assert abs(exponent - 1.5) < 0.1
    assert min(r["min_distance"] for r in rows) > 0


@pytest.mark.full  # a minute: 48690 P2 dofs
def test_a_sphere_pressed_into_a_p2_slab_follows_hertz_without_cutbacks(tmp_path):
    """The same indentation with P2 elements (48690 dofs), the default preset, two steps.

    Its contact points are the vertices and edge midpoints of the top face, pushed out of the
    advancing sphere and filtered like P1's; within 10% of Hertz, no cutback.
    """
    from solver.scene import load_scene

    scene = with_changes(load_scene(ROOT / "demos" / "scenes" / "hertz.toml"),
                         {"discretization.degree": 2, "time.steps": 2})
    result = run(scene, tmp_path / "out", MPI.COMM_WORLD)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    assert result.summary["solver"]["resolved_preset"] == "newton-lu"
    rows = result.rows[1:]
    delta = np.array([-r["tip_uz"] for r in rows])
    force = np.array([-4.0 * r["contact_force_z"] for r in rows])
    assert np.all(np.abs(force / hertz_force(delta) - 1.0) < 0.10), force / hertz_force(delta)
    assert min(r["min_distance"] for r in rows) > 0


@pytest.mark.serial
def test_one_and_two_ranks_give_the_same_contact_history(tmp_path):
    """Contact points on the partition boundary are counted once: the rows agree to round-off."""
    from solver.io.output import parse_steps

    columns = ("contact_force_z", "min_distance", "com_z", "newton_its")
    rows = {}
    for np_ in (1, 2):
        out = tmp_path / f"np{np_}"
        proc = run_cli("run", str(ROOT / "demos" / "scenes" / "drop.toml"), "--out", str(out),
                       "--steps", "30", np=np_)
        assert proc.returncode == 0, proc.stderr
        rows[np_] = parse_steps(out / "steps.csv")
    for a, b in zip(rows[1], rows[2], strict=True):
        for c in columns:
            scale = WEIGHT if c.startswith("contact") else 1.0
            assert a[c] == pytest.approx(b[c], rel=1e-7, abs=1e-9 * scale), (a["step"], c)
    assert max(r["contact_force_z"] for r in rows[2]) > WEIGHT


CONVEYOR_MU = 0.5


def _conveyor(tmp_path, shape, block_velocity=0.0, steps=30):
    """The block resting on a plane, or on the top of a 5 m sphere, moving at +1 m/s."""
    ground = ({"shape": "plane", "point": [0.0, 0.0, -3.2e-4], "normal": [0.0, 0.0, 1.0]}
              if shape == "plane" else
              {"shape": "sphere", "center": [0.1, 0.1, -5.0 - 3.2e-4], "radius": 5.0})
    scene = block_scene(**{"obstacle": [{**ground, "velocity": [1.0, 0.0, 0.0],
                                         "friction": CONVEYOR_MU}],
                           "time.steps": steps, "time.dt": 0.01,
                           "initial": {"velocity": [block_velocity, 0.0, 0.0]}})
    rows = run(scene, tmp_path / f"{shape}{block_velocity}", MPI.COMM_WORLD).rows
    mass = 1000.0 * BOX**3
    return (np.array([r["t"] for r in rows]),
            np.array([r["momentum_x"] for r in rows]) / mass, rows)


def test_a_conveyor_carries_the_block_at_mu_g_then_at_its_own_speed(tmp_path):
    """Kinetic friction accelerates the block at ``mu g`` until it moves with the belt."""
    t, v, rows = _conveyor(tmp_path, "plane")
    sliding = (t > 0.03) & (v < 0.8)  # after the first steps, before it catches up
    a = np.polyfit(t[sliding], v[sliding], 1)[0]
    assert a == pytest.approx(CONVEYOR_MU * 9.81, rel=0.05), f"a = {a}"
    assert v[-1] == pytest.approx(1.0, abs=0.02), f"carried at {v[-1]} m/s"
    assert min(r["min_distance"] for r in rows) > 0


def test_a_moving_sphere_carries_the_block_at_most_at_mu_g(tmp_path):
    """A 5 m sphere moving at 1 m/s carries the block to its own speed.

    The block bounces (it starts off its resting gap) and, while slower than the sphere, sits
    on its trailing side, whose normal pushes back: its mean acceleration until it catches up
    lies below Coulomb's ``mu g`` and not far below it.
    """
    t, v, rows = _conveyor(tmp_path, "sphere", steps=50)
    caught = int(np.argmax(v >= 0.95))
    mean = v[caught] / t[caught]
    assert 0.85 * CONVEYOR_MU * 9.81 < mean < 1.02 * CONVEYOR_MU * 9.81, f"mean a = {mean}"
    assert np.mean(v[t >= 0.4]) == pytest.approx(1.0, abs=0.05), f"carried at {v[-5:]}"
    assert min(r["min_distance"] for r in rows) > 0


def test_a_block_thrown_against_the_belt_decelerates_at_mu_g(tmp_path):
    """Relative to the belt the block slides back at 2 m/s; friction slows it at ``mu g``."""
    t, v, _ = _conveyor(tmp_path, "plane", block_velocity=-1.0, steps=20)
    sliding = (t > 0.03) & (v < 0.0)
    a = np.polyfit(t[sliding], v[sliding], 1)[0]
    assert a == pytest.approx(CONVEYOR_MU * 9.81, rel=0.05), f"a = {a}"


START_CASES = {
    # at rest without gravity, then a sphere arrives: the first step needs no iteration
    "at rest, then struck": ({"obstacle": [{"shape": "sphere", "center": [-0.065, 0.1, 0.1],
                                            "radius": 0.05, "velocity": [1.0, 0.0, 0.0]}]}),
    # free flight without gravity: the predictor is exact until the block meets the ground
    "free flight, then landing": ({"obstacle.point": [0.0, 0.0, -0.015],
                                   "initial": {"velocity": [0.0, 0.0, -1.0]}}),
}


@pytest.mark.parametrize("preset", [pytest.param(p, marks=pytest.mark.full) if p == "ncg" else p
                                    for p in PRESET_NAMES])  # ncg: a minute a case
@pytest.mark.parametrize("case", list(START_CASES))
def test_every_preset_survives_steps_without_iterations_followed_by_a_contact(case, preset,
                                                                              tmp_path):
    """A kept preconditioner is never taken from a matrix that was never assembled."""
    scene = with_changes(block_scene(**START_CASES[case], **{
        "time.steps": 2, "time.dt": 0.01, "solver": {"preset": preset}}), {"gravity": None})
    result = run(scene, tmp_path / "out", MPI.COMM_WORLD)
    its = [int(r["newton_its"]) for r in result.rows[1:]]
    assert result.status == "ok", (case, preset, result.summary["status"])
    assert its[0] == 0 and max(its) > 0, f"{case}, {preset}: Newton its per step {its}"
    assert min(r["min_distance"] for r in result.rows) > 0


def test_a_landing_block_has_friction_in_its_first_contact_step(tmp_path):
    """Landing at 3.1 m/s with 0.3 m/s sideways, the first contact step has friction.

    Its normal force is refreshed at the solution; the friction is bounded by Coulomb's
    ``mu N``, and the block's sideways momentum changes by exactly ``h`` times it (implicit
    Euler: the only horizontal force is the friction).
    """
    mu, h = 0.3, 1 / 60
    scene = block_scene(**{"obstacle.friction": mu, "obstacle.point": [0.0, 0.0, -0.03],
                           "initial": {"velocity": [0.3, 0.0, -3.1]}, "time.steps": 4})
    rows = run(scene, tmp_path / "out", MPI.COMM_WORLD).rows
    k = next(i for i, r in enumerate(rows) if r["contact_force_z"] > 1.0)
    first = rows[k]
    assert first["contact_force_x"] < -0.1 * mu * first["contact_force_z"], first
    assert abs(first["contact_force_x"]) <= mu * first["contact_force_z"] * 1.02
    change = first["momentum_x"] - rows[k - 1]["momentum_x"]
    assert change == pytest.approx(h * first["contact_force_x"], rel=1e-6)


# -- the IPC paper's slope: tan(theta) = 0.5, mu = 0.5 sticks, mu = 0.49 slides -------------------

TAN_SLOPE = math.atan(0.5)
STIFF = {"model": "neo-hookean", "youngs_modulus": 1e9, "poisson_ratio": 0.3, "density": 1000.0}


@pytest.fixture(scope="module")
def resting_gap(tmp_path_factory):
    """The smallest gap of the stiff block at rest under the slope's normal load (settled)."""
    scene = block_scene(**{"gravity.acceleration": [0.0, 0.0, -9.81 * math.cos(TAN_SLOPE)],
                           "time.steps": 60, "obstacle.point": [0.0, 0.0, -3.46e-4],
                           "material": STIFF, "damping": {"mass": 20.0}})
    rows = run(scene, tmp_path_factory.mktemp("settle") / "out", MPI.COMM_WORLD).rows
    assert rows[-1]["contact_force_z"] == pytest.approx(
        WEIGHT * math.cos(TAN_SLOPE), rel=1e-6), "settled"
    return rows[-1]["min_distance"]


def _ipc_slope(mu, gap, out):
    """2.5 s of the stiff block on the slope ``tan(theta) = 0.5``, released at its resting gap."""
    g = 9.81
    scene = block_scene(**{"gravity.acceleration": [g * math.sin(TAN_SLOPE), 0.0,
                                                    -g * math.cos(TAN_SLOPE)],
                           "time.steps": 150, "obstacle.friction": mu,
                           "obstacle.point": [0.0, 0.0, -gap], "material": STIFF,
                           "contact": {"friction_velocity": 1e-5}})
    rows = run(scene, out, MPI.COMM_WORLD).rows
    return rows[-1]["t"], rows[-1]["com_x"] - rows[0]["com_x"], rows


def test_the_block_sticks_on_a_slope_of_tan_theta_equal_to_mu(resting_gap, tmp_path):
    """``mu = tan(theta) = 0.5``: friction holds the block from the first step.

    Coulomb's limit is reached exactly, so the block creeps at the smoothing speed plus what
    the first step's settling gives it: well under a millimetre in 2.5 s.
    """
    t, slide, rows = _ipc_slope(0.5, resting_gap, tmp_path / "out")
    assert t == pytest.approx(2.5)
    assert abs(slide) < 0.5e-3, slide
    assert min(r["min_distance"] for r in rows) > 0


def test_the_block_slides_on_that_slope_where_mu_is_below_tan_theta(resting_gap, tmp_path):
    """``mu = 0.49``: ``x = a t^2 / 2`` with ``a = g (sin - mu cos) = 0.0877 m/s^2`` (within 2%)."""
    mu = 0.49
    t, slide, _ = _ipc_slope(mu, resting_gap, tmp_path / "out")
    a = 9.81 * (math.sin(TAN_SLOPE) - mu * math.cos(TAN_SLOPE))
    assert a == pytest.approx(0.0877, abs=1e-4)
    assert slide == pytest.approx(0.5 * a * t**2, rel=0.02)


def test_the_drop_takes_few_newton_iterations_per_step_at_its_impacts(tmp_path):
    """``demos/scenes/drop.toml`` with the default preset: median <= 3, at most 10 per step.

    The bounces enter the barrier zone from far outside it, where the Newton model knows
    nothing of the barrier; each step must still converge like a free-flight one.
    """
    result = run(load_scene(ROOT / "demos" / "scenes" / "drop.toml"), tmp_path / "out",
                 MPI.COMM_WORLD)
    its = [int(r["newton_its"]) for r in result.rows[1:]]
    touching = [n for n, r in zip(its, result.rows[1:], strict=True) if r["contact_force_z"] > 0]
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    assert len(touching) > 20, "the drop bounces, then rests"
    assert np.median(its) <= 3 and max(its) <= 10, its
