"""Objects are complete when their constructor returns (issue 34's rule).

A run's models, nonlinear solvers and writers are watched: after an object's constructor has
returned, an attribute may change only from the object's own methods, never from outside (a
builder that sets a model's parts one by one, a friend that writes another's state). The
scenes take every path that builds such objects: the FEM and the mass-spring model with
obstacles, contact of the mesh with itself, friction, damping, probes, XDMF and checkpoints,
a solver that keeps its preconditioner, and a restart.
"""

from __future__ import annotations

import sys

import pytest
from conftest import ROOT

from solver import fem, mass_spring
from solver.io import checkpoint, console, fields, output, recorder, xdmf
from solver.nonlinear import auto, evaluations, finishing, reuse_solver, snes
from solver.scene import parse_scene
from solver.simulation import RunOptions, run

WATCHED = [fem.FemModel, mass_spring.MassSpringModel, auto.AutoSolver, auto.LinearFallback,
           snes.NonlinearSolver, reuse_solver.ReuseSolver, evaluations.Evaluations,
           finishing.Finisher, recorder.Recorder, output.StepLog, fields.FieldWriter,
           fields.Probes, xdmf.VertexFieldWriter, checkpoint.Checkpoints, console.ProgressBar]


def _watch(cls, monkeypatch, outside):
    """Record in ``outside`` every attribute of a constructed ``cls`` set from elsewhere."""
    init, setattr_ = cls.__init__, cls.__setattr__

    def watched_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        object.__setattr__(self, "_constructed", True)

    def watched_setattr(self, name, value):
        caller = sys._getframe(1)
        if self.__dict__.get("_constructed") and caller.f_locals.get("self") is not self:
            code = caller.f_code
            outside.add(f"{type(self).__name__}.{name} set in {code.co_name} "
                        f"({code.co_filename.rsplit('/', 1)[-1]}:{caller.f_lineno})")
        setattr_(self, name, value)

    monkeypatch.setattr(cls, "__init__", watched_init)
    monkeypatch.setattr(cls, "__setattr__", watched_setattr)


def _scene(method, preset):
    scene = {
        "mesh": {"file": "meshes/two_blocks.geo", "resolution": 0.05},
        "material": {"model": "neo-hookean", "youngs_modulus": 1e5, "poisson_ratio": 0.3,
                     "density": 1000.0},
        "time": {"integrator": "implicit-euler", "dt": 0.02, "steps": 3},
        "gravity": {"acceleration": [0.0, 0.0, -9.81]},
        "obstacle": [{"shape": "plane", "point": [0.0, 0.0, -0.001],
                      "normal": [0.0, 0.0, 1.0], "friction": 0.3}],
        "contact": {"distance": 1e-3, "self": True, "self_friction": 0.2},
        "output": {"xdmf": True, "probes": {"top": [0.1, 0.1, 0.2]}},
    }
    if method == "mass-spring":
        scene["discretization"] = {"method": "mass-spring", "mass": "lumped",
                                   "spring_damping": 1.0}
    else:
        scene["damping"] = {"mass": 1.0}
        scene["solver"] = {"preset": preset}
    return parse_scene(scene, ROOT)


@pytest.mark.parametrize(("method", "preset"), [("fem", "auto"), ("fem", "lbfgs-reuse"),
                                               ("mass-spring", None)])
def test_no_attribute_of_a_model_solver_or_writer_is_set_from_outside(shared_tmp, method,
                                                                     preset, monkeypatch):
    outside: set[str] = set()
    for cls in WATCHED:
        _watch(cls, monkeypatch, outside)
    first = run(_scene(method, preset), shared_tmp / "first",
                options=RunOptions(checkpoint_every=2))
    assert first.status == "ok"
    again = run(_scene(method, preset), shared_tmp / "again",
                options=RunOptions(restart=str(shared_tmp / "first")))
    assert again.status == "ok"
    assert not outside, "\n".join(sorted(outside))
