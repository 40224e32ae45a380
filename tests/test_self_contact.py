"""Contact of the mesh with itself (``[contact] self``, the IPC Toolkit) and ``[[body]]``.

Closed forms: a block resting on another block on the ground (the ground carries the total
weight); two equal balls colliding head-on (total momentum conserved, the balls never
intersect and fly apart). Runs serially and under ``mpirun -n 2``; one test compares the two.
"""

from __future__ import annotations

import json

from petsc4py import PETSc

import ipctk
import numpy as np
import pytest
from conftest import ROOT, run_cli, write_scene

from solver.contact.band import can_weigh
from solver.io.output import parse_steps
from solver.scene import parse_scene
from solver.simulation import run

RHO, G = 1000.0, 9.81
SHARED = can_weigh(ipctk)
"""Whether the ranks share the pairs out (ipctk 1.6.1; 1.6.0 cannot set a band's areas)."""

MATERIAL = {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
            "density": RHO}
SPRINGS = {"method": "mass-spring", "mass": "lumped"}
"""The mass-spring reference model: the same surface contact on its network's boundary."""


def stacked(steps=40):
    """``meshes/two_blocks.geo``: the upper block 5 mm above the lower one.

    The lower block stands 1 mm above the ground; damping brings both to rest.
    """
    return {
        "mesh": {"file": "meshes/two_blocks.geo", "resolution": 0.05},
        "material": MATERIAL,
        "time": {"integrator": "implicit-euler", "dt": 0.02, "steps": steps},
        "gravity": {"acceleration": [0.0, 0.0, -G]},
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -0.001],
                      "normal": [0.0, 0.0, 1.0]}],
        "contact": {"distance": 1e-3, "self": True},
        "damping": {"mass": 5.0},
        "output": {"xdmf": False},
    }


def balls(v=1.0, E_right=1e5):
    """``meshes/two_balls.geo``: two balls 2 cm apart, thrown at each other at ``v``."""
    return {
        "mesh": {"file": "meshes/two_balls.geo", "resolution": 0.02},
        "material": MATERIAL,
        "time": {"integrator": "implicit-euler", "dt": 0.002, "steps": 40},
        "contact": {"distance": 1e-3, "self": True},
        "body": [{"group": "left", "velocity": [v, 0.0, 0.0]},
                 {"group": "right", "velocity": [-v, 0.0, 0.0],
                  "youngs_modulus": E_right}],
        "output": {"xdmf": False, "probes": {"left": [-0.06, 0.0, 0.0],
                                             "right": [0.06, 0.0, 0.0]}},
    }


def test_a_block_resting_on_a_block_carries_both_weights_to_the_ground(shared_tmp):
    result = run(parse_scene(stacked(), ROOT), shared_tmp)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    weight = RHO * G * (0.2 * 0.2 * 0.1 + 0.16 * 0.14 * 0.1)
    last = result.rows[-1]
    assert last["contact_force_z"] == pytest.approx(weight, rel=1e-3)
    assert last["self_contacts"] > 0, "the upper block rests on the lower one"
    assert all(r["min_distance"] > 0 for r in result.rows), "no pair ever closes"
    # the barriers' energy (ground and blocks) is part of the total
    assert last["contact_energy"] > 0
    assert last["total_energy"] == pytest.approx(
        last["kinetic"] + last["elastic"] + last["potential"] + last["contact_energy"],
        rel=1e-12)
    assert result.summary["self_contact"]["surface_vertices"] > 0


def test_the_mass_spring_model_rests_a_block_on_a_block_by_the_same_contact(shared_tmp):
    scene = {**stacked(), "discretization": SPRINGS}
    del scene["damping"]  # (the FEM's; the network has dashpots along its springs only)
    result = run(parse_scene(scene, ROOT), shared_tmp)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    weight = RHO * G * (0.2 * 0.2 * 0.1 + 0.16 * 0.14 * 0.1)
    assert result.rows[-1]["contact_force_z"] == pytest.approx(weight, rel=1e-3)
    assert all(r["self_contacts"] > 0 for r in result.rows[4:]), "the upper block rests on it"
    assert all(r["min_distance"] > 0 for r in result.rows)
    assert result.summary["self_contact"]["surface_vertices"] > 0


