"""Sphinx extension: one page per demo, generated from the jupytext "light" scripts.

A demo script (``demos/*.py``) alternates comment blocks (Markdown, each line ``# ...``) and
code; ``# +`` / ``# -`` delimit a code cell that contains blank lines, and the leading
``# ---`` block is jupytext's header. Each script becomes ``docs/demos/<name>.md``: its
Markdown as is, its code in ``python`` fences, and a link to the script. The pages are made
when the build starts (``builder-inited``) and are not kept in git.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


def _header_end(lines: list[str]) -> int:
    if not lines or lines[0].strip() != "# ---":
        return 0
    for i in range(1, len(lines)):
        if lines[i].strip() == "# ---":
            return i + 1
    return 0


def _blocks(lines: list[str]) -> list[tuple[str, list[str]]]:
    """``(kind, lines)`` blocks: ``markdown`` (comment blocks) and ``code``."""
    blocks: list[tuple[str, list[str]]] = []
    cell: list[str] | None = None  # inside an explicit # + ... # - cell
    for line in lines:
        if cell is not None:
            if line.strip() == "# -":
                blocks.append(("code", cell))
                cell = None
            else:
                cell.append(line)
            continue
        if line.strip() == "# +":
            cell = []
            continue
        kind = "markdown" if line.startswith("#") else ("blank" if not line.strip() else "code")
        if blocks and blocks[-1][0] == kind:
            blocks[-1][1].append(line)
        else:
            blocks.append((kind, [line]))
    return [(k, b) for k, b in blocks if k != "blank"]


def to_markdown(script: Path) -> str:
    """The MyST page of a demo script."""
    lines = script.read_text().splitlines()
    out: list[str] = []
    for kind, block in _blocks(lines[_header_end(lines):]):
        if kind == "markdown":
            out.append("\n".join(line[2:] if line.startswith("# ") else line[1:]
                                 for line in block))
        else:
            code = "\n".join(block).strip("\n")
            if code:
                out.append(f"```python\n{code}\n```")
    rel = script.relative_to(ROOT).as_posix()
    out.append(f"*This page is generated from [`{rel}`](../../{rel}); run it with "
               f"`python {rel}` or `mpirun -n 2 python {rel}`.*")
    return "\n\n".join(out) + "\n"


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
    return {"parallel_read_safe": True, "version": "1"}
