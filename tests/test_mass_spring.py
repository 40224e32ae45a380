"""The mass-spring reference model: a single spring, derivatives, recurrences, FEM agreement."""

from __future__ import annotations

import json

from mpi4py import MPI

import numpy as np
import pytest
from conftest import beam_scene, make_scene, run_cli
from test_cli import write_scene

from solver.integrators import ExplicitEuler, ImplicitEuler, State, SymplecticEuler
from solver.mass_spring import MassSpringModel, SpringEnergy, Springs, _vec, spring_network
from solver.simulation import run

K, M, L0 = 400.0, 2.0, 1.0
OMEGA = np.sqrt(2 * K / M)  # two equal masses: reduced mass M/2


def two_masses():
    points = np.array([[0.0, 0.0, 0.0], [L0, 0.0, 0.0]])
    springs = Springs(np.array([0]), np.array([1]), np.array([L0]), np.array([K]))
    return MassSpringModel(points, springs, np.array([M, M]))


def oscillate(integrator, h, steps, amplitude=0.01, damping=0.0):
    """Stretch the spring by ``amplitude`` and release; return the energies per step."""
    model = two_masses()
    model.set_damping(damping)
    arrays = {k: np.zeros(6) for k in ("u", "v", "up", "vp", "x", "vn", "a", "y")}
    arrays["u"][[0, 3]] = [-amplitude / 2, amplitude / 2]
    state = State(*(_vec(arrays[k]) for k in ("u", "v", "up", "vp")))
    x, vn, y, a = (_vec(arrays[k]) for k in ("x", "vn", "y", "a"))
    energies, positions = [], []
    for _ in range(steps + 1):
        kinetic = 0.5 * float(arrays["v"] @ (model.m3 * arrays["v"]))
        energies.append(kinetic + model.terms(arrays["u"])["elastic"])
        positions.append(arrays["u"][3] - arrays["u"][0])
        model.begin_step(arrays["u"], h)
        if isinstance(integrator, ImplicitEuler):
            converged, _ = model.implicit_step(integrator, state, h, y, arrays["x"], rtol=1e-13)
            assert converged
            integrator.velocity(state, h, x, vn)
        else:
            def accel(u, out):
                out.setArray(model.acceleration(u.getArray(readonly=True), arrays["v"]))

            integrator.step(state, h, accel, a, x, vn)
        state.advance(x, vn, h)
    return np.array(energies), np.array(positions)


def test_single_spring_energy_factors_per_step():
    h = 0.01
    factor = 1 + (OMEGA * h) ** 2
    e, _ = oscillate(ImplicitEuler(), h, 20)
    assert np.allclose(e[1:] / e[:-1], 1 / factor, rtol=1e-6), "implicit Euler: 1/(1+(wh)^2)"
    e, _ = oscillate(ExplicitEuler(), h, 20)
    assert np.allclose(e[1:] / e[:-1], factor, rtol=1e-6), "explicit Euler: 1+(wh)^2"


def test_single_spring_period():
    period = 2 * np.pi / OMEGA
    h = period / 2000
    _, stretch = oscillate(SymplecticEuler(), h, 4000)
    crossings = np.flatnonzero(np.diff(np.sign(stretch)) > 0)  # stretch about the rest length
    measured = (crossings[-1] - crossings[0]) * h / (len(crossings) - 1)
    assert measured == pytest.approx(period, rel=2e-3), f"period {measured} vs {period}"


def test_finite_differences_of_energy_gradient_hessian():
    rng = np.random.default_rng(0)
    points = rng.random((6, 3))
    tets = np.array([[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 5]])
    energy = SpringEnergy(spring_network(points, tets, 1e3), 6)
    x = points + 0.1 * rng.standard_normal((6, 3))
    d = rng.standard_normal((6, 3))
    g = energy.gradient(x).ravel()
    H = energy.hessian(x, clamp=False)
    for eps in (1e-4, 1e-5):
        fd = (energy.value(x + eps * d) - energy.value(x - eps * d)) / (2 * eps)
        assert fd == pytest.approx(g @ d.ravel(), rel=1e-6)
        fd_g = (energy.gradient(x + eps * d) - energy.gradient(x - eps * d)).ravel() / (2 * eps)
        assert np.allclose(fd_g, H @ d.ravel(), rtol=1e-5, atol=1e-6 * np.abs(fd_g).max())
    Hc = energy.hessian(x).toarray()
    assert np.linalg.eigvalsh(Hc).min() > -1e-9 * np.abs(Hc).max(), "clamped Hessian is PSD"


def test_rigid_translation_follows_the_recurrence(shared_tmp):
    h, v0 = 0.05, np.array([1.0, 0.5, 2.0])
    scene = make_scene(dirichlet=None, initial={"velocity": list(v0)},
                       discretization={"method": "mass-spring"},
                       time={"integrator": "implicit-euler", "dt": h, "steps": 5})
    result = run(scene, shared_tmp)
    assert result.status == "ok"
    x, v = np.array([0.5, 0.05, 0.05]), v0.copy()
    for n, row in enumerate(result.rows):
        if n:
            v = v + h * np.array([0, 0, -9.81])
            x = x + h * v
        assert np.allclose([row["com_x"], row["com_y"], row["com_z"]], x, atol=1e-12)
        assert abs(row["elastic"]) < 1e-20