@pytest.mark.parametrize("model", ["fem", "mass-spring"])
def test_a_face_pushed_into_a_gap_by_its_prescribed_motion_is_not_crossed(shared_tmp, model):
    """The step's first guess reaches the moved contact face by a free path.

    The lower block's top face is prescribed to rise 1.5 mm in the step into a 2 mm gap, and
    the blocks start falling at 0.5 m/s (10 mm in the step; the lower one is held by its faces).
    Pulling the whole first
    guess back and then re-applying the face's motion put the upper block's bottom 0.9 mm
    inside the lower block, and the barrier, which sees only distances, kept it there: the
    upper block fell through with its momentum. It must stop on the face.
    """
    scene = {
        "mesh": {"file": str(ROOT / "tests" / "data" / "pressed_blocks.geo"),
                 "resolution": 0.05},
        "material": MATERIAL,
        "time": {"integrator": "implicit-euler", "dt": 0.02, "steps": 1},
        "dirichlet": [{"group": "bottom"},
                      {"group": "top", "displacement": [0.0, 0.0, 0.0015], "ramp": 0.02}],
        "initial": {"velocity": [0.0, 0.0, -0.5]},
        "contact": {"distance": 1e-4, "self": True},
        "output": {"xdmf": False, "probes": {"low": [0.1, 0.1, 0.1025]}},
    }
    if model == "mass-spring":
        scene["discretization"] = SPRINGS
    result = run(parse_scene(scene, ROOT), shared_tmp)
    assert result.status == "ok"
    row = result.rows[-1]
    assert 0.102 + row["low_uz"] > 0.1015, "the upper block's bottom is above the moved face"
    upper = RHO * 0.16 * 0.14 * 0.1
    assert abs(row["momentum_z"]) < 0.1 * upper * 0.5, "the face stopped the falling block"


def test_two_balls_head_on_conserve_momentum_never_intersect_and_part(shared_tmp):
    result = run(parse_scene(balls(), ROOT), shared_tmp)
    assert result.status == "ok"
    rows = result.rows
    mass = RHO * 2 * (4 / 3) * np.pi * 0.05**3
    p = np.array([[r[f"momentum_{c}"] for c in "xyz"] for r in rows])
    assert np.abs(p - p[0]).max() < 1e-9 * mass * 1.0, "no external force: p constant"
    assert max(r["self_contacts"] for r in rows) > 0, "they touched"
    assert all(r["min_distance"] > 0 for r in rows)
    left = [r["left_ux"] for r in rows]
    right = [r["right_ux"] for r in rows]
    assert max(left) > 0.01 and left[-1] < max(left) - 1e-3, "the left ball came and went back"
    assert min(right) < -0.01 and right[-1] > min(right) + 1e-3
    # equal balls: the centres move symmetrically (the meshes differ by their facets)
    assert left[-1] == pytest.approx(-right[-1], rel=0.1)
    # once apart they fly freely (vibrating): Newton's two iterations a step, where a line
    # search on g's round-off took up to 12
    last = max(k for k, r in enumerate(rows) if r["self_contacts"] > 0)
    assert max(r["newton_its"] for r in rows[last + 2:]) <= 3
    its = [r["newton_its"] for r in rows[1:]]  # issue 32's targets for this impact
    assert np.median(its) <= 4 and max(its) <= 12, its


def test_the_p2_surface_is_a_closed_proxy_through_every_boundary_node(comm):
    """Four triangles a facet through its six nodes: each edge in two triangles, no hole."""
    import dolfinx.fem
    import dolfinx.mesh
    import ipctk

    from solver import _compat
    from solver.contact.boundary import Surface

    mesh = dolfinx.mesh.create_box(comm, [[0, 0, 0], [0.3, 0.2, 0.1]], [3, 2, 2],
                                   dolfinx.mesh.CellType.tetrahedron)
    mesh.topology.create_connectivity(2, 3)
    facets = dolfinx.mesh.exterior_facet_indices(mesh.topology)
    one, two = (Surface(_compat.vector_function_space(mesh, "Lagrange", k),
                        np.zeros(0, dtype=np.int32)) for k in (1, 2))
    assert len(two.faces) == 4 * len(one.faces)
    edges = ipctk.edges(np.asfortranarray(two.faces))
    assert len(two.vertices) - len(edges) + len(two.faces) == 2, "one closed sphere"
    counts = np.unique(np.sort(np.r_[two.faces[:, [0, 1]], two.faces[:, [1, 2]],
                                     two.faces[:, [2, 0]]], axis=1), axis=0, return_counts=True)
    assert (counts[1] == 2).all(), "every edge of the proxy in exactly two triangles"

    def area(s):
        x = s.X[s.faces]
        return 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)

    assert area(two).sum() == pytest.approx(2 * (0.3 * 0.2 + 0.3 * 0.1 + 0.2 * 0.1), rel=1e-12)
    assert area(two).min() == pytest.approx(area(one).min() / 4, rel=1e-12)
    V2 = _compat.vector_function_space(mesh, "Lagrange", 2)
    nodes = dolfinx.fem.locate_dofs_topological(V2, 2, facets)
    owned = nodes[nodes < V2.dofmap.index_map.size_local]
    assert comm.allreduce(len(owned)) == len(two.vertices), "its vertices: the boundary's nodes"


