"""The machinery of a declarative schema: keys, sections, typed conversion, the key table.

A :class:`Key` declares one key of a ``[section]`` once: kind, default, check, units and help.
:func:`convert_table` turns a TOML table into canonical values by its keys (defaults filled),
with every problem as one line naming the key; :func:`key_table` writes the Markdown table of a
schema. Pure Python: :mod:`solver.scene` declares the scene's schema with it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

from solver.trust.policy import scene_option_problem

__all__ = ["AT_LEAST_ONE", "COMPONENTS", "KEY", "MAX_QUADRATURE_DEGREE", "MAX_STEPS", "MIN_DT",
           "NONZERO", "NON_NEGATIVE", "POSITIVE", "REQUIRED", "Key", "SceneError", "Section",
           "Union", "convert_section", "convert_table", "foreign_key", "key", "key_table",
           "keys_of", "missing_note"]


class SceneError(ValueError):
    """A scene file that cannot be run; the message is one line naming the key or file."""



REQUIRED = object()
"""The default of a key that must be given."""

COMPONENTS = ("x", "y", "z")


@dataclass(frozen=True)
class Key:
    """One key of a section.

    Attributes:
        name: the key.
        kind: ``number``, ``integer``, ``bool``, ``text``, ``choice``, ``vector``,
            ``numbers`` (1 to 3), ``components``, ``path``, ``points`` (name -> vector),
            ``options`` (name -> scalar) or ``table`` (the sub-keys ``keys``).
        default: a value, :data:`REQUIRED`, ``None`` (absent: not used), or a callable of the
            section's converted values so far.
        check: ``(predicate, requirement)``, e.g. ``(lambda v: v > 0, "must be > 0")``.
        choices: for ``choice``: the allowed values (a callable reads a registry).
        units: for the key table.
        help: for the key table.
        keys: the sub-keys of a ``table``.
    """

    name: str
    kind: str
    default: Any = None
    check: tuple[Callable[[Any], bool], str] | None = None
    choices: Callable[[], Sequence[str]] | None = None
    units: str = ""
    help: str = ""
    keys: tuple[Key, ...] = ()


KEY = "scene_key"
"""The metadata entry of a section class's field that holds its :class:`Key`."""


def key(kind: str, default: Any = None, check: tuple[Callable[[Any], bool], str] | None = None,
        *, choices: Callable[[], Sequence[str]] | None = None, units: str = "", help: str = "",
        keys: tuple[Key, ...] = ()) -> dict[str, Key]:
    """A section class's field as a scene key: ``field(metadata=key("number", 0.0, ...))``.

    The key is named after the field (:func:`keys_of`), so a section's keys and its typed
    record are one declaration.
    """
    return {KEY: Key("", kind, default, check, choices, units, help, keys)}


def keys_of(record: type) -> tuple[Key, ...]:
    """The keys a section class declares: each field's, named after it, in order."""
    return tuple(replace(f.metadata[KEY], name=f.name) for f in fields(record)
                 if KEY in f.metadata)


@dataclass(frozen=True)
class Union:
    """A discriminated union: the keys a table has beyond its section's own, by its tag.

    ``[material]``'s ``model`` picks its parameters, ``[[obstacle]]``'s ``shape`` its
    geometry. A key of another case is an error naming the case it is for; a required key of
    the table's case that is missing names the case's keys.

    Attributes:
        tag: the key whose value picks the case (one of the section's keys, a ``choice``).
        cases: the keys of each case, by the tag's value (a callable reads a registry).
    """

    tag: str
    cases: Callable[[], Mapping[str, tuple[Key, ...]]]


@dataclass(frozen=True)
class Section:
    """A ``[section]`` (or an array of tables ``[[section]]``) and its keys."""

    name: str
    keys: tuple[Key, ...]
    array: bool = False
    required: bool | Callable[[Any], bool] = False
    """Whether a file must have it (a callable: of the whole document, e.g. ``[mesh]``)."""
    always: bool = False
    """Present with its defaults when the file has no such section."""
    help: str = ""
    union: Union | None = None
    """The keys that depend on a tag (``None``: every table has the same keys)."""
    fem_only: str | None = None
    """Why only the FEM takes the section (``None``: the mass-spring model too)."""
    implicit_only: str | None = None
    """Why only an implicit integrator takes it (``None``: the explicit ones too)."""

    @property
    def head(self) -> str:
        """``[name]``, or ``[[name]]`` for an array of tables."""
        return f"[[{self.name}]]" if self.array else f"[{self.name}]"



