"""Integrators and hard cases: orders, blow-up, cutbacks, inversion, rotation, dt = 1 s."""

from __future__ import annotations

from mpi4py import MPI

import dolfinx.fem
import numpy as np
import pytest
import ufl
from conftest import make_scene

from solver.physics import kinematics
from solver.simulation import run

BEAM = {"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.1}


def material(model="neo-hookean", E=5e5, nu=0.35):
    return {"model": model, "youngs_modulus": E, "poisson_ratio": nu, "density": 1000.0}


def corner_after(integrator, dt, out, T=0.5):
    scene = make_scene(
        material=material("stvk", 1e5, 0.3), dirichlet=None, gravity=None, mesh=BEAM,
        initial={"angular_velocity": [0.0, 0.0, 2.0], "center": [0.5, 0.05, 0.05]},
        time={"integrator": integrator, "dt": dt, "end": T},
        output={"xdmf": False, "probes": {"corner": [1.0, 0.1, 0.1]}},
    )
    result = run(scene, out)
    assert result.status == "ok"
    return np.array(result.summary["probes"]["corner"])


def test_time_orders_of_implicit_euler_and_bdf2(shared_tmp):
    # a spinning free beam (smooth, nonlinear: it stretches); reference: BDF2 at T/512
    T = 0.5
    ref = corner_after("bdf2", T / 512, shared_tmp)
    levels = np.array([16, 32, 64])
    for integrator, (lo, hi), bound in (("implicit-euler", (0.8, 1.2), 6e-3),
                                         ("bdf2", (1.7, 2.7), 3e-4)):
        errors = np.array([np.linalg.norm(corner_after(integrator, T / n, shared_tmp) - ref)
                           for n in levels])
        order = np.polyfit(np.log(T / levels), np.log(errors), 1)[0]
        assert lo < order < hi, f"{integrator}: observed order {order:.2f}, errors {errors}"
        assert errors[-1] < bound, f"{integrator}: finest error {errors[-1]:.2e}"


def cantilever(integrator, dt, steps, **extra):
    sections = {"material": material(), "mesh": BEAM,
                "discretization": {"degree": 1, "mass": "lumped" if "explicit" in integrator
                                   or "symplectic" in integrator else "consistent"},
                "time": {"integrator": integrator, "dt": dt, "steps": steps}}
    return make_scene(**{**sections, **extra})


def test_explicit_euler_blows_up_where_implicit_euler_is_stable(shared_tmp):
    exp = run(cantilever("explicit-euler", 1e-3, 200, output={"xdmf": True}), shared_tmp / "e")
    assert exp.status == "blew-up"
    assert 1 < exp.summary["steps"] < 200
    energies = np.array([r["total_energy"] for r in exp.rows])
    assert np.all(np.isfinite(energies)), "nothing non-finite is recorded"
    if MPI.COMM_WORLD.rank == 0:
        import meshio

        with meshio.xdmf.TimeSeriesReader(str(shared_tmp / "e" / "displacement.xdmf")) as r:
            r.read_points_cells()
            for k in range(r.num_steps):
                assert np.all(np.isfinite(r.read_data(k)[1]["displacement"]))
    for dt in (1e-3, 1e-1):
        imp = run(cantilever("implicit-euler", dt, 5), shared_tmp / "i")
        assert imp.status == "ok"
        e = np.array([r["total_energy"] for r in imp.rows])
        assert np.all(np.diff(e) <= 1e-10 * np.abs(e).max()), f"dt {dt}: energy rose"


def test_symplectic_euler_is_bounded_below_its_stability_limit(shared_tmp):
    result = run(cantilever("symplectic-euler", 2e-4, 100), shared_tmp)
    assert result.status == "ok"
    tip = result.summary["probes"]["tip"][2]
    assert -0.01 < tip < 0.0, f"tip {tip}: falling, bounded"


def hard(max_cutbacks):
    return make_scene(material=material(E=1e5), mesh={**BEAM, "resolution": 0.05},
                      time={"integrator": "implicit-euler", "dt": 0.5, "steps": 2,
                            "max_cutbacks": max_cutbacks})


def test_failed_steps_are_cut_back_and_visible(shared_tmp):
    result = run(hard(8), shared_tmp, merit="residual")  # the merit that fails at dt = 0.5
    assert result.status == "ok"
    rows = result.rows[1:]
    cut = sum(r["cutbacks"] for r in rows)
    assert cut == result.summary["cutbacks"] > 0
    dts = np.array([r["dt"] for r in rows])
    assert dts.max() <= 0.5 and dts.min() < 0.5
    assert result.rows[-1]["t"] == pytest.approx(1.0, rel=1e-12)
    assert result.summary["solver"]["reasons"]["DIVERGED_MAX_IT"] == cut


def test_cutback_limit_is_a_status(shared_tmp):
    # with 50 Newton iterations the residual merit fails at dt = 0.5 and at 0.25
    result = run(hard(1), shared_tmp, merit="residual", petsc_options={"snes_max_it": "50"})
    assert result.status == "cutback-limit"
    assert len(result.rows) == 1, "the failed step is not recorded"


def volume(u):
    F = kinematics.deformation_gradient(u)
    form = dolfinx.fem.form(kinematics.volume_ratio(F) * ufl.dx(domain=u.function_space.mesh))
    return MPI.COMM_WORLD.allreduce(dolfinx.fem.assemble_scalar(form), op=MPI.SUM)


def inverted(model):
    return make_scene(material=material(model, 1e5), dirichlet=None, gravity=None, mesh=BEAM,
                      initial={"reflect": {"point": [0.5, 0.05, 0.05], "normal": [1, 0, 0]}},
                      time={"integrator": "implicit-euler", "dt": 0.01, "steps": 30})


def test_stable_neo_hookean_recovers_from_an_inverted_start(shared_tmp):
    result = run(inverted("stable-neo-hookean"), shared_tmp)
    assert result.status == "ok"
    assert volume(result.displacement) == pytest.approx(0.01, rel=0.01)


def test_neo_hookean_inverted_start_stops_with_a_clear_status(shared_tmp):
    result = run(inverted("neo-hookean"), shared_tmp)
    assert result.status == "cutback-limit"
    assert result.summary["solver"]["reasons"] == {"DIVERGED_FNORM_NAN": 9}
    assert np.all(np.isfinite(result.summary["probes"]["tip"]))


@pytest.mark.parametrize("degree", [1, 2])
def test_twisting_beam_two_full_turns(shared_tmp, degree):
    scene = make_scene(
        material=material(), gravity=None, mesh=BEAM, discretization={"degree": degree},
        dirichlet=[{"group": "xmin"},
                   {"group": "xmax", "rotation": {"axis": [1, 0, 0], "center": [1, 0.05, 0.05],
                                                  "rate": 2 * np.pi}}],
        time={"integrator": "implicit-euler", "dt": 0.05, "steps": 40},
        output={"xdmf": False, "probes": {"corner": [1.0, 0.1, 0.1], "mid": [0.5, 0.1, 0.1]}},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    quarter = result.rows[5]  # t = 0.25 s: the end has turned by 90 degrees
    assert quarter["corner_uy"] == pytest.approx(-0.1, abs=1e-12)
    assert quarter["corner_uz"] == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(result.summary["probes"]["corner"], 0.0, atol=1e-12), "two full turns"
    twist = [r["mid_uy"] for r in result.rows]
    assert max(np.abs(twist)) > 0.05, "the middle of the beam twisted too"


@pytest.mark.parametrize("E", [1e3, 1e5, 1e7, 1e9])
def test_one_second_steps_converge_for_every_stiffness(shared_tmp, E):
    result = run(cantilever("implicit-euler", 1.0, 3, material=material(E=E)), shared_tmp)
    assert result.status == "ok" and result.summary["cutbacks"] == 0, result.summary["solver"]


def test_free_flight_conserves_linear_momentum(shared_tmp):
    scene = make_scene(
        material=material(), dirichlet=None, gravity=None, mesh=BEAM,
        initial={"velocity": [0.3, -0.2, 0.1], "angular_velocity": [1.0, 2.0, 3.0],
                 "center": [0.5, 0.05, 0.05]},
        time={"integrator": "implicit-euler", "dt": 1 / 24, "steps": 24},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    p = np.array([[r[f"momentum_{c}"] for c in "xyz"] for r in result.rows])
    drift = np.abs(p - p[0]).max() / np.linalg.norm(p[0])
    assert drift < 1e-9, f"momentum drift {drift:.2e}"
    assert result.rows[-1]["kinetic"] < result.rows[0]["kinetic"], "implicit Euler dissipates"


def test_linear_ramp_of_a_dirichlet_group(shared_tmp):
    scene = make_scene(
        material=material("linear"), gravity=None, mesh=BEAM,
        dirichlet=[{"group": "xmin"},
                   {"group": "xmax", "displacement": [0.05, 0.0, 0.0], "ramp": 0.25}],
        time={"integrator": "implicit-euler", "dt": 0.05, "steps": 8},
        output={"xdmf": False, "probes": {"corner": [1.0, 0.1, 0.1]}},
    )
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    for row in result.rows:
        assert row["corner_ux"] == pytest.approx(0.05 * min(1.0, row["t"] / 0.25), abs=1e-14)


@pytest.mark.parametrize("nu", [0.49, 0.499])
def test_near_incompressible_runs_complete(shared_tmp, nu):
    scene = cantilever("implicit-euler", 1 / 60, 4, material=material(nu=nu),
                       discretization={"degree": 2})
    result = run(scene, shared_tmp)
    assert result.status == "ok"


class Spring1D:
    """One dof of unit mass on a spring ``k`` under a force ``f`` scaled by the load factor.

    ``g(x) = w/2 (x - y)^2 + k/2 x^2 - s f x``, minimised exactly.
    """

    constrained_dofs = np.zeros(0, dtype=np.int32)

    def __init__(self, k, f):
        self.k, self.f = k, f

    def new_vector(self):
        from petsc4py import PETSc

        return PETSc.Vec().createWithArray(np.zeros(1), comm=PETSc.COMM_SELF)

    def begin_step(self, step):
        self.s, self.w = step.load_factor, step.weight
        self.y = step.predictor.getArray(readonly=True)[0]

    def apply_dirichlet(self, x):
        pass

    def finite_energy(self, x):
        return True

    def repair(self, x):
        pass

    def safe_start(self, u, x):
        return True

    def solve(self, x):
        from types import SimpleNamespace

        x.setValue(0, (self.w * self.y + self.s * self.f) / (self.w + self.k))
        return SimpleNamespace(converged=True, interrupted=False, newton_its=1, ksp_its=1,
                               reason_name="EXACT", wall_s=0.0)

    def all_finite(self, vecs):
        return True


def test_bdf2_reproduces_a_quadratic_motion_exactly():
    """BDF2 reproduces u = t^2 (u'' = f = 2, unit mass) to round-off.

    Started from the exact history it is exact for quadratics.
    """
    from solver.physics.integrators import BDF2
    from solver.timeloop import Stepper

    h, t0 = 0.1, 0.3
    stepper = Stepper(Spring1D(k=0.0, f=2.0), BDF2(), t_end=10.0, t=t0)
    s = stepper.state
    s.u.setValue(0, t0**2)
    s.v.setValue(0, 2 * t0)
    s.u_prev.setValue(0, (t0 - h) ** 2)
    s.v_prev.setValue(0, 2 * (t0 - h))
    s.h_prev = h
    for n in range(1, 6):
        outcome = stepper.attempt(h)
        assert outcome.failure is None
        stepper.accept(h)
        t = t0 + n * h
        assert s.u.getValue(0) == pytest.approx(t**2, rel=1e-13), f"u at t = {t}"
        assert s.v.getValue(0) == pytest.approx(2 * t, rel=1e-13), f"v at t = {t}"


def test_implicit_euler_is_not_exact_for_the_same_motion():
    from solver.physics.integrators import ImplicitEuler
    from solver.timeloop import Stepper

    stepper = Stepper(Spring1D(k=0.0, f=2.0), ImplicitEuler(), t_end=1.0)
    stepper.attempt(0.1)
    stepper.accept(0.1)
    assert stepper.state.u.getValue(0) == pytest.approx(2 * 0.1**2), "u_1 = h^2 f, not h^2"


def test_quasi_static_ramps_the_load_and_has_no_inertia():
    """A spring k = 4 under f = 2 ramped to t_end = 1: u(t) = (t / t_end) f / k, v = 0."""
    from solver.physics.integrators import QuasiStatic
    from solver.timeloop import Stepper

    stepper = Stepper(Spring1D(k=4.0, f=2.0), QuasiStatic(), t_end=1.0)
    stepper.state.v.setValue(0, 7.0)  # an initial velocity is ignored: no inertia
    for n in range(1, 5):
        stepper.attempt(0.25)
        stepper.accept(0.25)
        assert stepper.state.u.getValue(0) == pytest.approx(0.25 * n * 2.0 / 4.0, rel=1e-14)
        assert stepper.state.v.getValue(0) == 0.0
    assert QuasiStatic().load_factor(2.0, 1.0) == 1.0, "full load after t_end"


def _projectile(out, **time):
    """A free block falling from rest: ``u_z = -g t^2/2`` at every node, rigidly."""
    scene = make_scene(
        material=material("neo-hookean", 1e5, 0.3), dirichlet=None,
        mesh={"generator": "box", "size": [0.2, 0.2, 0.2], "resolution": 0.1},
        time={"integrator": "bdf2", "end": 0.5, **time},
        output={"xdmf": False, "probes": {"corner": [0.2, 0.2, 0.2]}},
    )
    result = run(scene, out)
    assert result.status == "ok"
    exact = -9.81 * 0.5**2 / 2
    return result.summary, abs(result.summary["probes"]["corner"][2] - exact) / abs(exact)


def test_a_tolerance_meets_itself_in_fewer_steps_than_the_fixed_step_that_does(shared_tmp):
    """BDF2 on the projectile, relative tolerance 1e-3 and ``dt`` = 0.02 s as the largest step.

    Fixed steps keep the first (implicit-Euler) step's error: 2.4e-3 at 0.02 s, which misses
    the tolerance. The error control takes a short first step and doubles it back to ``dt``,
    meeting the tolerance with fewer steps than the first fixed step that meets it.
    """
    tol = 1e-3
    adaptive, error = _projectile(shared_tmp / "a", dt=0.02, tolerance=tol)
    assert error <= tol and adaptive["rejected_steps"] > 0
    assert adaptive["smallest_dt"] < 0.02 / 8
    for n in (25, 50, 100, 200):
        fixed, fixed_error = _projectile(shared_tmp / f"f{n}", dt=0.5 / n)
        if fixed_error <= tol:
            break
    assert fixed_error <= tol and adaptive["steps"] < fixed["steps"], (adaptive["steps"], n)