def test_two_p2_balls_collide_through_their_proxy_and_part(shared_tmp):
    scene = {**balls(), "discretization": {"degree": 2}}
    scene["mesh"] = {**scene["mesh"], "resolution": 0.03}
    result = run(parse_scene(scene, ROOT), shared_tmp)
    assert result.status == "ok", result.summary.get("error")
    rows = result.rows
    mass = RHO * 2 * (4 / 3) * np.pi * 0.05**3
    p = np.array([[r[f"momentum_{c}"] for c in "xyz"] for r in rows])
    assert np.abs(p - p[0]).max() < 1e-9 * mass, "no external force: p constant"
    assert max(r["self_contacts"] for r in rows) > 0, "they touched"
    assert all(r["min_distance"] > 0 for r in rows), "the proxies never intersect"
    left = np.array([r["left_ux"] for r in rows])
    right = np.array([r["right_ux"] for r in rows])
    assert left[-1] < left[-5] - 1e-3 and right[-1] > right[-5] + 1e-3, "both rebound"
    assert left[-1] == pytest.approx(-right[-1], rel=0.1)


def test_a_run_computes_the_contact_on_one_thread_and_puts_the_count_back(shared_tmp,
                                                                          monkeypatch):
    """The IPC Toolkit's thread count is process-wide (TBB's): a run sets one for itself."""
    import ipctk

    from solver.contact.surface import SurfaceContact

    seen, real = [], SurfaceContact.add_gradient

    def counting(self, x, g):
        seen.append(ipctk.get_num_threads())
        return real(self, x, g)

    monkeypatch.setattr(SurfaceContact, "add_gradient", counting)
    before = ipctk.get_num_threads()
    ipctk.set_num_threads(2)
    try:
        if ipctk.get_num_threads() != 2:
            pytest.skip("this process has one core (a rank bound to it under mpirun)")
        scene = {**balls(), "time": {**balls()["time"], "steps": 2}}
        assert run(parse_scene(scene, ROOT), shared_tmp).status == "ok"
        assert seen and set(seen) == {1}, "every gradient of the steps on one thread"
        assert ipctk.get_num_threads() == 2, "the count found, put back after the run"
    finally:
        ipctk.set_num_threads(before)


def test_the_demo_collision_takes_few_newton_iterations_through_its_impact(shared_tmp):
    """``demos/scenes/collision.toml`` until the balls part: Newton median <= 4, max <= 12.

    Issue 32's targets. With each pair's Hessian projected to be positive semi-definite the
    impact's steps converged linearly: median 10.5 and max 21 over the first 16 steps.
    """
    from solver.scene import load_scene, with_changes

    scene = with_changes(load_scene(ROOT / "demos" / "scenes" / "collision.toml"),
                         {"time.steps": 24, "output.xdmf": False})
    result = run(scene, shared_tmp)
    assert result.status == "ok" and result.summary["cutbacks"] == 0
    its = [r["newton_its"] for r in result.rows[1:]]
    touching = [r["newton_its"] for r in result.rows[1:] if r["self_contacts"] > 0]
    assert len(touching) > 10, "the balls were in contact for some steps"
    assert np.median(its) <= 4 and max(its) <= 12, its


def _balls_with(preset, out):
    scene = {**balls(), "solver": {"preset": preset}}
    scene["time"] = {**scene["time"], "steps": 12}
    return run(parse_scene(scene, ROOT), out)


@pytest.mark.parametrize(("preset", "to_lu"), [
    ("newton-cg-gamg", 1e-7), ("newton-cg-gamg-reuse", 1e-7), ("lbfgs-gamg-reuse", 1e-6),
    ("lbfgs", None), ("lbfgs-reuse", None)])
