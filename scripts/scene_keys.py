"""Write the README's tables of scene keys and materials from the code.

The key table comes from the schema (``solver.scene.key_table``), the material table from the
materials' own declarations (``solver.materials.material_table``).

Usage: ``python scripts/scene_keys.py`` (``make keys``). ``tests/test_scene.py`` fails when the
README's tables differ from the code.
"""

from pathlib import Path

from solver.materials import material_table
from solver.scene import key_table

BLOCKS = {"scene-keys": key_table, "materials": material_table}
"""Marker name -> the function that writes the block."""


def replace(text: str) -> str:
    """``text`` with every block between its markers replaced by the generated table."""
    for name, make in BLOCKS.items():
        start, end = f"<!-- {name}:start -->\n", f"<!-- {name}:end -->\n"
        head, rest = text.split(start, 1)
        _, tail = rest.split(end, 1)
        text = head + start + make() + end + tail
    return text


if __name__ == "__main__":
    readme = Path(__file__).resolve().parents[1] / "README.md"
    readme.write_text(replace(readme.read_text()))
    print(f"written to {readme}")
