"""Draw the package's layout: its parts (subpackages and top-level modules) and their imports.

Writes the table between ``<!-- package-map:start -->`` and ``<!-- package-map:end -->`` in
``docs/architecture.md`` (each part, its modules, the parts it imports) and the picture
``docs/package.png`` (the parts in layers, each above the parts it imports). Both come from the
import statements of ``solver/`` (module level and inside functions).

Usage: ``python scripts/package_map.py`` (``make architecture``); ``tests/test_architecture.py``
fails when the page's table differs from the code.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOLVER = ROOT / "solver"
PAGE = ROOT / "docs" / "architecture.md"
PICTURE = ROOT / "docs" / "package.png"
NAME = "package-map"


def part_of(path: Path) -> str:
    """The part a module belongs to: its subpackage, or its own name at the top level."""
    rel = path.relative_to(SOLVER)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported(path: Path) -> set[str]:
    """The parts of ``solver`` that the module at ``path`` imports."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("solver"):
            names = [node.module] if "." in node.module else [f"solver.{a.name}"
                                                              for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names if a.name.startswith("solver.")]
        found |= {n.split(".")[1] for n in names}
    return found


def parts() -> dict[str, tuple[list[str], set[str]]]:
    """``part -> (its modules, the other parts it imports)``; ``__init__`` and ``__main__`` out."""
    out: dict[str, tuple[list[str], set[str]]] = {}
    for path in sorted(SOLVER.rglob("*.py")):
        if (path.stem in ("__main__", "__init__") and path.parent == SOLVER) or \
                "pvpython" in path.parts:  # ParaView's scripts, shipped as data
            continue
        modules, uses = out.setdefault(part_of(path), ([], set()))
        if path.stem != "__init__":
            modules.append(path.stem)
        uses |= _imported(path)
    names = set(out)
    return {p: (m, {u for u in uses if u in names and u != p}) for p, (m, uses) in out.items()}


def layers(graph: dict[str, set[str]]) -> dict[str, int]:
    """Each part's layer: 0 for a part that imports none, else one above its highest import."""
    level: dict[str, int] = {}

    def depth(p: str, seen: frozenset[str] = frozenset()) -> int:
        if p not in level:
            level[p] = 1 + max((depth(q, seen | {p}) for q in sorted(graph[p]) if q not in seen),
                               default=-1)
        return level[p]

    for p in graph:
        depth(p)
    return level


def table() -> str:
    """The Markdown table of the parts, top layer first."""
    info = parts()
    level = layers({p: uses for p, (_, uses) in info.items()})
    rows = ["| part | modules | imports |", "|---|---|---|"]
    for p in sorted(info, key=lambda p: (-level[p], p)):
        modules, uses = info[p]
        kind = f"`solver/{p}/`" if (SOLVER / p).is_dir() else f"`{p}.py`"
        listed = ", ".join(modules) if (SOLVER / p).is_dir() else ""
        rows.append(f"| {kind} | {listed} | {', '.join(sorted(uses)) or '-'} |")
    return "\n".join(rows) + "\n"


def draw(png: Path) -> None:
    """The parts in layers (imports point down), as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    info = parts()
    graph = {p: uses for p, (_, uses) in info.items()}
    level = layers(graph)
    rows: dict[int, list[str]] = {}
    for p in sorted(graph):
        rows.setdefault(level[p], []).append(p)
    where = {p: ((i + 0.5) / len(row), lv) for lv, row in rows.items() for i, p in enumerate(row)}
    fig, ax = plt.subplots(figsize=(11, 1.1 * (max(rows) + 1) + 0.6))
    for p, uses in graph.items():
        for q in uses:
            (x0, y0), (x1, y1) = where[p], where[q]
            ax.annotate("", xy=(x1, y1 + 0.18), xytext=(x0, y0 - 0.18),
                        arrowprops={"arrowstyle": "->", "color": "0.65", "lw": 0.7})
    for p, (x, y) in where.items():
        package = (SOLVER / p).is_dir()
        ax.text(x, y, f"{p}/" if package else p, ha="center", va="center", fontsize=9,
                bbox={"boxstyle": "round", "fc": "#dce8f5" if package else "#f2f2f2",
                      "ec": "0.5"})
    ax.set_xlim(0, 1)
    ax.set_ylim(-0.6, max(rows) + 0.6)
    ax.axis("off")
    ax.set_title("solver: subpackages (blue) and top-level modules; arrows point to what a "
                 "part imports", fontsize=9)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def replace(text: str) -> str:
    """``text`` with the package-map block replaced by the generated table."""
    start, end = f"<!-- {NAME}:start -->\n", f"<!-- {NAME}:end -->\n"
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + table() + end + tail


if __name__ == "__main__":
    PAGE.write_text(replace(PAGE.read_text()))
    draw(PICTURE)
    print(f"written to {PAGE} and {PICTURE}")
