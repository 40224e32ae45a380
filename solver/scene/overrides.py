"""``--set KEY=VALUE``: a scene key changed on the command line, by its dotted name.

``KEY`` is a key's dotted name as in the key table (docs/scenes.md) (``time.dt``,
``material.youngs_modulus``, ``obstacle[0].velocity``); ``VALUE`` is read as a TOML value
(``0.005``, ``[1, 0, 0]``, ``"neo-hookean"``, ``true``), and a bare word that is no TOML value
as a string (``--set material.model=neo-hookean``). The changes go through the scene's own
validation (:func:`solver.scene.apply_changes`, then :func:`solver.scene.parse_scene`), so a bad
key or value is the same one line a scene file gives, and the scene echoed in
``summary.json`` holds them.

``--set time.dt`` keeps the simulated time of a scene that gives ``time.end`` (the steps
follow); of a scene that gives ``time.steps`` it keeps the steps, and :func:`keeping_end`
says where the run then ends.
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Sequence
from typing import Any

from solver.scene.schema import SceneError

__all__ = ["keeping_end", "parse_sets"]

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


def keeping_end(data: Any, changes: dict[str, Any]) -> tuple[dict[str, Any], str | None]:
    """``changes`` with the file's ``time.end`` kept where only ``time.dt`` changes, or a note.

    ``data`` is the scene file's TOML. A file with ``end`` keeps it (``time.end`` joins the
    changes); a file with ``steps`` keeps them, and the note says the run's new end.
    """
    time = data.get("time") if isinstance(data, dict) else None
    if "time.dt" not in changes or {"time.end", "time.steps"} & set(changes) or \
            not isinstance(time, dict):
        return changes, None
    if "end" in time:
        return {**changes, "time.end": time["end"]}, None
    dt, old, steps = changes["time.dt"], time.get("dt", 0.0), time.get("steps")
    numbers = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (dt, old))
    if not numbers or not isinstance(steps, int) or isinstance(steps, bool):
        return changes, None
    return changes, (f"time.steps = {steps} kept: with time.dt = {dt:g} the run ends at "
                     f"t = {steps * dt:g} s, not {steps * old:g} s (--set time.end=... keeps "
                     "the end instead)")