def test_every_preset_solves_the_balls_once_their_contact_begins(shared_tmp, preset, to_lu):
    # the first contact enlarges the Jacobian's pattern: GAMG refused its new coarse sizes,
    # L-BFGS, which applies its initial Hessian without a new Jacobian, found no operator, and
    # on PETSc 3.22 under mpirun its kept factorisation crashed (heap corrupted) where the
    # pattern grew within a solve: it is now reserved before each step's solve
    result = _balls_with(preset, shared_tmp / preset)
    assert result.status == "ok", result.summary.get("error")
    growths = result.summary["solver"]["pattern_growths"]
    assert growths["in_solve"] <= 1 < growths["before_solve"], \
        "the contact's entries reserved before the solves (the first contact may add a pair)"
    rows = result.rows
    assert max(r["self_contacts"] for r in rows) > 0, "they touched"
    assert all(r["min_distance"] > 0 for r in rows)
    mass = RHO * 2 * (4 / 3) * np.pi * 0.05**3
    p = np.array([r["momentum_x"] for r in rows])
    assert np.abs(p - p[0]).max() < 1e-8 * mass
    if to_lu is not None:  # the Newton-Krylov ones reach newton-lu's state (m)
        lu = _balls_with("newton-lu", shared_tmp / "lu").rows[-1]
        coms = [k for k in lu if "_com_" in k]
        assert max(abs(rows[-1][k] - lu[k]) for k in coms) < to_lu, preset


@pytest.mark.serial
@pytest.mark.parametrize("degree, resolution, ranks", [(1, 0.02, (1, 2, 3, 4)),
                                                       (2, 0.03, (1, 3))])
def test_one_to_four_ranks_share_the_pairs_and_give_the_same_stack(tmp_path, degree,
                                                                   resolution, ranks):
    """Each rank computes its share of the pairs; the ranks' sums are the serial run's.

    Up to the order of the additions: the states agree to 1e-12 (m, N; measured 4e-14 for P1
    on 1-4 ranks, 7e-14 for P2's proxy on 3).
    """
    path = write_scene(tmp_path / "stack.toml", {**stacked(10), "mesh": {
        "file": str(ROOT / "meshes" / "two_blocks.geo"), "resolution": resolution},
        "discretization": {"degree": degree}})
    runs = {}
    for np_ in ranks:  # (3 and 4 oversubscribed on two cores)
        proc = run_cli("run", str(path), "--out", str(tmp_path / f"n{np_}"), np=np_,
                       timeout=300)
        assert proc.returncode == 0, proc.stderr
        summary = json.loads((tmp_path / f"n{np_}" / "summary.json").read_text())
        runs[np_] = parse_steps(tmp_path / f"n{np_}" / "steps.csv"), summary["self_contact"]
    one, whole = runs[1]
    assert len(whole["pairs_per_rank"]) == 1 and max(r["self_contacts"] for r in one) > 100
    assert whole["surface_vertices_per_rank"] == [whole["surface_vertices"]]
    for np_, (rows, share) in runs.items():
        for a, b in zip(one, rows, strict=True):
            for key in ("com_z", "momentum_z", "contact_force_z", "min_distance"):
                assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-12), (np_, a["step"])
            assert a["self_contacts"] == b["self_contacts"], "each pair counted once"
        pairs, vertices = share["pairs_per_rank"], share["surface_vertices_per_rank"]
        assert len(pairs) == np_ == len(vertices)
        if np_ > 1 and SHARED:  # a share each, not the whole
            assert max(pairs) < 0.75 * whole["pairs_per_rank"][0], (np_, pairs)
            assert min(vertices) < whole["surface_vertices"], (np_, vertices)  # (wide bands
            # on this coarse mesh: d + 4 L is about half the blocks' width)


@pytest.mark.serial
def test_overlapping_bodies_are_one_line(tmp_path):
    (tmp_path / "overlap.geo").write_text(
        'SetFactory("OpenCASCADE");\nBox(1) = {0, 0, 0, 0.2, 0.2, 0.1};\n'
        'Box(2) = {0.05, 0.05, 0.08, 0.1, 0.1, 0.1};\n'
        'Physical Volume("a") = {1};\nPhysical Volume("b") = {2};\n')
    data = {**stacked(2), "mesh": {"file": "overlap.geo", "resolution": 0.05}}
    path = write_scene(tmp_path / "s.toml", data)
    message = "error: the mesh's surface intersects itself at the start: its bodies overlap"
    checked = run_cli("validate", str(path))
    assert checked.returncode == 2 and checked.stderr.startswith(message), checked.stderr
    proc = run_cli("run", str(path), "--out", str(tmp_path / "o"))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(message) and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.rstrip().endswith(": a and b"), "it names the two bodies"
    data = {k: v for k, v in data.items() if k != "damping"}  # (the FEM's)
    springs = write_scene(tmp_path / "springs.toml", {**data, "discretization": SPRINGS})
    proc = run_cli("run", str(springs), "--out", str(tmp_path / "s"))
    assert proc.returncode == 2 and proc.stderr.startswith(message), proc.stderr
    assert proc.stderr.count("\n") == 1, "the mass-spring model refuses it alike"



