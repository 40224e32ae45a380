"""``--set KEY=VALUE``: a scene key changed on the command line, by its dotted name.

``KEY`` is a key's dotted name as in the key table (docs/scenes.md) (``time.dt``,
``material.youngs_modulus``, ``obstacle[0].velocity``); ``VALUE`` is read as a TOML value
(``0.005``, ``[1, 0, 0]``, ``"neo-hookean"``, ``true``), and a bare word that is no TOML value
as a string (``--set material.model=neo-hookean``). The changes go through the scene's own
validation (:func:`solver.scene.apply_changes`, then :func:`solver.scene.parse_scene`), so a bad
key or value is the same one line a scene file gives, and the scene echoed in
``summary.json`` holds them.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from typing import Any

from solver.scene.schema import SceneError

__all__ = ["parse_sets"]

_KEY = re.compile(r"[a-z_]+(\[\d+\])?\.[a-z_]+")


def _value(text: str) -> Any:
    """``text`` as a TOML value, else as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_sets(items: Sequence[str] | None) -> dict[str, Any]:
    """``["time.dt=0.005", ...]`` as ``{"time.dt": 0.005, ...}`` (a later one wins).

    Raises:
        SceneError: for an item that is not ``KEY=VALUE`` with a dotted key.
    """
    changes: dict[str, Any] = {}
    for item in items or ():
        key, eq, text = item.partition("=")
        key = key.strip()
        if not eq or not _KEY.fullmatch(key):
            raise SceneError(f"--set {item!r}: expected KEY=VALUE with a dotted key such as "
                             "time.dt=0.005")
        changes[key] = _value(text.strip())
    return changes
