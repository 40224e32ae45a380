"""Write the documentation's tables of scene keys and materials from the code.

The key table (``docs/scenes.md``) comes from the schema (``solver.scene.key_table``), the
material table (``docs/getting-started.md``) from the materials' own declarations
(``solver.physics.materials.material_table``).

Usage: ``python scripts/scene_keys.py`` (``make keys``). ``tests/test_scene.py`` fails when the
pages' tables differ from the code.
"""

from pathlib import Path

from solver.physics.materials import material_table
from solver.scene import key_table

DOCS = Path(__file__).resolve().parents[1] / "docs"
BLOCKS = {"scene-keys": (DOCS / "scenes.md", key_table),
          "materials": (DOCS / "getting-started.md", material_table)}
"""Marker name -> the page that holds the block and the function that writes it."""


def replace(name: str, text: str) -> str:
    """``text`` with the block ``name`` between its markers replaced by the generated table."""
    make = BLOCKS[name][1]
    start, end = f"<!-- {name}:start -->\n", f"<!-- {name}:end -->\n"
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + make() + end + tail


if __name__ == "__main__":
    for name, (page, _) in BLOCKS.items():
        page.write_text(replace(name, page.read_text()))
        print(f"written to {page}")
