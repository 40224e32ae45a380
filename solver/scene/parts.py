"""Bodies placed from mesh files: the ``[[body]]`` keys, their rules and their typed parts.

Also the keys of the cases of the unions ``[material]`` (:func:`material_cases`) and
``[[obstacle]]`` (:data:`OBSTACLE_CASES`; a ``"mesh"`` obstacle is placed as a part is).

A ``[[body]]`` is either a volume group of the ``[mesh]`` (``group``) or a part of its own:
a mesh source (``file``: ``.msh``, ``.geo``, ``.stl``, ``.obj``; or ``generator``, ``size``,
``resolution``) placed by

    x' = q + R (c + s (x - c) - q) + t,

``s`` the ``scale`` about the part's centre ``c`` (the centre of its bounding box), ``R`` the
rotation by ``rotate.angle`` degrees about ``rotate.axis`` through ``q`` (``rotate.center``,
default ``c``) and ``t`` the ``translate``. The parts become one mesh with a volume group per
body, named by ``name`` (default ``body1``, ``body2``, ...), and the part's facet groups
prefixed by it (``ball.boundary``, ``block.zmin``). Either every body is a part, and the scene
has no ``[mesh]``, or none is.
"""

from __future__ import annotations

import re
from typing import Any

from solver.contact.obstacles import MAX_SURFACE_TRIANGLES
from solver.physics.materials import MATERIALS
from solver.scene.schema import NONZERO, POSITIVE, REQUIRED, Key, Section

__all__ = ["BODY", "OBSTACLE_CASES", "PLACEMENT", "body_name", "has_parts", "is_part",
           "material_cases", "material_keys", "part_problems"]

def material_cases() -> dict[str, tuple[Key, ...]]:
    """Each material's parameters as required keys, by its ``model`` (``[material]``'s union)."""
    return {name: tuple(Key(p.name, "number", REQUIRED, p.check, units=p.units, help=p.help)
                        for p in cls.PARAMETERS) for name, cls in MATERIALS.items()}


def material_keys() -> tuple[Key, ...]:
    """The keys of every material's parameters, once each and optional (a ``[[body]]``'s).

    What a body does not give it takes from ``[material]``, so its case is known only after the
    merge (:func:`solver.scene.records.body_material`).
    """
    keys: dict[str, tuple[Any, list[str]]] = {}
    for name, cls in MATERIALS.items():
        for p in cls.PARAMETERS:
            keys.setdefault(p.name, (p, []))[1].append(f"`{name}`")
    return tuple(Key(p.name, "number", None, p.check, units=p.units,
                     help=f"{p.help}; for {', '.join(models)}")
                 for p, models in keys.values())


PLACEMENT = (
    Key("translate", "vector", units="m", help="part: moved by this after scaling and turning"),
    Key("rotate", "table", keys=(
        Key("axis", "vector", REQUIRED, NONZERO),
        Key("angle", "number", REQUIRED, (lambda v: abs(v) <= 1e6, "must be at most 1e6"),
            units="degrees"),
        Key("center", "vector", units="m"),
    ), help="part: `{ axis, angle, center }`: turned by `angle` degrees about `axis` through "
        "`center` (default the part's centre)"),
    Key("scale", "number", check=(lambda v: 1e-6 <= v <= 1e6, "must be in [1e-6, 1e6]"),
        help="part: scaled about its centre (the centre of its bounding box)"),
)
"""The keys that place a part (``[[body]]`` with a mesh, ``[[obstacle]] shape = "mesh"``)."""

OBSTACLE_CASES: dict[str, tuple[Key, ...]] = {
    "plane": (
        Key("point", "vector", REQUIRED, units="m", help="a point on it"),
        Key("normal", "vector", REQUIRED, NONZERO,
            help="towards the side the body stays on (normalised)"),
    ),
    "sphere": (
        Key("center", "vector", REQUIRED, units="m", help="its centre"),
        Key("radius", "number", REQUIRED, (lambda v: 0 < v <= 1e6, "must be > 0 and at most "
                                           "1e6 (a larger sphere is a plane to double "
                                           "precision)"),
            units="m", help="bodies stay outside"),
    ),
    "mesh": (
        Key("file", "path", REQUIRED, help="a `.stl`, `.obj` or `.msh` surface (its triangles, "
            f"at most {MAX_SURFACE_TRIANGLES:,}), relative to the scene"),
        Key("rotation", "table", keys=(
            Key("axis", "vector", REQUIRED, NONZERO),
            Key("center", "vector", REQUIRED, units="m"),
            Key("rate", "number", REQUIRED, units="rad/s"),
        ), help="`{ axis, center, rate }`: it turns by `rate t` about `axis` through "
            "`center` (and translates by `velocity t`)"),
        *PLACEMENT,
    ),
}
"""``[[obstacle]]``'s keys by its ``shape`` (the section's union; the one list of shapes)."""


