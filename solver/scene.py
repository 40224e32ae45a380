"""The declarative scene: one schema, from which parsing, validation, echo and overrides follow.

:data:`SCHEMA` declares every section and key once (kind, default, units, check, help); the
choices come from the registries (materials, integrators, presets). From it:

* :func:`parse_scene` / :func:`load_scene`: the first problem, as a :class:`SceneError`;
* :func:`scene_problems`: every problem at once (``validate``), and the parts that are valid;
* :meth:`Scene.to_dict`: the validated scene as a TOML-like dict, defaults filled in (what
  ``summary.json`` echoes and checkpoints compare);
* :func:`with_changes`: a validated override, ``with_changes(scene, {"time.steps": 8})``;
* :func:`key_table`: the README's table of keys.

Checks across keys are the named :data:`RULES`. Every message is one line naming the key
(``section.key``, ``dirichlet[0].group``), the value or the file. Unknown sections and keys are
errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from solver.integrators import EXPLICIT_INTEGRATORS, INTEGRATORS
from solver.materials import MATERIALS, lame_parameters
from solver.obstacles import SHAPES, Obstacle, make_obstacle
from solver.presets import PRESET_NAMES
from solver.trust import scene_option_problem


class SceneError(ValueError):
    """A scene file that cannot be run; the message is one line naming the key or file."""


# -- the typed scene ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshSpec:
    """Where the mesh comes from: a ``.msh`` or ``.geo`` file, or the ``box`` generator."""

    file: Path | None = None
    generator: str | None = None
    size: tuple[float, float, float] = (1.0, 1.0, 1.0)
    resolution: float | None = 0.1
    """The element size of the generator or of a ``.geo`` file (``None``: the file's own)."""


@dataclass(frozen=True)
class MaterialSpec:
    """The material model name, ``(E, nu)`` and the density ``rho``."""

    model: str
    youngs_modulus: float
    poisson_ratio: float
    density: float


@dataclass(frozen=True)
class Discretization:
    """FEM space and mass matrix choices."""

    method: str = "fem"
    degree: int = 1
    mass: str = "consistent"
    quadrature_degree: int | None = None
    spring_damping: float = 0.0
    """Dashpot coefficient along the springs of the mass-spring model (N s/m)."""


@dataclass(frozen=True)
class TimeSpec:
    """The integrator, its step ``dt``, the number of steps and the step-size control."""

    integrator: str
    dt: float
    steps: int
    max_cutbacks: int = 8

    @property
    def end(self) -> float:
        """The final time ``steps * dt``."""
        return self.steps * self.dt


@dataclass(frozen=True)
class Rotation:
    """A rigid rotation of a group about ``axis`` through ``center`` at ``rate`` rad/s."""

    axis: tuple[float, float, float]
    center: tuple[float, float, float]
    rate: float


@dataclass(frozen=True)
class Dirichlet:
    """A prescribed displacement on a named facet group, optionally on some components only.

    The displacement is ``displacement * min(1, t / ramp)`` (``ramp = 0``: at once), or, with
    a rotation, ``R(rate t) (X - center) + center - X``.
    """

    group: str
    displacement: tuple[float, ...]
    components: tuple[int, ...] = (0, 1, 2)
    ramp: float = 0.0
    rotation: Rotation | None = None


@dataclass(frozen=True)
class Reflection:
    """An initial state mirrored through the plane through ``point`` with ``normal``."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclass(frozen=True)
class Traction:
    """A constant surface traction (force per reference area) on a named facet group."""

    group: str
    value: tuple[float, float, float]


@dataclass(frozen=True)
class OutputSpec:
    """What to write: XDMF every ``every`` steps and the probe points."""

    every: int = 1
    xdmf: bool = True
    probes: dict[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class SolverSpec:
    """A named PETSc option set plus raw options (raw options win)."""

    preset: str = "auto"
    options: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class ContactSpec:
    """``[contact]``: ``d_hat``, the barrier stiffness, ``eps_v`` and the facet groups.

    ``distance = None``: the default fraction of the bounding box; ``stiffness = 0``: the
    automatic rule; ``groups = ()``: the whole boundary.
    """

    distance: float | None = None
    stiffness: float = 0.0
    friction_velocity: float = 1e-3
    groups: tuple[str, ...] = ()


@dataclass(frozen=True)
class DampingSpec:
    """``[damping]``: Rayleigh ``alpha`` (1/s, mass) and ``beta`` (s, stiffness)."""

    mass: float = 0.0
    stiffness: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene (make changed copies with :func:`with_changes`)."""

    path: Path | None
    mesh: MeshSpec
    material: MaterialSpec
    discretization: Discretization
    time: TimeSpec
    gravity: tuple[float, float, float] | None = None
    dirichlet: tuple[Dirichlet, ...] = ()
    traction: tuple[Traction, ...] = ()
    initial_velocity: tuple[float, float, float] | None = None
    initial_spin: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    """``(omega, center)``: an initial rigid rotation ``v += omega x (X - center)``."""
    initial_reflection: Reflection | None = None
    output: OutputSpec = field(default_factory=OutputSpec)
    solver: SolverSpec = field(default_factory=SolverSpec)
    obstacles: tuple[Obstacle, ...] = ()
    contact: ContactSpec = field(default_factory=ContactSpec)
    damping: DampingSpec | None = None
    values: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)
    """The validated TOML-like form, defaults filled in (read it through :meth:`to_dict`)."""

    def to_dict(self) -> dict[str, Any]:
        """Return the scene as a TOML-like dict that :func:`parse_scene` turns back into it."""
        return copy.deepcopy(self.values)