def bar(method, E=1e5):
    # quasi-static uniaxial pull, nu = 1/4 (the spring network's own Poisson ratio)
    return make_scene(
        material={"model": "linear", "youngs_modulus": E, "poisson_ratio": 0.25,
                  "density": 1000.0},
        discretization={"method": method, "degree": 1, "mass": "lumped"}, gravity=None,
        dirichlet=[{"group": "xmin", "components": ["x"], "displacement": [0.0]},
                   {"group": "ymin", "components": ["y"], "displacement": [0.0]},
                   {"group": "zmin", "components": ["z"], "displacement": [0.0]}],
        traction=[{"group": "xmax", "value": [100.0, 0.0, 0.0]}],
        mesh={"generator": "box", "size": [1.0, 0.1, 0.1], "resolution": 0.05},
        time={"integrator": "quasi-static", "dt": 1.0, "steps": 1},
        output={"xdmf": False, "probes": {"end": [1.0, 0.05, 0.05]}},
    )


def test_uniaxial_bar_agrees_with_fem(shared_tmp):
    fem = run(bar("fem"), shared_tmp / "fem").summary["probes"]["end"][0]
    ms = run(bar("mass-spring"), shared_tmp / "ms").summary["probes"]["end"][0]
    exact = 100.0 * 1.0 / 1e5  # sigma L / E
    assert fem == pytest.approx(exact, rel=1e-6), "P1 is exact for uniaxial stress"
    # measured: 4.3% stiffer at h = 0.05 (the mesh is not isotropic)
    assert ms == pytest.approx(fem, rel=0.10), f"mass-spring {ms:.4e} vs FEM {fem:.4e}"


def test_cantilever_bending_disagreement_is_measured(shared_tmp):
    sections = dict(output={"xdmf": False, "probes": {"tip": [1.0, 0.05, 0.05]}},
                    time={"integrator": "quasi-static", "dt": 1.0, "steps": 2},
                    material={"model": "linear", "youngs_modulus": 1e7, "poisson_ratio": 0.25,
                              "density": 1000.0})
    fem = run(make_scene(discretization={"degree": 2}, **sections), shared_tmp / "f")
    ms = run(make_scene(discretization={"method": "mass-spring"}, **sections), shared_tmp / "m")
    ratio = ms.summary["probes"]["tip"][2] / fem.summary["probes"]["tip"][2]
    assert ms.summary["computed_on"] == "rank 0"
    assert not 0.95 < ratio < 1.05, (
        f"bending: mass-spring / FEM P2 = {ratio:.3f} (a documented disagreement)")


@pytest.mark.serial
def test_mass_spring_on_two_ranks_is_computed_on_rank_0(tmp_path):
    data = beam_scene(discretization={"method": "mass-spring"})
    scene = write_scene(tmp_path / "s.toml", data)
    summaries = []
    for np_ in (1, 2):
        proc = run_cli("run", str(scene), "--out", str(tmp_path / f"o{np_}"), np=np_)
        assert proc.returncode == 0, proc.stderr
        summaries.append(json.loads((tmp_path / f"o{np_}" / "summary.json").read_text()))
    assert summaries[1]["computed_on"] == "rank 0" and summaries[1]["versions"]["mpi_ranks"] == 2
    assert summaries[1]["probes"] == summaries[0]["probes"], "the same serial computation"
    assert MPI.COMM_WORLD.size == 1


def test_spring_damping_derivatives_and_dissipation():
    model = two_masses()
    model.set_damping(3.0)
    model.inertia_weight = 1e4
    u0 = np.array([0.0, 0.0, 0.0, 0.01, 0.002, 0.0])
    model.begin_step(u0, 0.01)
    rng = np.random.default_rng(1)
    u, d = u0 + 1e-3 * rng.standard_normal(6), rng.standard_normal(6)
    for eps in (1e-6, 1e-7):
        fd = (model.objective(u + eps * d) - model.objective(u - eps * d)) / (2 * eps)
        assert fd == pytest.approx(model.gradient(u) @ d, rel=1e-6)
        fd_g = (model.gradient(u + eps * d) - model.gradient(u - eps * d)) / (2 * eps)
        assert np.allclose(fd_g, model.hessian(u) @ d, rtol=1e-5, atol=1e-8)
    h = 0.01
    undamped, _ = oscillate(ImplicitEuler(), h, 20)
    damped, _ = oscillate(ImplicitEuler(), h, 20, damping=3.0)
    assert damped[-1] < 0.9 * undamped[-1], "dashpots dissipate energy"
    explicit, _ = oscillate(ExplicitEuler(), 1e-4, 200, damping=3.0)
    assert explicit[-1] < explicit[0], "damping outweighs explicit Euler's growth"