BODY = Section("body", (
    Key("group", "text", help="a volume group of `[mesh]` (or give the body a mesh: `file` or "
        "`generator`)"),
    Key("name", "text", help="part: its volume group, the prefix of its facet groups "
        "(default `body1`, `body2`, ...)"),
    Key("file", "path", help="part: a `.msh`, `.geo`, `.stl` or `.obj` file, relative to the "
        "scene"),
    Key("generator", "choice", choices=lambda: ("box",),
        help='part: `"box"`, `[0,Lx]x[0,Ly]x[0,Lz]` before it is placed'),
    Key("size", "vector", check=(lambda v: min(v) > 0, "must be positive"), units="m",
        help="part: `[Lx, Ly, Lz]` of the box"),
    Key("resolution", "number", check=POSITIVE, units="m",
        help="part: element size (box: default `min(size)/4`; `.geo`: default the file's own)"),
    *PLACEMENT,
    Key("model", "choice", choices=lambda: tuple(MATERIALS),
        help="its material (default `[material] model`)"),
    *material_keys(),
    Key("density", "number", check=POSITIVE, units="kg/m^3", help="`rho`"),
    Key("velocity", "vector", units="m/s", help="its `v_0` (default `[initial] velocity`)"),
    Key("angular_velocity", "vector", units="rad/s",
        help="its spin `v_0 += omega x (X - center)` (default `[initial]`'s)"),
    Key("center", "vector", units="m", help="of its spin (default `[initial] center`)"),
), array=True, help="bodies of several materials and initial motions: volume groups of "
    "`[mesh]` (`group`), or parts placed from their own mesh files (`file` or `generator`); "
    "each takes the keys it does not set from `[material]` and `[initial]`",
    fem_only="the network has one material: remove it or use method = \"fem\"")
"""``[[body]]``: a volume group of ``[mesh]``, or a part placed from its own mesh."""

_SOURCE = ("file", "generator")
_PART_ONLY = ("name", "size", "resolution", "translate", "rotate", "scale")
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")


def is_part(body: Any) -> bool:
    """Whether a ``[[body]]`` table brings its own mesh (``file`` or ``generator``)."""
    return isinstance(body, dict) and any(k in body for k in _SOURCE)


def has_parts(data: Any) -> bool:
    """Whether a scene's bodies bring their own meshes (then it has no ``[mesh]``)."""
    bodies = data.get("body", []) if isinstance(data, dict) else []
    return isinstance(bodies, list) and any(is_part(b) for b in bodies)


def body_name(body: dict[str, Any], index: int) -> str:
    """The volume group of a body: its ``group``, its ``name`` or ``body<index + 1>``."""
    return str(body.get("group") or body.get("name") or f"body{index + 1}")


def _one_body(body: dict[str, Any], where: str) -> list[str]:
    if not is_part(body):
        if "group" not in body:
            return [f"{where}.group is missing (or give the body a mesh: {where}.file or "
                    f"{where}.generator)"]
        return [f"{where}.{k} is for a body with its own mesh ({where}.file or "
                f"{where}.generator), not a [mesh] group" for k in _PART_ONLY if k in body]
    problems = []
    if "group" in body:
        problems.append(f"{where}.group names a [mesh] volume group; a body with its own mesh "
                        f"is named by {where}.name")
    if all(k in body for k in _SOURCE):
        problems.append(f"{where} needs exactly one of {where}.file and {where}.generator")
    if "size" in body and "file" in body:
        problems.append(f"{where}.size is for {where}.generator, not {where}.file")
    if "resolution" in body and str(body.get("file", "")).endswith(".msh"):
        problems.append(f"{where}.resolution is for {where}.generator, a .geo or a surface "
                        "file, not a .msh")
    if "name" in body and not _NAME.fullmatch(body["name"]):
        problems.append(f"{where}.name = {body['name']!r} must be a letter, then letters, "
                        "digits, _ or - (at most 64; no dots: facet groups are name.face)")
    return problems


def part_problems(values: dict[str, Any]) -> list[str]:
    """The rules of placed parts: one kind of body per scene, a source each, unique names."""
    bodies = values.get("body", [])
    problems = [p for i, b in enumerate(bodies) for p in _one_body(b, f"body[{i}]")]
    parts = [is_part(b) for b in bodies]
    if any(parts) and not all(parts):
        problems.append("[[body]]: either every body is a [mesh] group (group) or every body "
                        "has its own mesh (file or generator), not both")
    if any(parts) and "mesh" in values:
        problems.append("[[body]] with their own meshes and [mesh]: remove [mesh] (the bodies "
                        "make the mesh) or give the bodies groups of it")
    names = [body_name(b, i) for i, b in enumerate(bodies)]
    problems += [f"body[{i}].name = {n!r} is the name of an earlier [[body]] too"
                 for i, n in enumerate(names) if n in names[:i] and parts[i]]
    return problems
