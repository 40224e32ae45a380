"""Write the README's table of scene keys from the schema (``solver.scene.key_table``).

Usage: ``python scripts/scene_keys.py`` (``make keys``). ``tests/test_scene.py`` fails when the
README's table differs from the schema.
"""

from pathlib import Path

from solver.scene import key_table

START, END = "<!-- scene-keys:start -->\n", "<!-- scene-keys:end -->\n"


def replace(text: str) -> str:
    """``text`` with the block between the markers replaced by the generated table."""
    head, rest = text.split(START, 1)
    _, tail = rest.split(END, 1)
    return head + START + key_table() + END + tail


if __name__ == "__main__":
    readme = Path(__file__).resolve().parents[1] / "README.md"
    readme.write_text(replace(readme.read_text()))
    print(f"written to {readme}")
