"""The incremental potential: Taylor tests of its derivatives.

Residual against objective and Jacobian against residual, in random directions, for every
material on P1 and P2, with every energy term on.
"""

from __future__ import annotations

from petsc4py import PETSc

import numpy as np
import pytest
from conftest import make_problem, make_scene

from solver.physics.materials import MATERIALS
from solver.physics.terms import Step
from solver.problem import Problem

EPS = [1e-1, 5e-2, 2.5e-2, 1.25e-2]


def material(model: str) -> dict[str, object]:
    """E = 1e4, nu = 0.3, or for Mooney-Rivlin the same small-strain moduli."""
    if model == "mooney-rivlin":
        mu, bulk = 1e4 / 2.6, 1e4 / 1.2
        return {"model": model, "c10": 0.3 * mu, "c01": 0.2 * mu, "bulk_modulus": bulk,
                "density": 1e3}
    return {"model": model, "youngs_modulus": 1e4, "poisson_ratio": 0.3, "density": 1e3}


def build(model: str, degree: int, mass: str = "consistent") -> Problem:
    scene = make_scene(
        material=material(model),
        discretization={"degree": degree, "mass": mass},
        traction=[{"group": "xmax", "value": [0.0, 50.0, -100.0]}],
        mesh={"generator": "box", "size": [1.0, 0.2, 0.2], "resolution": 0.2},
    )
    p = make_problem(scene)
    p.begin_step(Step(0.0, 0.0, load_factor=1.0, weight=3600.0))
    return p


def random_vec(p: Problem, scale: float, seed: int) -> PETSc.Vec:
    rank = p.comm.rank
    v = p.new_vector()
    rng = np.random.default_rng(seed + 1000 * rank)
    arr = scale * rng.standard_normal(v.getLocalSize())
    arr[p.constrained_dofs] = 0.0
    v.setArray(arr)
    v.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return v


def orders(remainders: list[float]) -> list[float]:
    return [float(np.log(remainders[i] / remainders[i + 1]) / np.log(EPS[i] / EPS[i + 1]))
            for i in range(len(remainders) - 1)]


def taylor_remainders(p: Problem, x: PETSc.Vec, d: PETSc.Vec) -> tuple[float, float, PETSc.Vec,
                                                                        list[float], list[float]]:
    """``g(x)``, ``dg.d``, ``J d`` and the remainders of ``g`` and ``dg`` along ``x + eps d``.

    ``|g(x + eps d) - g - eps dg.d|`` and ``|dg(x + eps d) - dg - eps J d|`` fall like
    ``eps^2`` when the gradient and the Hessian are those of ``g``.
    """
    g0 = p.objective(None, x)
    F0 = p.new_vector()
    p.residual(None, x, F0)
    slope = F0.dot(d)
    p.jacobian(None, x, p.J, p.J)
    Jd = p.new_vector()
    p.J.mult(d, Jd)
    r_obj, r_res = [], []
    xe, Fe = p.new_vector(), p.new_vector()
    for eps in EPS:
        xe.waxpy(eps, d, x)
        r_obj.append(abs(p.objective(None, xe) - g0 - eps * slope))
        p.residual(None, xe, Fe)
        Fe.axpy(-1.0, F0)
        Fe.axpy(-eps, Jd)
        r_res.append(Fe.norm())
    return g0, slope, Jd, r_obj, r_res


@pytest.mark.parametrize("degree", [1, 2])
@pytest.mark.parametrize("model", list(MATERIALS))
def test_taylor_residual_and_jacobian(model, degree):
    p = build(model, degree)
    x = random_vec(p, 0.002, 1)  # small enough that no element inverts (J > 0)
    p.apply_dirichlet(x)
    p.begin_step(Step(0.0, 0.0, load_factor=1.0, weight=3600.0, predictor=random_vec(p, 0.01, 2)))
    d = random_vec(p, 0.002, 3)
    g0, slope, Jd, r_obj, r_res = taylor_remainders(p, x, d)

    assert np.isfinite(g0) and abs(slope) > 0.0
    o_obj = orders(r_obj)
    assert min(o_obj) > 1.9, f"{model} P{degree}: objective remainder orders {o_obj}"
    if model == "linear":  # quadratic energy: the residual is affine, the remainder round-off
        assert max(r_res) < 1e-9 * Jd.norm() * EPS[0], f"linear remainders {r_res}"
    else:
        o_res = orders(r_res)
        assert min(o_res) > 1.9, f"{model} P{degree}: residual remainder orders {o_res}"