MAX_STEPS = 10_000_000
"""The most steps a scene may ask for."""

MAX_QUADRATURE_DEGREE = 12
"""The highest quadrature degree (degree 50 takes 50 s and 2.6 GB to compile)."""

MIN_DT = 1e-100
"""The smallest step: ``1/dt^2`` (and that of 40 cutbacks) stays a finite number."""


def _positive(v: float) -> bool:
    return v > 0


POSITIVE = (_positive, "must be > 0")
NON_NEGATIVE = (lambda v: v >= 0, "must be >= 0")
NONZERO = (lambda v: math.hypot(*v) > 0, "must not be zero")
AT_LEAST_ONE = (lambda v: v >= 1, "must be >= 1")





def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


MAX_MAGNITUDE = 1e20
"""The largest magnitude of any number in a scene (beyond it, products of two overflow)."""

MIN_MAGNITUDE = 1e-100
"""The smallest nonzero magnitude (below it, quotients overflow and subnormals lose digits)."""


def _magnitude_problem(v: float | int) -> str | None:
    """Why ``v`` is no usable number (checked before any arithmetic on it), or ``None``."""
    if isinstance(v, int):
        big = abs(v) > MAX_MAGNITUDE
    else:
        if not math.isfinite(v):
            return "must be finite"
        big = abs(v) > MAX_MAGNITUDE
        if 0 < abs(v) < MIN_MAGNITUDE:
            return f"must be 0 or at least {MIN_MAGNITUDE:g} in magnitude"
    return f"must be at most {MAX_MAGNITUDE:g} in magnitude" if big else None


def _shown(v: Any) -> str:
    """``v`` for a message (a 400-digit integer shortened)."""
    text = repr(v)
    return text if len(text) <= 40 else f"{text[:20]}... ({len(text)} characters)"


def _number(v: Any, where: str) -> float:
    if not _is_number(v):
        raise SceneError(f"{where} must be a number, got {_shown(v)}")
    problem = _magnitude_problem(v)
    if problem:
        raise SceneError(f"{where} {problem}, got {_shown(v)}")
    return float(v)


def _numbers(v: Any, where: str, n: Sequence[int]) -> list[float]:
    if not isinstance(v, list) or len(v) not in n or not all(_is_number(x) for x in v):
        count = " or ".join(str(k) for k in n)
        raise SceneError(f"{where} must be a list of {count} numbers, got {_shown(v)}")
    problem = next((p for p in map(_magnitude_problem, v) if p), None)
    if problem:
        raise SceneError(f"{where} {problem}, got {_shown(v)}")
    return [float(x) for x in v]


def _components(v: Any, where: str) -> list[str]:
    if (not isinstance(v, list) or not v or any(c not in COMPONENTS for c in v)
            or len(set(v)) != len(v)):
        raise SceneError(f'{where} must be a subset of ["x", "y", "z"], got {v!r}')
    return list(v)


def _subset(v: Any, choices: tuple[str, ...], where: str) -> list[str]:
    if (not isinstance(v, list) or not v or any(c not in choices for c in v)
            or len(set(v)) != len(v)):
        raise SceneError(f"{where} must be a list of distinct names among "
                         f"{', '.join(choices)}; got {v!r}")
    return list(v)


def _points(v: Any, where: str) -> dict[str, list[float]]:
    if not isinstance(v, dict):
        raise SceneError(f"{where} must be a table of name = [x, y, z]")
    out = {}
    for name, point in v.items():
        if not name.replace("_", "").isalnum():
            raise SceneError(f"{where}: name {name!r} must be letters, digits or _")
        out[name] = _numbers(point, f"{where}.{name}", (3,))
    return out


