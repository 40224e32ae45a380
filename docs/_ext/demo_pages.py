"""Sphinx extension: one page per demo, converted by jupytext from the "light" scripts.

As dolfinx's documentation does, each demo script (``demos/*.py``, jupytext's light format:
comment blocks are Markdown, the rest code) is read by :func:`jupytext.read` and written as
Markdown (``docs/demos/<name>.md``) that ``myst_parser`` renders: its comments as text, its
code in ``python`` fences, and a last paragraph linking the script. The pages are made when the
build starts (``builder-inited``) and are not kept in git.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jupytext
from nbformat.v4 import new_markdown_cell

ROOT = Path(__file__).resolve().parents[2]


def to_markdown(script: Path) -> str:
    """The Markdown page of a demo script, without the notebook's metadata."""
    notebook = jupytext.read(script)
    notebook.metadata = {"jupytext": {"notebook_metadata_filter": "-all"}}
    rel = script.relative_to(ROOT).as_posix()
    notebook.cells.append(new_markdown_cell(
        f"*This page is generated from [`{rel}`](../../{rel}); run it with "
        f"`python {rel}` or `mpirun -n 2 python {rel}`.*"))
    return jupytext.writes(notebook, fmt="md")


def write_pages(app: Any) -> None:
    """Write ``docs/demos/<name>.md`` for every ``demos/*.py`` (unchanged pages untouched)."""
    folder = Path(app.srcdir) / "demos"
    folder.mkdir(exist_ok=True)
    for script in sorted((ROOT / "demos").glob("*.py")):
        page = folder / f"{script.stem}.md"
        text = to_markdown(script)
        if not page.is_file() or page.read_text() != text:
            page.write_text(text)


def setup(app: Any) -> dict[str, Any]:
    """Register the page generator."""
    app.connect("builder-inited", write_pages)
    return {"parallel_read_safe": True, "version": "2"}
