"""The mass-spring reference model: a single spring, derivatives, recurrences, FEM agreement."""

from __future__ import annotations

import json

from mpi4py import MPI

import numpy as np
import pytest
from conftest import beam_scene, make_scene, run_cli, write_scene

from solver.mass_spring import MassSpringModel, NetworkSetup, SpringEnergy, Springs
from solver.physics.integrators import ExplicitEuler, ImplicitEuler, State, SymplecticEuler
from solver.physics.network import spring_network
from solver.physics.terms import Step
from solver.simulation import run
from solver.timeloop import Stepper

K, M, L0 = 400.0, 2.0, 1.0
OMEGA = np.sqrt(2 * K / M)  # two equal masses: reduced mass M/2


def two_masses(damping=0.0):
    """Two masses on one spring; ``damping``: a dashpot of that coefficient along it."""
    points = np.array([[0.0, 0.0, 0.0], [L0, 0.0, 0.0]])
    springs = Springs(np.array([0]), np.array([1]), np.array([L0]), np.array([K]))
    return MassSpringModel(points, springs, np.array([M, M]), NetworkSetup(damping=damping))


def oscillate(integrator, h, steps, amplitude=0.01, damping=0.0):
    """Stretch the spring by ``amplitude`` and release; return the energies per step."""
    model = two_masses(damping)
    model.rtol = 1e-13
    stepper = Stepper(model, integrator, t_end=steps * h)  # the time loop's public step
    u = stepper.state.u.array
    u[[0, 3]] = [-amplitude / 2, amplitude / 2]
    energies, positions = [], []
    for _ in range(steps + 1):
        e = model.energies(stepper.state.u, stepper.state.v)
        energies.append(e["kinetic"] + e["elastic"])
        positions.append(u[3] - u[0])
        outcome = stepper.attempt(h)
        assert outcome.failure is None, outcome
        stepper.accept(h)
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


def test_spring_damping_derivatives_and_dissipation():
    model = two_masses(3.0)
    state = State(*(model.new_vector() for _ in range(4)))
    state.u.array[:] = [0.0, 0.0, 0.0, 0.01, 0.002, 0.0]
    u0 = state.u.array.copy()
    model.begin_step(Step(0.01, 0.01, 1.0, 1e4, state.u, model.new_vector(), v_start=state.v))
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


def test_a_reflected_start_is_reflected(shared_tmp):
    """``[initial] reflect`` mirrors the network: an isometry (no spring energy), mirrored COM."""
    scene = make_scene(discretization={"method": "mass-spring"}, dirichlet=None, gravity=None,
                       initial={"reflect": {"point": [0.0, 0.0, 0.0], "normal": [1.0, 0.0, 0.0]}},
                       time={"integrator": "implicit-euler", "dt": 0.01, "steps": 2})
    result = run(scene, shared_tmp)
    first = result.rows[0]
    assert first["com_x"] == pytest.approx(-0.5, abs=1e-12), "the beam [0, 1] mirrored to [-1, 0]"
    assert abs(first["elastic"]) < 1e-20 and result.status == "ok"


def test_mass_spring_restarts_row_for_row(shared_tmp):
    scene = make_scene(discretization={"method": "mass-spring"},
                       time={"integrator": "bdf2", "dt": 1 / 60, "steps": 6})
    full = run(scene, shared_tmp / "full", checkpoint_every=3)
    cut = run(scene, shared_tmp / "cut", restart=shared_tmp / "full")  # from step 6 of 6
    assert cut.rows == full.rows[: len(cut.rows)]
    short = run(make_scene(discretization={"method": "mass-spring"},
                           time={"integrator": "bdf2", "dt": 1 / 60, "steps": 3}),
                shared_tmp / "short", checkpoint_every=3)
    assert short.status == "ok"
    resumed = run(scene, shared_tmp / "resumed", restart=shared_tmp / "short")
    skip = {"wall_s"}
    for a, b in zip(resumed.rows, full.rows, strict=True):
        assert {k: v for k, v in a.items() if k not in skip} == pytest.approx(
            {k: v for k, v in b.items() if k not in skip}, rel=1e-12, abs=1e-15)
    assert resumed.summary["steps"] == 6


def test_what_cannot_apply_to_the_mass_spring_model_is_an_error(shared_tmp):
    from solver.scene import SceneError, with_overrides

    with pytest.raises(SceneError, match=r"\[solver\] does not apply"):
        make_scene(discretization={"method": "mass-spring"}, solver={"preset": "newton-lu"})
    scene = make_scene(discretization={"method": "mass-spring"})
    with pytest.raises(SceneError, match="--preset does not apply"):
        with_overrides(scene, preset="lbfgs")
    with pytest.raises(ValueError, match="PETSc solver options"):
        run(scene, shared_tmp, petsc_options={"snes_rtol": "1e-12"})


def test_mass_spring_fields_go_to_the_output_folder(tmp_path, monkeypatch):
    import meshio

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    run(make_scene(discretization={"method": "mass-spring"},
                   output={"xdmf": True, "probes": {"tip": [1.0, 0.05, 0.05]}}), out,
        comm=MPI.COMM_SELF)
    assert not (tmp_path / "displacement.h5").exists(), "nothing written into the cwd"
    with meshio.xdmf.TimeSeriesReader(str(out / "displacement.xdmf")) as reader:
        points, _ = reader.read_points_cells()
        times = [reader.read_data(k)[0] for k in range(reader.num_steps)]
    assert len(times) == 6 and times[-1] == pytest.approx(5 / 60)
    assert points.shape[1] == 3