def test_lumped_mass_is_diagonal_with_total_mass_and_taylor_exact():
    p = build("stvk", 2, mass="lumped")
    m = p.mass.diagonal()
    total = m.sum() / 3.0
    assert total == pytest.approx(1e3 * 1.0 * 0.2 * 0.2, rel=1e-12)
    assert m.min()[1] > 0.0, "HRZ lumping keeps every P2 mass positive"
    x = random_vec(p, 0.01, 1)
    p.apply_dirichlet(x)
    d = random_vec(p, 0.01, 3)
    F0 = p.new_vector()
    p.residual(None, x, F0)
    g0 = p.objective(None, x)
    xe = p.new_vector()
    rem = []
    for eps in EPS:
        xe.waxpy(eps, d, x)
        rem.append(abs(p.objective(None, xe) - g0 - eps * F0.dot(d)))
    assert min(orders(rem)) > 1.9


def test_gravity_load_is_mass_times_g():
    p = build("linear", 1)
    # f . e_z = int rho g_z dx = rho V g_z for a body of volume V
    ez = p.new_vector()
    arr = np.zeros(ez.getLocalSize())
    arr[2::3] = 1.0
    ez.setArray(arr)
    traction_z = -100.0 * 0.2 * 0.2
    assert p.load.dot(ez) == pytest.approx(1e3 * 0.04 * -9.81 + traction_z, rel=1e-12)


def test_only_declared_terms_are_assembled():
    scene = make_scene(gravity=None)
    p = make_problem(scene)
    assert p.load is None
    x = random_vec(p, 0.01, 1)
    assert set(p.terms(x)) == {"elastic"}
    p.begin_step(Step(0.0, 0.0, weight=1.0, predictor=x))
    assert set(p.terms(x)) == {"elastic", "inertia"}


def test_rigid_body_modes_are_in_the_kernel_of_the_elastic_jacobian():
    scene = make_scene(dirichlet=None, gravity=None,
                       material={"model": "linear", "youngs_modulus": 1e4, "poisson_ratio": 0.3,
                                 "density": 1e3})
    p = make_problem(scene)
    x = p.new_vector()
    x.set(0.0)
    p.jacobian(None, x, p.J, p.J)
    vecs = p.nearnullspace.getVecs()
    assert len(vecs) == 6
    out = p.new_vector()
    for v in vecs:
        p.J.mult(v, out)
        assert out.norm() < 1e-8 * p.J.norm(), "rigid mode not in the kernel"
    for i, v in enumerate(vecs):
        for j, w in enumerate(vecs):
            assert v.dot(w) == pytest.approx(1.0 if i == j else 0.0, abs=1e-12)


@pytest.mark.serial
def test_a_new_material_value_reuses_the_compiled_kernels(tmp_path):
    """E, nu and rho are Constants: a run with other values compiles nothing new.

    Each run is a fresh process with its own, initially empty FFCx cache folder
    (``XDG_CACHE_HOME``); the second run, with another E, nu and rho, must find every form of
    the first in it (the form signatures do not contain the values).
    """
    import os
    import subprocess
    import sys

    from conftest import ROOT, beam_scene, mpi_env, write_scene

    env = {**os.environ, **mpi_env(), "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")

    def compiled_after(E, nu, rho):
        material = {"model": "neo-hookean", "youngs_modulus": E, "poisson_ratio": nu,
                    "density": rho}
        scene = write_scene(tmp_path / f"s{E}.toml", beam_scene(material=material))
        proc = subprocess.run([sys.executable, "-m", "solver", "run", str(scene), "--out",
                               str(tmp_path / f"o{E}"), "--quiet"], env=env, cwd=ROOT,
                              capture_output=True, text=True, timeout=300, check=False)
        assert proc.returncode == 0, proc.stderr
        return sorted(p.name for p in (tmp_path / "cache").rglob("*.so"))

    first = compiled_after(5e5, 0.35, 1000.0)
    assert first, "the first run compiled its forms into the cache folder"
    assert compiled_after(2e6, 0.3, 800.0) == first, "another E, nu, rho: no new kernel"