def _names(v: Any, where: str) -> list[str]:
    if (not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v)
            or len(set(v)) != len(v)):
        raise SceneError(f"{where} must be a list of distinct group names, got {v!r}")
    return list(v)


def _options(v: Any, where: str) -> dict[str, str]:
    if not isinstance(v, dict) or any(isinstance(x, dict | list) for x in v.values()):
        raise SceneError(f"{where} must be a table of PETSc option = value")
    out = {str(k).lstrip("-"): str(x).lower() if isinstance(x, bool) else str(x)
           for k, x in v.items()}
    for name, value in out.items():
        problem = scene_option_problem(name, value)
        if problem is not None:
            raise SceneError(f"{where}.{name} {problem}")
    return out


def _scalar(kind: str, v: Any, where: str) -> Any:
    if kind == "number":
        return _number(v, where)
    if kind == "integer":
        if not isinstance(v, int) or isinstance(v, bool):
            raise SceneError(f"{where} must be an integer, got {v!r}")
        return v
    if kind == "bool":
        if not isinstance(v, bool):
            raise SceneError(f"{where} must be true or false, got {v!r}")
        return v
    if kind in ("text", "path"):
        if not isinstance(v, str) or not v:
            raise SceneError(f"{where} must be a {'file name' if kind == 'path' else 'name'}, "
                             f"got {v!r}")
        return v
    raise AssertionError(kind)


_LISTS: dict[str, Callable[[Any, str], Any]] = {
    "vector": lambda v, where: _numbers(v, where, (3,)),
    "numbers": lambda v, where: _numbers(v, where, (1, 2, 3)),
    "components": _components,
    "names": _names,
    "points": _points,
    "options": _options,
}
"""The converters of the kinds that are lists and tables of values."""


def _convert(key: Key, v: Any, where: str) -> Any:
    """The value of ``key`` as the canonical TOML-like value; raises a :class:`SceneError`."""
    if key.kind == "choice":
        assert key.choices is not None
        choices = tuple(key.choices())
        if v not in choices:
            raise SceneError(f"{where} = {v!r} is not known; choose one of {', '.join(choices)}")
        out: Any = v
    elif key.kind == "subset":
        assert key.choices is not None
        out = _subset(v, tuple(key.choices()), where)
    elif key.kind in _LISTS:
        out = _LISTS[key.kind](v, where)
    elif key.kind == "table":
        out = convert_table(key.keys, v, where)
    else:
        out = _scalar(key.kind, v, where)
    if key.check is not None and not key.check[0](out):
        raise SceneError(f"{where} {key.check[1]}, got {v!r}")
    return out


def missing_note(tag: str, value: str, keys: Sequence[Key]) -> str:
    """What a missing key of the case ``tag = value`` adds to its message."""
    return f" ({tag} {value!r} needs {', '.join(k.name for k in keys if k.default is REQUIRED)})"


def foreign_key(where: str, key: str, tag: str, value: str,
                cases: Mapping[str, tuple[Key, ...]]) -> str:
    """The message of a key of another case than ``tag = value``."""
    owners = ", ".join(f'"{c}"' for c, keys in cases.items() if key in {k.name for k in keys})
    own = ", ".join(k.name for k in cases[value]) or "none"
    return (f"{where}.{key} does not apply to {tag} {value!r} (it is for {tag} = {owners}; "
            f"its keys: {own})")


def convert_section(section: Section, table: Any, where: str,
                    problems: list[str]) -> dict[str, Any]:
    """Convert one table of ``section``: its keys, and its case's where it is a union."""
    union = section.union
    if union is None or not isinstance(table, dict):
        return convert_table(section.keys, table, where, problems)
    cases = union.cases()
    every = {k.name for keys in cases.values() for k in keys}
    value = table.get(union.tag)
    if not isinstance(value, str) or value not in cases:  # its key says so; the case's wait
        rest = {k: v for k, v in table.items() if k not in every}
        return convert_table(section.keys, rest, where, problems)
    own = cases[value]
    names = {k.name for k in own}
    foreign = [k for k in table if k in every and k not in names]
    problems.extend(foreign_key(where, k, union.tag, value, cases) for k in foreign)
    rest = {k: v for k, v in table.items() if k not in foreign}
    note = missing_note(union.tag, value, own)
    return convert_table((*section.keys, *own), rest, where, problems,
                         dict.fromkeys(names, note))


