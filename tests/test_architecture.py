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
PVPYTHON = SOLVER / "io" / "pvpython"  # ParaView's scripts, package data, not modules


def package_files() -> list[Path]:
    """The package's modules (not the pvpython scripts it ships)."""
    return [p for p in SOLVER.rglob("*.py") if PVPYTHON not in p.parents]
MAX_FUNCTION_LINES = 60


def module_names() -> dict[str, Path]:
    """Every module of the package by its dotted name below ``solver`` (a package by its own)."""
    names = {}
    for path in package_files():
        parts = path.relative_to(SOLVER).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts:
            names[".".join(parts)] = path
    return names


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The ``solver`` modules ``path`` imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("solver"):
            base = node.module.split(".", 1)[1] if "." in node.module else ""
            for alias in node.names:
                name = f"{base}.{alias.name}" if base else alias.name
                found.add(name if name in modules else base)
        elif isinstance(node, ast.Import):
            found |= {a.name.split(".", 1)[1] for a in node.names if a.name.startswith("solver.")}
    return found - {""}


def import_graph() -> dict[str, set[str]]:
    modules = module_names()
    return {m: {d for d in _imports(p, modules) if d in modules and d != m}
            for m, p in modules.items()}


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
    assert {"timeloop", "nonlinear.linesearch", "mass_spring", "fem", "scene.load"} <= set(graph)
    cycle = find_cycle(graph)
    assert cycle is None, f"import cycle: {' -> '.join(cycle or [])}"


MAX_TOP_LEVEL_MODULES = 15
PACKAGES = {"scene", "mesh", "physics", "contact", "nonlinear", "io", "trust"}


def test_the_package_is_laid_out_by_concept():
    top = sorted(p.name for p in SOLVER.glob("*.py"))
    assert len(top) <= MAX_TOP_LEVEL_MODULES, f"{len(top)} top-level modules: {top}"
    subpackages = {p.parent.name for p in SOLVER.glob("*/__init__.py")}
    assert subpackages == PACKAGES, sorted(subpackages)


def test_the_physics_free_modules_stay_free_of_physics():
    graph = import_graph()
    assert graph["nonlinear.linesearch"] == set(), "the line-search policy imports no solver module"
    assert graph["physics.integrators"] == set(), "the integrators combine vectors only"
    assert graph["timeloop"] == {"physics.integrators", "stepsize"}, graph["timeloop"]
    assert graph["stepsize"] == set(), "the step-size policy is plain arithmetic"


def test_no_function_in_the_package_is_longer_than_a_screen():
    long = []
    for path in package_files():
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
    for path in package_files():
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


def test_both_models_are_one_shell_over_their_terms_plus_their_discretisation():
    """What depends only on the sum of terms is written once (solver.model.TermModel)."""
    from solver.fem import FemModel
    from solver.mass_spring import MassSpringModel
    from solver.model import TermModel

    shared = ["finite_energy", "safe_start", "repair", "solve", "all_finite", "term_columns",
              "column_names", "term_summary", "energies", "reference_energy"]
    assert all(callable(getattr(TermModel, name)) for name in shared)
    for model in (FemModel, MassSpringModel):
        assert issubclass(model, TermModel)
        assert [name for name in shared if name in vars(model)] == [], model.__name__


def test_every_public_module_declares_its_surface():
    missing = [p.name for p in package_files()
               if not p.name.startswith("_") and p.name != "__main__.py"
               and "__all__" not in p.read_text()]
    assert not missing, f"modules without __all__: {', '.join(sorted(missing))}"


def test_the_architecture_page_shows_the_package_as_it_is():
    import importlib.util

    spec = importlib.util.spec_from_file_location("package_map",
                                                  SOLVER.parent / "scripts" / "package_map.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    page = module.PAGE.read_text()
    assert module.replace(page) == page, "docs/architecture.md's package map is stale: " \
        "make architecture"
    assert all(f"`solver/{p}/`" in page for p in PACKAGES)
    assert (SOLVER.parent / "docs" / "package.png").is_file()