def slide(mu):
    """``meshes/block_on_plate.geo`` under gravity tilted by 30 degrees, the plate clamped."""
    g = [G * np.sin(np.pi / 6), 0.0, -G * np.cos(np.pi / 6)]
    return {
        "mesh": {"file": "meshes/block_on_plate.geo", "resolution": 0.05},
        "material": {**MATERIAL, "youngs_modulus": 1e7},
        "time": {"integrator": "implicit-euler", "dt": 0.01, "steps": 30},
        "gravity": {"acceleration": g},
        "dirichlet": [{"group": "bottom"}],
        "contact": {"distance": 5e-4, "self": True, "self_friction": mu},
        "output": {"xdmf": False, "probes": {"top": [0.1, 0.1, 0.102]}},
    }


@pytest.mark.parametrize("model", ["fem", "mass-spring"])
@pytest.mark.parametrize("mu", [0.2, 0.7])
def test_a_block_slides_on_a_body_at_g_sin_minus_mu_cos_or_sticks(shared_tmp, mu, model):
    scene = slide(mu) if model == "fem" else {**slide(mu), "discretization": SPRINGS}
    rows = run(parse_scene(scene, ROOT), shared_tmp).rows
    t = np.array([r["t"] for r in rows])
    u = np.array([r["top_ux"] for r in rows])
    assert all(r["self_contacts"] > 0 for r in rows[2:]), "it landed in the second step"
    if mu < np.tan(np.pi / 6):
        v = np.diff(u) / np.diff(t)
        a = np.polyfit(t[11:], v[10:], 1)[0]  # the steps after the landing
        assert a == pytest.approx(G * (np.sin(np.pi / 6) - mu * np.cos(np.pi / 6)), rel=1e-2)
    else:
        assert u[-1] - u[2] < 5e-4, "static friction holds it (creep at eps_v h per step)"


def test_the_surface_barrier_gradient_and_hessian_are_its_derivatives(comm):
    """The balls pushed to 0.4 mm apart (d_hat = 1 mm, 7 pairs), random directions ``d``.

    The gradient against central differences of ``B_s`` along ``d``. The Hessian of a first
    iterate has each pair's projected to be positive semi-definite: ``d.H d >= 0``, and it
    differs from the exact one (the curved surfaces' negative curvature, 2% of ``H d`` here);
    at an iterate that moved less than ``EXACT_NEAR d_hat`` it is the exact one, against
    central differences of the gradient (projected, Newton converged linearly through an
    impact).
    """
    from solver import fem
    from solver.contact.surface import SurfaceContact

    problem = fem.build(parse_scene(balls(), ROOT), comm, True, {}).problem
    term = next(t for t in problem.parts.items if isinstance(t, SurfaceContact))
    x = problem.new_vector()
    X = problem.V.tabulate_dof_coordinates()[: x.getLocalSize() // 3]
    x.array[0::3] = np.where(X[:, 0] < 0, 0.0204, 0.0)  # the left ball 20.4 mm to the right
    assert term.columns(x)["self_contacts"] > 4, "pairs closer than d_hat"
    d = x.duplicate()
    d.setRandom(PETSc.Random().create(comm))
    d.scale(1e-4 / d.norm(PETSc.NormType.NORM_INFINITY))

    def along(a):
        y = x.copy()
        y.axpy(a, d)
        g = y.duplicate()
        g.set(0.0)
        term.add_gradient(y, g)
        return term.terms(y)["self_contact"], g

    eps = 1e-4
    (b_plus, g_plus), (b_minus, g_minus), (_, g) = along(eps), along(-eps), along(0.0)
    assert (b_plus - b_minus) / (2 * eps) == pytest.approx(g.dot(d), rel=1e-6)
    problem.J.assemble()
    fd = g_plus - g_minus
    fd.scale(1 / (2 * eps))
    H = problem.J.duplicate()
    Hd = H.createVecLeft()
    for exact in (False, True):  # a first Hessian is projected; one at the same iterate exact
        H.zeroEntries()
        term.add_hessian(x, H)
        H.mult(d, Hd)
        error = (Hd - fd).norm() / fd.norm()
        assert error < 1e-5 if exact else error > 1e-2, (exact, error)
        if not exact:
            for _ in range(5):
                e = d.duplicate()
                e.setRandom()
                H.mult(e, Hd)
                assert e.dot(Hd) >= -1e-12 * Hd.norm() * e.norm(), "positive semi-definite"