# -- the schema --------------------------------------------------------------------------------

REQUIRED = object()
"""The default of a key that must be given."""

_COMPONENTS = ("x", "y", "z")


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


@dataclass(frozen=True)
class Section:
    """A ``[section]`` (or an array of tables ``[[section]]``) and its keys."""

    name: str
    keys: tuple[Key, ...]
    array: bool = False
    required: bool = False
    always: bool = False
    """Present with its defaults when the file has no such section."""
    help: str = ""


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


SCHEMA: tuple[Section, ...] = (
    Section("mesh", (
        Key("file", "path", help="a gmsh `.msh` (tetrahedra, named physical groups) or `.geo` "
            "(meshed by gmsh at `resolution`), relative to the scene file"),
        Key("generator", "choice", choices=lambda: ("box",),
            help='`"box"`: `[0,Lx]x[0,Ly]x[0,Lz]`, faces `xmin xmax ymin ymax zmin zmax`, '
            "volume `body`"),
        Key("size", "vector", default=lambda s: [1.0, 1.0, 1.0] if "generator" in s else None,
            check=(lambda v: min(v) > 0, "must be positive"), units="m",
            help="`[Lx, Ly, Lz]` of the box"),
        Key("resolution", "number", check=POSITIVE, units="m",
            default=lambda s: min(s["size"]) / 4 if "generator" in s and "size" in s else None,
            help="element size (box: default `min(size)/4`; `.geo`: default the file's own)"),
    ), required=True),
    Section("material", (
        Key("model", "choice", REQUIRED, choices=lambda: tuple(MATERIALS),
            help="the strain-energy density (see the table above)"),
        Key("youngs_modulus", "number", REQUIRED, POSITIVE, units="Pa", help="`E`"),
        Key("poisson_ratio", "number", REQUIRED,
            (lambda v: -1.0 < v < 0.5, "must be in (-1, 0.5)"), help="`nu`"),
        Key("density", "number", REQUIRED, POSITIVE, units="kg/m^3", help="`rho`"),
    ), required=True),
    Section("time", (
        Key("integrator", "choice", "implicit-euler", choices=lambda: tuple(INTEGRATORS),
            help='`"implicit-euler"`, `"bdf2"` (second order), `"quasi-static"` (no inertia, '
            'loads ramped by `t/end`), `"explicit-euler"`, `"symplectic-euler"` (lumped mass, '
            "no solve)"),
        Key("dt", "number", REQUIRED, POSITIVE, units="s", help="the (largest) step"),
        Key("end", "number", check=POSITIVE, units="s",
            help="the final time, a whole number of steps (or give `steps`)"),
        Key("steps", "integer", check=(lambda v: 1 <= v <= MAX_STEPS,
                                       f"must be in [1, {MAX_STEPS}]"),
            help="the number of steps (or give `end`)"),
        Key("max_cutbacks", "integer", 8, (lambda v: 0 <= v <= 40, "must be in [0, 40]"),
            help="halvings of a failed step before the run stops"),
    ), required=True),
    Section("discretization", (
        Key("method", "choice", "fem", choices=lambda: ("fem", "mass-spring"),
            help='`"fem"` or `"mass-spring"` (the reference model: degree 1, lumped mass)'),
        Key("degree", "integer", 1, (lambda v: v in (1, 2), "must be 1 or 2"),
            help="Lagrange degree"),
        Key("mass", "choice", lambda s: None, choices=lambda: ("consistent", "lumped"),
            help='`"consistent"` or `"lumped"` (HRZ diagonal); default `"lumped"` for explicit '
            'integrators and the mass-spring model, else `"consistent"`'),
        Key("quadrature_degree", "integer",
            check=(lambda v: 0 <= v <= MAX_QUADRATURE_DEGREE,
                   f"must be in [0, {MAX_QUADRATURE_DEGREE}]"),
            help="of the elastic forms (default P1: 1; P2: `linear` 2, others 4)"),
        Key("spring_damping", "number", 0.0, NON_NEGATIVE, units="N s/m",
            help="dashpots along the springs (mass-spring only)"),
    ), always=True),
    Section("gravity", (
        Key("acceleration", "vector", REQUIRED, units="m/s^2", help="body force `rho g`"),
    ), help="absent: no gravity"),
    Section("dirichlet", (
        Key("group", "text", REQUIRED, help="a facet group"),
        Key("displacement", "numbers", help="prescribed displacement, one value per component "
            "(default 0)", units="m"),
        Key("components", "components", help='e.g. `["x", "z"]` (default all)'),
        Key("ramp", "number", 0.0, NON_NEGATIVE, units="s",
            help="the displacement grows linearly to its value over `ramp` s (0: at once)"),
        Key("rotation", "table", keys=(
            Key("axis", "vector", REQUIRED, (lambda v: math.hypot(*v) > 0, "must not be zero")),
            Key("center", "vector", REQUIRED, units="m"),
            Key("rate", "number", REQUIRED, units="rad/s"),
        ), help="`{ axis, center, rate }`: the group turns rigidly (instead of `displacement`)"),
    ), array=True, help="absent: no prescribed displacement"),
    Section("traction", (
        Key("group", "text", REQUIRED, help="a facet group"),
        Key("value", "vector", REQUIRED, units="Pa", help="force per reference area"),
    ), array=True, help="absent: no traction"),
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
    Section("output", (
        Key("every", "integer", 1, AT_LEAST_ONE, help="XDMF every N steps (and the last)"),
        Key("xdmf", "bool", True, help="write `displacement.xdmf`"),
        Key("probes", "points", {}, units="m", help="`{ name = [x, y, z] }`: columns of "
            "`steps.csv`"),
    ), always=True),
    Section("solver", (
        Key("preset", "choice", "auto", choices=lambda: PRESET_NAMES,
            help="a named PETSc option set"),
        Key("options", "options", {}, help="PETSc options without prefix, over the preset"),
    )),
    Section("obstacle", (
        Key("shape", "choice", REQUIRED, choices=lambda: SHAPES,
            help='`"plane"` (`point`, `normal`) or `"sphere"` (`center`, `radius`)'),
        Key("point", "vector", units="m", help="plane: a point on it"),
        Key("normal", "vector", check=NONZERO,
            help="plane: towards the side the body stays on (normalised)"),
        Key("center", "vector", units="m", help="sphere: its centre"),
        Key("radius", "number", check=POSITIVE, units="m", help="sphere: bodies stay outside"),
        Key("velocity", "vector", [0.0, 0.0, 0.0], units="m/s",
            help="rigid translation: position = start + velocity t"),
        Key("friction", "number", 0.0, NON_NEGATIVE, help="Coulomb coefficient `mu`"),
    ), array=True, help="rigid obstacles (absent: no contact term)"),
    Section("contact", (
        Key("distance", "number", check=POSITIVE, units="m",
            help="`d_hat`: the barrier acts below this gap (default 1e-3 of the mesh's "
            "bounding-box diagonal)"),
        Key("stiffness", "number", 0.0, NON_NEGATIVE, units="Pa/m",
            help="barrier stiffness `kappa` (0: `E / d_hat`)"),
        Key("friction_velocity", "number", 1e-3, POSITIVE, units="m/s",
            help="`eps_v`: slip speed below which friction is smoothed"),
        Key("groups", "names", help="facet groups that may touch (default the whole boundary)"),
    ), help="optional settings of the contact with `[[obstacle]]`"),
    Section("damping", (
        Key("mass", "number", 0.0, NON_NEGATIVE, units="1/s", help="Rayleigh `alpha`"),
        Key("stiffness", "number", 0.0, NON_NEGATIVE, units="s",
            help="Rayleigh `beta` (times the small-strain stiffness `K_0`)"),
    ), help="Rayleigh damping, a dissipation potential of the step (absent: none)"),
)
"""Every section and key of a scene file (the one declaration)."""

