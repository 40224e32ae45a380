"""The declarative scene: one schema, from which parsing, validation, echo and overrides follow.

:data:`SCHEMA` declares every section and key once (kind, default, units, check, help); the
choices come from the registries (materials, integrators, presets). From it:

* :func:`parse_scene` / :func:`load_scene`: the first problem, as a :class:`SceneError`;
* :func:`scene_problems`: every problem at once (``validate``), and the parts that are valid;
* :meth:`Scene.to_dict`: the validated scene as a TOML-like dict, defaults filled in (what
  ``summary.json`` echoes and checkpoints compare);
* :func:`with_changes`: a validated override, ``with_changes(scene, {"time.steps": 8})``;
* :func:`key_table`: the table of keys (docs/scenes.md).

Checks across keys are the named :data:`RULES`. Every message is one line naming the key
(``section.key``, ``dirichlet[0].group``), the value or the file. Unknown sections and keys are
errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from collections.abc import Mapping
from functools import partial
from pathlib import Path
from typing import Any

from solver.contact.obstacles import MAX_SURFACE_TRIANGLES, make_obstacle
from solver.nonlinear.presets import PRESET_NAMES
from solver.physics.integrators import EXPLICIT_INTEGRATORS
from solver.physics.materials import MATERIALS
from solver.scene.parts import (
    BODY,
    OBSTACLE_CASES,
    body_name,
    has_parts,
    material_cases,
)
from solver.scene.records import (
    MeshSpec,
    Scene,
    body_spec,
    contact_spec,
    dirichlet_spec,
    mesh_spec,
    scene_mesh_spec,
    traction_spec,
)
from solver.scene.rules import RULES, Rule, scope_problems
from solver.scene.schema import (
    COMPONENTS,
    MAX_STEPS,
    NON_NEGATIVE,
    POSITIVE,
    REQUIRED,
    Key,
    SceneError,
    Section,
    Union,
    convert_section,
    convert_table,
    keys_of,
)
from solver.scene.schema import key_table as _key_table
from solver.scene.sections import (
    ContactSpec,
    DampingSpec,
    Discretization,
    OutputSpec,
    SolverSpec,
    TimeSpec,
    Traction,
)
from solver.trust.policy import resolve_paths

__all__ = ["SCHEMA", "MeshSpec", "Scene", "SceneError", "apply_changes", "key_table", "load_scene",
           "parse_scene", "read_toml", "scene_problems", "with_changes", "with_overrides"]




_TIME = keys_of(TimeSpec)
END = Key("end", "number", check=POSITIVE, units="s",
          help="the final time, a whole number of steps (or give `steps`)")
"""``[time] end``: it becomes ``steps`` (``TimeSpec`` has ``end`` as a property)."""

SCHEMA: tuple[Section, ...] = (
    Section("mesh", (
        Key("file", "path", help="a gmsh `.msh` (tetrahedra, named physical groups), a `.geo` "
            "(meshed by gmsh at `resolution`) or a closed `.stl`/`.obj` surface (at most "
            f"{MAX_SURFACE_TRIANGLES:,} triangles, remeshed), relative to the scene file"),
        Key("generator", "choice", choices=lambda: ("box",),
            help='`"box"`: `[0,Lx]x[0,Ly]x[0,Lz]`, faces `xmin xmax ymin ymax zmin zmax`, '
            "volume `body`"),
        Key("size", "vector", default=lambda s: [1.0, 1.0, 1.0] if "generator" in s else None,
            check=(lambda v: min(v) > 0, "must be positive"), units="m",
            help="`[Lx, Ly, Lz]` of the box"),
        Key("resolution", "number", check=POSITIVE, units="m",
            default=lambda s: min(s["size"]) / 4 if "generator" in s and "size" in s else None,
            help="element size (box: default `min(size)/4`; `.geo`: default the file's own)"),
    ), required=lambda data: not has_parts(data),
        help="the mesh (absent where every `[[body]]` brings its own)"),
    Section("material", (
        Key("model", "choice", REQUIRED, choices=lambda: tuple(MATERIALS),
            help="the strain-energy density (see the material table); its parameters follow"),
        Key("density", "number", REQUIRED, POSITIVE, units="kg/m^3", help="`rho`"),
    ), required=True, union=Union("model", material_cases)),
    BODY,
    Section("time", (*_TIME[:2], END, *_TIME[2:]), required=True),
    Section("discretization", keys_of(Discretization), always=True),
    Section("gravity", (
        Key("acceleration", "vector", REQUIRED, units="m/s^2", help="body force `rho g`"),
    ), help="absent: no gravity"),
    Section("dirichlet", (
        Key("group", "text", REQUIRED, help="a facet group"),
        Key("displacement", "numbers", help="prescribed displacement, one value per component "
            "(default 0)", units="m"),
        Key("components", "components", help='e.g. `["x", "z"]` (default all)'),
        Key("ramp", "number", 0.0, NON_NEGATIVE, units="s",
            help="the displacement grows linearly to its value over `ramp` s (0: at once); "
            "a quasi-static run also scales it by the load factor `t/end`"),
        Key("rotation", "table", keys=(
            Key("axis", "vector", REQUIRED, (lambda v: math.hypot(*v) > 0, "must not be zero")),
            Key("center", "vector", REQUIRED, units="m"),
            Key("rate", "number", REQUIRED, units="rad/s"),
        ), help="`{ axis, center, rate }`: the group turns rigidly by the angle `rate t` "
            "about `axis` through `center` (instead of `displacement`); never ramped, in "
            "quasi-static runs too"),
    ), array=True, help="absent: no prescribed displacement"),
    Section("traction", keys_of(Traction), array=True, help="absent: no traction"),
    Section("initial", (
        Key("velocity", "vector", units="m/s", help="`v_0` (constrained dofs start at rest)"),
        Key("angular_velocity", "vector", units="rad/s",
            help="`omega`: `v_0 += omega x (X - center)`"),
        Key("center", "vector", lambda s: [0.0, 0.0, 0.0] if "angular_velocity" in s else None,
            units="m", help="of the initial rotation"),
        Key("reflect", "table", keys=(
            Key("point", "vector", REQUIRED, units="m"),
            Key("normal", "vector", REQUIRED, (lambda v: math.hypot(*v) > 0, "must not be zero")),
        ), help="`{ point, normal }`: start mirrored through a plane (every element inverted)"),
    ), help="absent: at rest"),
    Section("output", keys_of(OutputSpec), always=True),
    Section("solver", keys_of(SolverSpec),
            help='the step solver (absent: `preset = "auto"`)',
            fem_only="the mass-spring model has its own Newton solver: remove the section"),
    Section("obstacle", (
        Key("shape", "choice", REQUIRED, choices=lambda: tuple(OBSTACLE_CASES),
            help='`"plane"`, `"sphere"` or `"mesh"`; its keys follow'),
        Key("velocity", "vector", [0.0, 0.0, 0.0], units="m/s",
            help="rigid translation: position = start + velocity t"),
        Key("friction", "number", 0.0, NON_NEGATIVE, help="Coulomb coefficient `mu`"),
    ), array=True, help="rigid obstacles (absent: no contact term)",
        union=Union("shape", lambda: OBSTACLE_CASES), implicit_only="its terms are minimised"),
    Section("contact", keys_of(ContactSpec),
            help="the contact with `[[obstacle]]` and, with `self`, of the mesh with itself"),
    Section("damping", keys_of(DampingSpec),
            help="Rayleigh damping, a dissipation potential of the step (absent: none)",
            fem_only="the mass-spring model has discretization.spring_damping",
            implicit_only="its terms are minimised"),
)
"""Every section and key of a scene file (the one declaration)."""

SECTIONS: dict[str, Section] = {s.name: s for s in SCHEMA}





def _sections(data: Mapping[str, Any], problems: list[str]) -> dict[str, Any]:
    """Convert every section of ``data`` (defaults filled); collect the problems."""
    values: dict[str, Any] = {}
    for name in data:
        if name not in SECTIONS:
            problems.append(f"unknown section [{name}]; known sections: "
                            f"{', '.join(sorted(SECTIONS))}")
    for section in SCHEMA:
        if section.name not in data and not section.always:
            required = section.required
            if required(data) if callable(required) else required:
                problems.append(f"[{section.name}] is missing")
            continue
        content = data.get(section.name, {})
        if section.array and not isinstance(content, list):
            problems.append(f"[{section.name}] must be an array of tables: write "
                            f"[[{section.name}]]")
            continue
        if not section.array and not isinstance(content, dict):
            problems.append(f"[{section.name}] must be a table")
            continue
        tables = content if section.array else [content]
        converted = []
        for i, table in enumerate(tables):
            where = f"{section.name}[{i}]" if section.array else section.name
            try:
                converted.append(convert_section(section, table, where, problems))
            except SceneError as err:
                problems.append(str(err))
        values[section.name] = converted if section.array else converted[0]
    return values


def _canonical(values: dict[str, Any]) -> dict[str, Any]:
    """Fill the defaults that depend on other sections; ``end`` becomes ``steps``."""
    time = values.get("time", {})
    if "end" in time and "dt" in time and "steps" not in time:
        ratio = time["end"] / time["dt"]
        if math.isfinite(ratio) and ratio <= MAX_STEPS:
            time["steps"] = round(ratio)
            time.pop("end")
    disc = values.get("discretization")
    if disc is not None and disc.get("mass") is None:
        explicit = time.get("integrator") in EXPLICIT_INTEGRATORS
        disc["mass"] = "lumped" if explicit or disc.get("method") == "mass-spring" else "consistent"
    for ob in values.get("obstacle", []):
        if "normal" in ob and math.hypot(*ob["normal"]) > 0:
            norm = math.hypot(*ob["normal"])
            ob["normal"] = [c / norm for c in ob["normal"]]
    for d in values.get("dirichlet", []):
        if "rotation" not in d:
            comps = d.setdefault("components", list(COMPONENTS))
            disp = d.get("displacement", [0.0] * len(comps))
            if len(disp) == len(comps) and len(comps) < 3:
                full = [0.0, 0.0, 0.0]
                for c, v in zip(comps, disp, strict=True):
                    full[COMPONENTS.index(c)] = v
                disp = full
            d["displacement"] = disp
    return values


def _validated(data: Mapping[str, Any], base: Path) -> tuple[list[str], dict[str, Any]]:
    """Every problem of ``data`` and its canonical values (valid where no problem names them)."""
    problems: list[str] = []
    values = _sections(data, problems)
    resolve_paths(values, base, problems)
    for rule in (*RULES, Rule("sections: where they apply", partial(scope_problems, SCHEMA))):
        problems += [p for p in rule.check(values)
                     if p not in problems and not _named_already(p, problems)]
    return problems, _canonical(values)


def _named_already(problem: str, problems: list[str]) -> bool:
    """A rule's problem about a key whose given value was reported already (a follow-on).

    ``time.steps = 3.5`` is reported as not an integer; that the scene then gives neither
    ``time.end`` nor ``time.steps`` follows from it and is not reported again.
    """
    keys = re.findall(r"\b[a-z_]+(?:\[\d+\])?\.[a-z_]+\b", problem)
    return any(p.startswith(f"{key} ") for key in keys for p in problems)


def _defaults(section: str) -> dict[str, Any]:
    """The default table of ``section`` (its keys' defaults, as a file without it gets)."""
    return convert_table(SECTIONS[section].keys, {}, section)


def _build(values: dict[str, Any], path: Path | None) -> Scene:
    """The typed :class:`Scene` of canonical, valid ``values``."""
    return Scene(path, values, _defaults)


def parse_scene(data: Mapping[str, Any], base: Path, path: Path | None = None) -> Scene:
    """Validate a scene given as a TOML-like dictionary.

    Args:
        data: the parsed TOML document.
        base: the folder that relative paths (``mesh.file``) are taken from.
        path: the scene file, if any, for messages and the summary.

    Raises:
        SceneError: naming the first offending key or value (:func:`scene_problems` lists
            them all).
    """
    problems, values = _validated(data, base)
    if problems:
        raise SceneError(problems[0])
    return _build(values, path)


def scene_problems(data: Mapping[str, Any], base: Path) -> tuple[list[str], dict[str, Any]]:
    """Return every problem of a scene dictionary, and the parts that are valid.

    The parts (``mesh``, ``dirichlet``, ``traction``, ``bodies``, ``obstacles``, ``contact``)
    are typed specs of the sections that no problem names, and ``probes`` the probe points
    where that key is valid, for checking them against the mesh
    (:func:`solver.mesh.distribute.check_mesh`).
    """
    problems, values = _validated(data, base)

    def named(section: str) -> bool:
        """True if a problem other than an unknown key (the rest is still checked) names it."""
        return any(not p.startswith("unknown key") and (
            p.startswith((f"{section}.", f"{section}[", f"[{section}]", f"[[{section}]]"))
            or f" {section}." in p)
            for p in problems)

    parts: dict[str, Any] = {}
    if "mesh" in values and not named("mesh"):
        parts["mesh"] = mesh_spec(values["mesh"])
    elif has_parts(values) and not named("body"):
        parts["mesh"] = scene_mesh_spec(values)
    if not named("dirichlet"):
        parts["dirichlet"] = tuple(dirichlet_spec(d) for d in values.get("dirichlet", []))
    if not named("traction"):
        parts["traction"] = tuple(traction_spec(t) for t in values.get("traction", []))
    if values.get("obstacle") and not named("obstacle") and not named("contact"):
        parts["obstacles"] = tuple(make_obstacle(ob) for ob in values["obstacle"])
        parts["contact"] = contact_spec(values.get("contact") or _defaults("contact"))
    probes = values.get("output", {}).get("probes")
    if probes and not any(p.startswith("output.probes") for p in problems):
        parts["probes"] = probes  # checked against the mesh whatever else [output] gets wrong
    if not named("body") and not named("material"):
        parts["bodies"] = tuple(body_spec(b, values["material"], body_name(b, i))
                                for i, b in enumerate(values.get("body", [])))
    contact = values.get("contact") or {}
    if contact.get("self") and not named("contact") and not named("discretization"):
        parts["self_contact"] = True
        parts["contact"] = contact_spec(contact)
    return problems, parts


def load_scene(path: str | Path) -> Scene:
    """Read and validate the scene file at ``path``.

    Raises:
        SceneError: for a missing or unreadable file, TOML syntax errors and invalid values.
    """
    return parse_scene(read_toml(path), Path(path).parent, Path(path))


def read_toml(path: str | Path) -> dict[str, Any]:
    """The TOML document at ``path``, or a one-line :class:`SceneError`."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as err:
        raise SceneError(f"cannot read scene file {str(path)!r}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise SceneError(f"{path}: not a UTF-8 text file") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{path}: invalid TOML: {err}") from None
    except RecursionError:
        raise SceneError(f"{path}: invalid TOML: nested too deeply") from None


_EXCLUSIVE = {("time", "end"): "steps", ("time", "steps"): "end",
              ("mesh", "file"): "generator", ("mesh", "generator"): "file"}
"""Setting one key of a pair removes the other (:func:`with_changes`)."""


def with_changes(scene: Scene, changes: Mapping[str, Any]) -> Scene:
    """Return ``scene`` with ``changes`` applied (:func:`apply_changes`) and validated again.

    Raises:
        SceneError: for a change that makes the scene invalid, naming the key.
    """
    data = apply_changes(scene.to_dict(), changes)
    base = scene.path.parent if scene.path is not None else Path.cwd()
    return parse_scene(data, base, scene.path)


def apply_changes(data: dict[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """Apply ``changes`` to a scene's TOML tables ``data`` (in place; returned).

    ``changes`` maps ``"section.key"`` (``"dirichlet[0].group"`` for arrays) to a value;
    ``None`` removes a key, ``{"section": None}`` a section; e.g.
    ``{"mesh.resolution": 0.025, "time.steps": 8}``. Setting one key of an exclusive pair
    (``time.end``/``time.steps``, ``mesh.file``/``mesh.generator``) removes the other.
    """
    for dotted, value in changes.items():
        section, _, key = dotted.partition(".")
        index = None
        if section.endswith("]"):
            section, _, idx = section[:-1].partition("[")
            index = int(idx)
        if not key:
            if value is None:
                data.pop(section, None)
            else:
                data[section] = copy.deepcopy(value)
            continue
        table = data.setdefault(section, [] if SECTIONS.get(section, Section("", ())).array
                                else {})
        if not isinstance(table, dict | list):
            raise SceneError(f"{dotted}: [{section}] must be a table, got {table!r}")
        if isinstance(table, list) and len(table) <= (index or 0):
            raise SceneError(f"{dotted}: [[{section}]] has {len(table)} entries")
        target = table[index or 0] if isinstance(table, list) else table
        if value is None:
            target.pop(key, None)
            continue
        target[key] = copy.deepcopy(value)
        target.pop(_EXCLUSIVE.get((section, key), ""), None)
        if (section, key) == ("mesh", "file"):
            target.pop("size", None)
            target.pop("resolution", None)
    return data


def with_overrides(scene: Scene, steps: int | None = None, preset: str | None = None) -> Scene:
    """Return ``scene`` with ``--steps`` or ``--preset`` applied (``None`` keeps the scene's)."""
    if steps is not None:
        if steps < 1:
            raise SceneError(f"--steps must be >= 1, got {steps}")
        if steps > MAX_STEPS:
            raise SceneError(f"--steps must be at most {MAX_STEPS}, got {steps}")
        scene = with_changes(scene, {"time.steps": steps})
    if preset is not None:
        if scene.discretization.method == "mass-spring":
            raise SceneError("--preset does not apply to the mass-spring model (it has its own "
                             "Newton solver)")
        if preset not in PRESET_NAMES:
            raise SceneError(f"--preset {preset!r} is not known; choose one of "
                             f"{', '.join(PRESET_NAMES)}")
        scene = with_changes(scene, {"solver.preset": preset})
    return scene



def key_table() -> str:
    """The Markdown table of every key (docs/scenes.md)."""
    return _key_table(SCHEMA)
