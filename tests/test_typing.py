"""The typed contracts: each vector space its own term type, checked by mypy.

A term is a ``Term[X, H]`` of the space it works on (the FEM's PETSc Vec and Mat, the spring
network's arrays and :class:`solver.physics.spring_terms.SparseSum`, the contact points'
positions and blocks); a term of one space handed to another is a type error before it runs.
"""

from __future__ import annotations

import ast
import subprocess
import sys

import pytest
from conftest import ROOT

pytestmark = pytest.mark.serial

WRONG = '''\
import numpy as np

from solver.contact.rigid import ContactPoints, contact_parts
from solver.physics.spring_terms import NodalInertia, NodalPoints
from solver.problem import Problem


def build(problem: Problem, points: ContactPoints) -> None:
    problem.add_term(problem.inertia)
    problem.add_term(NodalInertia(np.ones(3)))
    NodalPoints(points, contact_parts(points), 1, np.zeros(1, int), np.ones((1, 3)))
    NodalPoints(points, [problem.inertia], 1, np.zeros(1, int), np.ones((1, 3)))
'''


def test_mypy_rejects_a_term_of_one_space_given_to_another(tmp_path):
    """A spring term for the FEM problem, a FEM term among the points' parts: two errors."""
    pytest.importorskip("mypy")
    snippet = tmp_path / "wrong.py"
    snippet.write_text(WRONG)
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--config-file", str(ROOT / "pyproject.toml"),
         "--cache-dir", str(tmp_path / "cache"), "--no-error-summary", str(snippet)],
        capture_output=True, text=True, cwd=ROOT, timeout=600, check=False)
    errors = [line for line in proc.stdout.splitlines() if ": error:" in line]
    lines = sorted(int(line.split(":")[1]) for line in errors)
    assert lines == [10, 12], proc.stdout[-3000:]
    assert "add_term" in errors[0] and "NodalInertia" in errors[0]
    assert "InertiaTerm" in errors[1] or "list[" in errors[1]


def _protocols():
    for path in sorted((ROOT / "solver").rglob("*.py")):
        if "pvpython" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and any(
                    "Protocol" in ast.unparse(base) for base in node.bases):
                yield path.relative_to(ROOT).as_posix(), node


def test_no_protocol_of_the_package_says_any():
    """The contracts between parts (terms, surfaces, models, schemes) name concrete types."""
    found = list(_protocols())
    names = {node.name for _, node in found}
    assert {"Term", "SurfaceDofs", "Model", "ImplicitScheme", "Material"} <= names
    loose = [f"{path}: {node.name}" for path, node in found
             if any(isinstance(n, ast.Name) and n.id == "Any" for n in ast.walk(node))]
    assert loose == []