def convert_table(keys: Sequence[Key], table: Any, where: str,
                  problems: list[str] | None = None,
                  notes: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Convert a table by its keys (defaults filled); collect or raise the problems.

    ``notes``: what the message of a missing key adds, by key (its case's needs).
    """
    if not isinstance(table, dict):
        raise SceneError(f"{where} must be a table")
    known = {k.name for k in keys}
    unknown = [k for k in table if k not in known]
    errors: list[str] = [f"unknown key {where}.{k}; known keys: {', '.join(sorted(known))}"
                         for k in unknown]
    out: dict[str, Any] = {}
    for key in keys:
        try:
            value = _value(key, table, out, where, (notes or {}).get(key.name, ""))
        except SceneError as err:
            errors.append(str(err))
            continue
        if value is not None:
            out[key.name] = value
    if problems is None and errors:
        raise SceneError(errors[0])
    if problems is not None:
        problems.extend(errors)
    return out


def _value(key: Key, table: dict[str, Any], done: dict[str, Any], where: str,
           note: str = "") -> Any:
    if key.name in table:
        return _convert(key, table[key.name], f"{where}.{key.name}")
    default = key.default(done) if callable(key.default) else key.default
    if default is REQUIRED:
        raise SceneError(f"{where}.{key.name} is missing{note}")
    return copy.deepcopy(default)



def key_table(schema: Sequence[Section]) -> str:
    """The Markdown table of every key (docs/scenes.md)."""
    rows = ["| key | kind | default | units | meaning |", "|---|---|---|---|---|"]
    for section in schema:
        head = section.head
        scope = [note for note, why in (("FEM only", section.fem_only),
                                        ("implicit integrators only", section.implicit_only))
                 if why is not None]
        if section.help:
            more = f" ({'; '.join(scope)})" if scope else ""
            rows.append(f"| `{head}` | section | | | {section.help}{more} |")
        for key in section.keys:
            rows.append(f"| `{head} {key.name}` | {_kind(key)} | {_default(key)} | "
                        f"{_units(key)} | {key.help} |")
        rows += _case_rows(head, section.union)
    return "\n".join(rows) + "\n"


def _case_rows(head: str, union: Union | None) -> list[str]:
    """The rows of a union's keys: each key once, with the cases it belongs to."""
    if union is None:
        return []
    first: dict[str, tuple[Key, list[str]]] = {}
    for case, keys in union.cases().items():
        for key in keys:
            first.setdefault(key.name, (key, []))[1].append(f"`{case}`")
    return [f"| `{head} {key.name}` | {_kind(key)} | {_default(key)} | {_units(key)} | "
            f"{union.tag} {', '.join(cases)}: {key.help} |" for key, cases in first.values()]


def _kind(key: Key) -> str:
    if key.kind == "choice" and key.choices is not None:
        return "one of " + ", ".join(f"`{c}`" for c in key.choices())
    if key.kind == "subset" and key.choices is not None:
        return "list of " + ", ".join(f"`{c}`" for c in key.choices())
    if key.kind == "table":
        return "table of " + ", ".join(f"`{k.name}`" for k in key.keys)
    return {"vector": "`[x, y, z]`", "numbers": "1 to 3 numbers", "points": "table of vectors",
            "options": "table", "components": "list of `x`, `y`, `z`",
            "names": "list of names"}.get(key.kind, key.kind)


def _units(key: Key) -> str:
    if key.kind == "table" and not key.units:
        return ", ".join(f"`{k.name}` {k.units}" for k in key.keys if k.units)
    return key.units


def _default(key: Key) -> str:
    if key.default is REQUIRED:
        return "required"
    if key.default is None or callable(key.default):
        return "see meaning" if callable(key.default) else ""
    if isinstance(key.default, bool):
        return f"`{str(key.default).lower()}`"
    if isinstance(key.default, str):
        return f'`"{key.default}"`'
    return f"`{key.default}`"