SECTIONS: dict[str, Section] = {s.name: s for s in SCHEMA}


# -- converting values -------------------------------------------------------------------------


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(v: Any, where: str) -> float:
    if not _is_number(v):
        raise SceneError(f"{where} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise SceneError(f"{where} must be finite, got {v!r}")
    return float(v)


def _numbers(v: Any, where: str, n: Sequence[int]) -> list[float]:
    if not isinstance(v, list) or len(v) not in n or not all(_is_number(x) for x in v):
        count = " or ".join(str(k) for k in n)
        raise SceneError(f"{where} must be a list of {count} numbers, got {v!r}")
    if not all(math.isfinite(x) for x in v):
        raise SceneError(f"{where} must be finite, got {v!r}")
    return [float(x) for x in v]


def _components(v: Any, where: str) -> list[str]:
    if (not isinstance(v, list) or not v or any(c not in _COMPONENTS for c in v)
            or len(set(v)) != len(v)):
        raise SceneError(f'{where} must be a subset of ["x", "y", "z"], got {v!r}')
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
    elif key.kind in _LISTS:
        out = _LISTS[key.kind](v, where)
    elif key.kind == "table":
        out = _table(key.keys, v, where)
    else:
        out = _scalar(key.kind, v, where)
    if key.check is not None and not key.check[0](out):
        raise SceneError(f"{where} {key.check[1]}, got {v!r}")
    return out


def _table(keys: Sequence[Key], table: Any, where: str,
           problems: list[str] | None = None) -> dict[str, Any]:
    """Convert a table by its keys (defaults filled); collect or raise the problems."""
    if not isinstance(table, dict):
        raise SceneError(f"{where} must be a table")
    known = {k.name for k in keys}
    unknown = [k for k in table if k not in known]
    errors: list[str] = [f"unknown key {where}.{k}; known keys: {', '.join(sorted(known))}"
                         for k in unknown]
    out: dict[str, Any] = {}
    for key in keys:
        try:
            value = _value(key, table, out, where)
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


def _value(key: Key, table: dict[str, Any], done: dict[str, Any], where: str) -> Any:
    if key.name in table:
        return _convert(key, table[key.name], f"{where}.{key.name}")
    default = key.default(done) if callable(key.default) else key.default
    if default is REQUIRED:
        raise SceneError(f"{where}.{key.name} is missing")
    return copy.deepcopy(default)


# -- rules across keys -------------------------------------------------------------------------


@dataclass(frozen=True)
class Rule:
    """A check across keys: ``check(values)`` returns the problems (one line each)."""

    name: str
    check: Callable[[dict[str, Any]], list[str]]


def _exactly_one(section: str, a: str, b: str) -> Rule:
    def check(values: dict[str, Any]) -> list[str]:
        sec = values.get(section)
        if sec is None or (a in sec) != (b in sec):
            return []
        return [f"[{section}] needs exactly one of {section}.{a} and {section}.{b}"]

    return Rule(f"{section}: one of {a} and {b}", check)


def _whole_steps(values: dict[str, Any]) -> list[str]:
    time = values.get("time", {})
    if "end" not in time or "dt" not in time or "steps" in time:
        return []
    ratio = time["end"] / time["dt"]
    if not math.isfinite(ratio) or ratio > MAX_STEPS:
        return [f"time.end / time.dt = {ratio:g} steps; at most {MAX_STEPS} are allowed"]
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * max(1.0, ratio):
        return [f"time.end = {time['end']} is not a whole number of steps of "
                f"time.dt = {time['dt']}"]
    return []


def _mass_kind(values: dict[str, Any]) -> list[str]:
    disc, integrator = values.get("discretization", {}), values.get("time", {}).get("integrator")
    mass, method = disc.get("mass"), disc.get("method", "fem")
    if integrator in EXPLICIT_INTEGRATORS and mass == "consistent":
        return [f'time.integrator = "{integrator}" needs discretization.mass = "lumped", '
                f"got 'consistent'"]
    if method == "mass-spring" and mass == "consistent":
        return ['discretization.method = "mass-spring" has a lumped mass, got \'consistent\'']
    return []


def _mass_spring(values: dict[str, Any]) -> list[str]:
    disc = values.get("discretization", {})
    problems = []
    if disc.get("method") == "mass-spring":
        if disc.get("degree", 1) != 1:
            problems.append("discretization.degree must be 1 for the mass-spring model (its "
                            f"nodes are the mesh vertices), got {disc['degree']}")
        if "solver" in values:
            problems.append('[solver] does not apply to discretization.method = "mass-spring" '
                            "(it has its own Newton solver): remove the section")
    elif disc.get("spring_damping", 0.0) > 0.0:
        problems.append('discretization.spring_damping is for the "mass-spring" method only, '
                        f"got {disc['spring_damping']}")
    return problems


def _mesh_keys(values: dict[str, Any]) -> list[str]:
    mesh = values.get("mesh", {})
    problems = []
    if "file" in mesh and "size" in mesh:
        problems.append("mesh.size is for mesh.generator, not mesh.file")
    if "file" in mesh and "resolution" in mesh and not str(mesh["file"]).endswith(".geo"):
        problems.append("mesh.resolution is for mesh.generator or a .geo file, not a .msh")
    if mesh and "file" not in mesh and "generator" not in mesh:
        problems.append("[mesh] needs exactly one of mesh.file and mesh.generator")
    return problems


def _dirichlet_values(values: dict[str, Any]) -> list[str]:
    problems = []
    for i, d in enumerate(values.get("dirichlet", [])):
        where = f"dirichlet[{i}]"
        comps = d.get("components", list(_COMPONENTS))
        disp = d.get("displacement")
        if "rotation" in d and ("displacement" in d or "components" in d):
            problems.append(f"{where}: give either rotation or displacement/components")
        elif disp is not None and len(disp) not in (3, len(comps)):
            problems.append(f"{where}.displacement must be a list of {len(comps)} or 3 numbers, "
                            f"got {disp!r}")
    return problems


def _lame_finite(values: dict[str, Any]) -> list[str]:
    m = values.get("material", {})
    if "youngs_modulus" not in m or "poisson_ratio" not in m:
        return []
    mu, lmbda = lame_parameters(m["youngs_modulus"], m["poisson_ratio"])
    if not (math.isfinite(mu) and math.isfinite(lmbda)):
        return [f"material.youngs_modulus = {m['youngs_modulus']} gives non-finite Lame "
                "parameters"]
    return []


def _small_dt(values: dict[str, Any]) -> list[str]:
    dt = values.get("time", {}).get("dt")
    if dt is not None and dt < MIN_DT:
        return [f"time.dt must be >= {MIN_DT:g} s (1/dt^2 must stay a number), got {dt}"]
    return []


_SHAPE_KEYS = {"plane": ("point", "normal"), "sphere": ("center", "radius")}


def _obstacle_keys(values: dict[str, Any]) -> list[str]:
    problems = []
    for i, ob in enumerate(values.get("obstacle", [])):
        shape = ob.get("shape")
        if shape not in _SHAPE_KEYS:
            continue
        for key in _SHAPE_KEYS[shape]:
            if key not in ob:
                problems.append(f'obstacle[{i}].{key} is missing (shape = "{shape}")')
        for other, keys in _SHAPE_KEYS.items():
            problems += [f'obstacle[{i}].{key} is for shape = "{other}", not "{shape}"'
                         for key in keys if other != shape and key in ob]
    return problems


def _contact_use(values: dict[str, Any]) -> list[str]:
    integrator = values.get("time", {}).get("integrator")
    problems = []
    for section in ("obstacle", "damping"):
        if section in values and integrator in EXPLICIT_INTEGRATORS:
            problems.append(f'[{"[obstacle]" if section == "obstacle" else section}] needs an '
                            f'implicit integrator (its terms are minimised), got time.integrator '
                            f'= "{integrator}"')
    if "contact" in values and not values.get("obstacle"):
        problems.append("[contact] has no effect without an [[obstacle]]: add one or remove it")
    if "damping" in values and values.get("discretization", {}).get("method") == "mass-spring":
        problems.append('[damping] is for the FEM; the "mass-spring" model has '
                        "discretization.spring_damping")
    return problems


RULES: tuple[Rule, ...] = (
    Rule("time: 1/dt^2 is a number", _small_dt),
    _exactly_one("mesh", "file", "generator"),
    Rule("mesh: keys of the mesh source", _mesh_keys),
    _exactly_one("time", "end", "steps"),
    Rule("time: end is a whole number of steps", _whole_steps),
    Rule("time: steps or end given", lambda v: [] if "time" not in v or {"end", "steps"} & set(
        v["time"]) else ["[time] needs exactly one of time.end and time.steps"]),
    Rule("discretization: the mass an integrator and a model need", _mass_kind),
    Rule("discretization: what the mass-spring model cannot use", _mass_spring),
    Rule("dirichlet: a displacement or a rotation", _dirichlet_values),
    Rule("material: finite Lame parameters", _lame_finite),
    Rule("obstacle: the keys of its shape", _obstacle_keys),
    Rule("obstacle, contact, damping: where they apply", _contact_use),
)
"""The checks across keys, in the order they are reported."""


# -- parse, validate, build --------------------------------------------------------------------


def _sections(data: Mapping[str, Any], problems: list[str]) -> dict[str, Any]:
    """Convert every section of ``data`` (defaults filled); collect the problems."""
    values: dict[str, Any] = {}
    for name in data:
        if name not in SECTIONS:
            problems.append(f"unknown section [{name}]; known sections: "
                            f"{', '.join(sorted(SECTIONS))}")
    for section in SCHEMA:
        if section.name not in data and not section.always:
            if section.required:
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
                converted.append(_table(section.keys, table, where, problems))
            except SceneError as err:
                problems.append(str(err))
        values[section.name] = converted if section.array else converted[0]
    return values


def _resolve_paths(values: dict[str, Any], base: Path, problems: list[str]) -> None:
    mesh = values.get("mesh", {})
    if "file" not in mesh:
        return
    path = Path(mesh["file"])
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        problems.append(f"mesh.file: no such file {str(path)!r}")
    elif path.suffix not in (".msh", ".geo"):
        problems.append(f"mesh.file must be a .msh or .geo file, got {str(path)!r}")
    mesh["file"] = str(path)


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
            comps = d.setdefault("components", list(_COMPONENTS))
            disp = d.get("displacement", [0.0] * len(comps))
            if len(disp) == len(comps) and len(comps) < 3:
                full = [0.0, 0.0, 0.0]
                for c, v in zip(comps, disp, strict=True):
                    full[_COMPONENTS.index(c)] = v
                disp = full
            d["displacement"] = disp
    return values


def _validated(data: Mapping[str, Any], base: Path) -> tuple[list[str], dict[str, Any]]:
    """Every problem of ``data`` and its canonical values (valid where no problem names them)."""
    problems: list[str] = []
    values = _sections(data, problems)
    _resolve_paths(values, base, problems)
    for rule in RULES:
        problems += [p for p in rule.check(values) if p not in problems]
    return problems, _canonical(values)


def _vec(v: Sequence[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _mesh_spec(m: dict[str, Any]) -> MeshSpec:
    if "file" in m:
        return MeshSpec(file=Path(m["file"]), resolution=m.get("resolution"))
    return MeshSpec(generator=m["generator"], size=_vec(m["size"]), resolution=m["resolution"])


def _dirichlet(d: dict[str, Any]) -> Dirichlet:
    if "rotation" in d:
        r = d["rotation"]
        return Dirichlet(d["group"], (0.0, 0.0, 0.0), (0, 1, 2), d["ramp"],
                         Rotation(_vec(r["axis"]), _vec(r["center"]), r["rate"]))
    comps = tuple(_COMPONENTS.index(c) for c in d["components"])
    return Dirichlet(d["group"], tuple(d["displacement"]), comps, d["ramp"])


def _initial(i: dict[str, Any]) -> dict[str, Any]:
    reflect = i.get("reflect")
    return {
        "initial_velocity": _vec(i["velocity"]) if "velocity" in i else None,
        "initial_spin": (_vec(i["angular_velocity"]), _vec(i["center"]))
        if "angular_velocity" in i else None,
        "initial_reflection": Reflection(_vec(reflect["point"]), _vec(reflect["normal"]))
        if reflect else None,
    }


def _contact_spec(c: dict[str, Any]) -> ContactSpec:
    return ContactSpec(c.get("distance"), c.get("stiffness", 0.0),
                       c.get("friction_velocity", 1e-3), tuple(c.get("groups", ())))


def _build(values: dict[str, Any], path: Path | None) -> Scene:
    """The typed :class:`Scene` of canonical, valid ``values``."""
    t, out = values["time"], values["output"]
    return Scene(
        path=path,
        mesh=_mesh_spec(values["mesh"]),
        material=MaterialSpec(**values["material"]),
        discretization=Discretization(**values["discretization"]),
        time=TimeSpec(t["integrator"], t["dt"], t["steps"], t["max_cutbacks"]),
        gravity=_vec(values["gravity"]["acceleration"]) if "gravity" in values else None,
        dirichlet=tuple(_dirichlet(d) for d in values.get("dirichlet", [])),
        traction=tuple(Traction(t["group"], _vec(t["value"]))
                       for t in values.get("traction", [])),
        **_initial(values.get("initial", {})),
        output=OutputSpec(out["every"], out["xdmf"], {k: _vec(v) for k, v in
                                                      out["probes"].items()}),
        solver=SolverSpec(**values["solver"]) if "solver" in values else SolverSpec(),
        obstacles=tuple(make_obstacle(ob) for ob in values.get("obstacle", [])),
        contact=_contact_spec(values.get("contact", {})),
        damping=DampingSpec(**values["damping"]) if "damping" in values else None,
        values=values,
    )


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

    The parts (``mesh``, ``dirichlet``, ``traction``, ``output``) are typed specs of the
    sections that no problem names, for checking them against the mesh
    (:func:`solver.meshes.check_mesh`).
    """
    problems, values = _validated(data, base)

    def named(section: str) -> bool:
        """True if a problem other than an unknown key (the rest is still checked) names it."""
        return any(not p.startswith("unknown key") and (
            p.startswith((f"{section}.", f"{section}[", f"[{section}]")) or f" {section}." in p)
            for p in problems)

    parts: dict[str, Any] = {}
    if "mesh" in values and not named("mesh"):
        parts["mesh"] = _mesh_spec(values["mesh"])
    if not named("dirichlet"):
        parts["dirichlet"] = tuple(_dirichlet(d) for d in values.get("dirichlet", []))
    if not named("traction"):
        parts["traction"] = tuple(Traction(t["group"], _vec(t["value"]))
                                  for t in values.get("traction", []))
    if values.get("obstacle") and not named("obstacle") and not named("contact"):
        parts["obstacles"] = tuple(make_obstacle(ob) for ob in values["obstacle"])
        parts["contact"] = _contact_spec(values.get("contact", {}))
    if "output" in values and not named("output"):
        parts["output"] = OutputSpec(probes={k: _vec(v) for k, v in
                                             values["output"]["probes"].items()})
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
    """Return ``scene`` with ``changes`` applied and validated again.

    Args:
        scene: a validated scene.
        changes: ``{"section.key": value}`` (``"dirichlet[0].group"`` for arrays; ``None``
            removes a key, ``{"section": None}`` a section), e.g.
            ``{"mesh.resolution": 0.025, "time.steps": 8}``.

    Raises:
        SceneError: for a change that makes the scene invalid, naming the key.
    """
    data = scene.to_dict()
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
        target = table[index or 0] if isinstance(table, list) else table
        if value is None:
            target.pop(key, None)
        else:
            target[key] = copy.deepcopy(value)
            other = _EXCLUSIVE.get((section, key))
            if other:
                target.pop(other, None)
            if (section, key) == ("mesh", "file"):
                target.pop("size", None)
                target.pop("resolution", None)
    base = scene.path.parent if scene.path is not None else Path.cwd()
    return parse_scene(data, base, scene.path)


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
    """The Markdown table of every key (the README's "Scene files" table)."""
    rows = ["| key | kind | default | units | meaning |", "|---|---|---|---|---|"]
    for section in SCHEMA:
        head = f"[[{section.name}]]" if section.array else f"[{section.name}]"
        if section.help:
            rows.append(f"| `{head}` | section | | | {section.help} |")
        for key in section.keys:
            rows.append(f"| `{head} {key.name}` | {_kind(key)} | {_default(key)} | "
                        f"{key.units} | {key.help} |")
    return "\n".join(rows) + "\n"


def _kind(key: Key) -> str:
    if key.kind == "choice" and key.choices is not None:
        return "one of " + ", ".join(f"`{c}`" for c in key.choices())
    if key.kind == "table":
        return "table of " + ", ".join(f"`{k.name}`" for k in key.keys)
    return {"vector": "`[x, y, z]`", "numbers": "1 to 3 numbers", "points": "table of vectors",
            "options": "table", "components": "list of `x`, `y`, `z`",
            "names": "list of names"}.get(key.kind, key.kind)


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
