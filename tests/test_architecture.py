"""The shape of the package: no import cycle, short functions, small classes and modules.

Also the import rules of the scene and the mass-spring model, and a surface per module.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SOLVER = Path(__file__).resolve().parents[1] / "solver"
MAX_FUNCTION_LINES = 60


def _imports(path: Path) -> set[str]:
    """The ``solver`` modules ``path`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("solver"):
            parts = node.module.split(".")
            found |= {parts[1]} if len(parts) > 1 else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".")[1] for a in node.names if a.name.startswith("solver.")}
    return found


def import_graph() -> dict[str, set[str]]:
    modules = {p.stem: p for p in SOLVER.glob("*.py")}
    return {m: {d for d in _imports(p) if d in modules and d != m} for m, p in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle ``[a, b, ..., a]`` of the directed graph, or ``None`` (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return [*stack[stack.index(nxt):], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = 2
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_no_import_cycle_in_the_package():
    graph = import_graph()
    assert {"timeloop", "linesearch", "nonlinear", "mass_spring", "fem"} <= set(graph)
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle: {' -> '.join(cycle or [])}"


def test_the_physics_free_modules_stay_free_of_physics():
    graph = import_graph()
    assert graph["linesearch"] == set(), "the line-search policy imports no solver module"
    assert graph["integrators"] == set(), "the integrators combine vectors only"
    assert graph["timeloop"] == {"integrators"}, graph["timeloop"]


def test_no_function_in_the_package_is_longer_than_a_screen():
    long = []
    for path in SOLVER.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.name}:{node.name} ({lines} lines)")
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines: {', '.join(long)}"


MAX_CLASS_LINES = 200
MAX_MODULE_LINES = 500


def test_no_class_over_200_lines_and_no_module_over_500():
    big = []
    for path in SOLVER.glob("*.py"):
        text = path.read_text()
        if len(text.splitlines()) > MAX_MODULE_LINES:
            big.append(f"{path.name} ({len(text.splitlines())} lines)")
        for node in ast.walk(ast.parse(text)):
            size = node.end_lineno - node.lineno + 1 if isinstance(node, ast.ClassDef) else 0
            if size > MAX_CLASS_LINES:
                big.append(f"{path.name}:{node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not big, f"over {MAX_CLASS_LINES} lines a class, {MAX_MODULE_LINES} a module: {big}"


def _loaded_after(module: str) -> set[str]:
    """The top-level packages ``import module`` loads in a fresh interpreter."""
    code = (f"import sys; before = set(sys.modules); import {module}; "
            "print(' '.join(sorted({m.split('.')[0] for m in set(sys.modules) - before})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=SOLVER.parent)
    return set(out.stdout.split())


@pytest.mark.serial  # it starts interpreters of its own
def test_the_scene_loads_no_physics_and_the_mass_spring_model_no_dolfinx():
    scene = _loaded_after("solver.scene")
    assert not scene & {"ufl", "petsc4py", "dolfinx", "mpi4py"}, sorted(scene)
    springs = _loaded_after("solver.mass_spring")
    assert "numpy" in springs and "scipy" in springs, "the check sees what a module loads"
    assert not springs & {"dolfinx", "ufl", "basix", "ffcx"}, sorted(springs)


def test_every_public_module_declares_its_surface():
    missing = [p.name for p in SOLVER.glob("*.py")
               if not p.name.startswith("_") and p.name != "__main__.py"
               and "__all__" not in p.read_text()]
    assert not missing, f"modules without __all__: {', '.join(sorted(missing))}"
