"""Check that every internal link of a built HTML site resolves (``make docs`` runs it).

An internal link is an ``href`` or ``src`` without a scheme: its file must exist in the site,
and its ``#fragment``, if any, must be an ``id`` (or an ``<a name>``) in that file. External
links (``http:``, ``https:``, ``mailto:``) are not fetched: the site must build offline.

Usage: ``python scripts/check_links.py docs/_build/html``; prints each broken link and exits
with 1 if there is one.
"""

from __future__ import annotations

import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        for name, value in attrs:
            if value is None:
                continue
            if name in ("href", "src") and not (tag == "link" and name == "href" and
                                               value.startswith("data:")):
                self.links.append(value)
            if name == "id" or (tag == "a" and name == "name"):
                self.ids.add(value)


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text(errors="replace"))
    return page


def broken_links(site: Path) -> list[str]:
    """``page: link`` for every internal link of ``site`` that does not resolve."""
    pages = {p.resolve(): _parse(p) for p in site.rglob("*.html")}
    broken = []
    for path, page in sorted(pages.items()):
        for link in page.links:
            parts = urlsplit(link)
            if parts.scheme or link.startswith("//"):
                continue
            target = (path.parent / unquote(parts.path)).resolve() if parts.path else path
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                broken.append(f"{path.relative_to(site.resolve())}: {link} (no such file)")
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else _parse(target).ids
                if unquote(parts.fragment) not in ids:
                    broken.append(f"{path.relative_to(site.resolve())}: {link} (no such anchor)")
    return broken


if __name__ == "__main__":
    site = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/_build/html")
    found = broken_links(site)
    for line in found:
        print(f"broken link: {line}")
    pages = len(list(site.rglob("*.html")))
    print(f"{pages} pages, {len(found)} broken internal links")
    sys.exit(1 if found else 0)
