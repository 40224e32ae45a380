"""The declarative scene: a TOML file parsed and validated into frozen dataclasses.

Every problem is reported as a :class:`SceneError` whose one-line message names the offending
key (``section.key``), value or file. Unknown sections and keys are errors too, so that a typo
never silently falls back to a default. The format is documented in the README.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from solver.integrators import EXPLICIT_INTEGRATORS, INTEGRATORS
from solver.materials import MATERIALS, lame_parameters
from solver.presets import PRESET_NAMES


class SceneError(ValueError):
    """A scene file that cannot be run; the message is one line naming the key or file."""


@dataclass(frozen=True)
class MeshSpec:
    """Where the mesh comes from: a ``.msh`` file or the ``box`` generator."""

    file: Path | None = None
    generator: str | None = None
    size: tuple[float, float, float] = (1.0, 1.0, 1.0)
    resolution: float = 0.1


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
    """The integrator, its step ``dt``, the number of steps and the step-size control.

    A failed step is retried with half the step, at most ``max_cutbacks`` times in a row;
    after two successful steps the step doubles again, never beyond ``dt``.
    """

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
class Scene:
    """A complete, validated scene."""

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
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)


_SECTIONS: dict[str, set[str]] = {
    "mesh": {"file", "generator", "size", "resolution"},
    "material": {"model", "youngs_modulus", "poisson_ratio", "density"},
    "discretization": {"method", "degree", "mass", "quadrature_degree", "spring_damping"},
    "time": {"integrator", "dt", "end", "steps", "max_cutbacks"},
    "gravity": {"acceleration"},
    "dirichlet": {"group", "displacement", "components", "ramp", "rotation"},
    "traction": {"group", "value"},
    "initial": {"velocity", "angular_velocity", "center", "reflect"},
    "output": {"every", "xdmf", "probes"},
    "solver": {"preset", "options"},
}
_ARRAYS = {"dirichlet", "traction"}
_COMPONENTS = {"x": 0, "y": 1, "z": 2}


def _number(section: dict[str, Any], key: str, where: str, default: Any = None) -> float:
    if key not in section:
        if default is None:
            raise SceneError(f"{where}.{key} is missing")
        return float(default)
    value = section[key]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SceneError(f"{where}.{key} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise SceneError(f"{where}.{key} must be finite, got {value!r}")
    return float(value)


def _integer(section: dict[str, Any], key: str, where: str, default: int) -> int:
    value = section.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int):
        raise SceneError(f"{where}.{key} must be an integer, got {value!r}")
    return value


def _vector(value: Any, where: str, n: int = 3) -> tuple[float, ...]:
    if (
        not isinstance(value, list)
        or len(value) != n
        or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)
    ):
        raise SceneError(f"{where} must be a list of {n} numbers, got {value!r}")
    if not all(math.isfinite(v) for v in value):
        raise SceneError(f"{where} must be finite, got {value!r}")
    return tuple(float(v) for v in value)


def _choice(section: dict[str, Any], key: str, where: str, choices: tuple[str, ...],
            default: str | None = None) -> str:
    value = section.get(key, default)
    if value is None:
        raise SceneError(f"{where}.{key} is missing (one of {', '.join(choices)})")
    if value not in choices:
        raise SceneError(
            f"{where}.{key} = {value!r} is not known; choose one of {', '.join(choices)}"
        )
    return str(value)


def _check_keys(data: dict[str, Any]) -> None:
    for name, value in data.items():
        if name not in _SECTIONS:
            raise SceneError(
                f"unknown section [{name}]; known sections: {', '.join(sorted(_SECTIONS))}"
            )
        tables = value if name in _ARRAYS else [value]
        if name in _ARRAYS and not isinstance(value, list):
            raise SceneError(f"[{name}] must be an array of tables: write [[{name}]]")
        for i, table in enumerate(tables):
            if not isinstance(table, dict):
                raise SceneError(f"[{name}] must be a table")
            for key in table:
                if key not in _SECTIONS[name]:
                    where = f"{name}[{i}]" if name in _ARRAYS else name
                    known = ", ".join(sorted(_SECTIONS[name]))
                    raise SceneError(f"unknown key {where}.{key}; known keys: {known}")


def _mesh(data: dict[str, Any], base: Path) -> MeshSpec:
    sec = data.get("mesh")
    if sec is None:
        raise SceneError("[mesh] is missing: give mesh.file or mesh.generator")
    if ("file" in sec) == ("generator" in sec):
        raise SceneError("[mesh] needs exactly one of mesh.file and mesh.generator")
    if "file" in sec:
        path = Path(sec["file"])
        path = path if path.is_absolute() else base / path
        if not path.is_file():
            raise SceneError(f"mesh.file: no such file {str(path)!r}")
        return MeshSpec(file=path)
    generator = _choice(sec, "generator", "mesh", ("box",))
    size = _vector(sec.get("size", [1.0, 1.0, 1.0]), "mesh.size")
    if min(size) <= 0.0:
        raise SceneError(f"mesh.size must be positive, got {list(size)}")
    resolution = _number(sec, "resolution", "mesh", default=min(size) / 4)
    if resolution <= 0.0:
        raise SceneError(f"mesh.resolution must be > 0, got {resolution}")
    return MeshSpec(generator=generator, size=size, resolution=resolution)  # type: ignore[arg-type]


def _material(data: dict[str, Any]) -> MaterialSpec:
    sec = data.get("material")
    if sec is None:
        raise SceneError("[material] is missing")
    model = _choice(sec, "model", "material", tuple(MATERIALS))
    E = _number(sec, "youngs_modulus", "material")
    nu = _number(sec, "poisson_ratio", "material")
    rho = _number(sec, "density", "material")
    if E <= 0.0:
        raise SceneError(f"material.youngs_modulus must be > 0, got {E}")
    if not -1.0 < nu < 0.5:
        raise SceneError(f"material.poisson_ratio must be in (-1, 0.5), got {nu}")
    if rho <= 0.0:
        raise SceneError(f"material.density must be > 0, got {rho}")
    lame_parameters(E, nu)
    return MaterialSpec(model, E, nu, rho)


def _discretization(data: dict[str, Any], integrator: str) -> Discretization:
    sec = data.get("discretization", {})
    method = _choice(sec, "method", "discretization", ("fem", "mass-spring"), "fem")
    degree = _integer(sec, "degree", "discretization", 1)
    if method == "mass-spring" and degree != 1:
        raise SceneError("discretization.degree must be 1 for the mass-spring model (its nodes"
                         f" are the mesh vertices), got {degree}")
    if degree not in (1, 2):
        raise SceneError(f"discretization.degree must be 1 or 2, got {degree}")
    explicit = integrator in EXPLICIT_INTEGRATORS
    default_mass = "lumped" if explicit or method == "mass-spring" else "consistent"
    mass = _choice(sec, "mass", "discretization", ("consistent", "lumped"), default_mass)
    if explicit and mass != "lumped":
        raise SceneError(
            f'time.integrator = "{integrator}" needs discretization.mass = "lumped", got {mass!r}'
        )
    if method == "mass-spring" and mass != "lumped":
        raise SceneError(f'discretization.method = "mass-spring" has a lumped mass, got {mass!r}')
    q = sec.get("quadrature_degree")
    if q is not None and (isinstance(q, bool) or not isinstance(q, int) or q < 0):
        raise SceneError(f"discretization.quadrature_degree must be an integer >= 0, got {q!r}")
    damping = _number(sec, "spring_damping", "discretization", default=0.0)
    if damping < 0.0 or (damping > 0.0 and method != "mass-spring"):
        raise SceneError("discretization.spring_damping must be >= 0 and is for the "
                         f'"mass-spring" method only, got {damping}')
    return Discretization(method, degree, mass, q, damping)


def _time(data: dict[str, Any]) -> TimeSpec:
    sec = data.get("time")
    if sec is None:
        raise SceneError("[time] is missing")
    integrator = _choice(sec, "integrator", "time", tuple(INTEGRATORS), "implicit-euler")
    dt = _number(sec, "dt", "time")
    if dt <= 0.0:
        raise SceneError(f"time.dt must be > 0, got {dt}")
    if ("end" in sec) == ("steps" in sec):
        raise SceneError("[time] needs exactly one of time.end and time.steps")
    if "steps" in sec:
        steps = _integer(sec, "steps", "time", 0)
        if steps < 1:
            raise SceneError(f"time.steps must be >= 1, got {steps}")
    else:
        end = _number(sec, "end", "time")
        if end <= 0.0:
            raise SceneError(f"time.end must be > 0, got {end}")
        ratio = end / dt
        steps = round(ratio)
        if steps < 1 or abs(ratio - steps) > 1e-6 * max(1.0, ratio):
            raise SceneError(
                f"time.end = {end} is not a whole number of steps of time.dt = {dt}"
            )
    max_cutbacks = _integer(sec, "max_cutbacks", "time", 8)
    if not 0 <= max_cutbacks <= 40:
        raise SceneError(f"time.max_cutbacks must be in [0, 40], got {max_cutbacks}")
    return TimeSpec(integrator, dt, steps, max_cutbacks)


def _group(sec: dict[str, Any], where: str) -> str:
    group = sec.get("group")
    if not isinstance(group, str) or not group:
        raise SceneError(f"{where}.group must be a group name, got {group!r}")
    return group


def _dirichlet(data: dict[str, Any]) -> tuple[Dirichlet, ...]:
    out = []
    for i, sec in enumerate(data.get("dirichlet", [])):
        where = f"dirichlet[{i}]"
        group = _group(sec, where)
        names = sec.get("components", ["x", "y", "z"])
        if (
            not isinstance(names, list)
            or not names
            or any(c not in _COMPONENTS for c in names)
            or len(set(names)) != len(names)
        ):
            raise SceneError(
                f'{where}.components must be a subset of ["x", "y", "z"], got {names!r}'
            )
        comps = tuple(_COMPONENTS[c] for c in names)
        disp = sec.get("displacement", [0.0] * 3)
        if isinstance(disp, list) and len(disp) == len(comps) and len(comps) < 3:
            values = _vector(disp, f"{where}.displacement", len(comps))
            full = [0.0, 0.0, 0.0]
            for c, v in zip(comps, values, strict=True):
                full[c] = v
            disp_t = tuple(full)
        else:
            disp_t = _vector(disp, f"{where}.displacement")
        ramp = _number(sec, "ramp", where, default=0.0)
        if ramp < 0.0:
            raise SceneError(f"{where}.ramp must be >= 0 (seconds), got {ramp}")
        rotation = None
        if "rotation" in sec:
            rot = sec["rotation"]
            if not isinstance(rot, dict) or set(rot) - {"axis", "center", "rate"}:
                raise SceneError(f"{where}.rotation must be {{ axis, center, rate }}")
            if "displacement" in sec or "components" in sec:
                raise SceneError(f"{where}: give either rotation or displacement/components")
            axis = _vector(rot.get("axis"), f"{where}.rotation.axis")
            if math.hypot(*axis) == 0.0:
                raise SceneError(f"{where}.rotation.axis must not be zero")
            rotation = Rotation(
                axis,  # type: ignore[arg-type]
                _vector(rot.get("center"), f"{where}.rotation.center"),  # type: ignore[arg-type]
                _number(rot, "rate", f"{where}.rotation"),
            )
        out.append(Dirichlet(group, disp_t, comps, ramp, rotation))
    return tuple(out)


def _traction(data: dict[str, Any]) -> tuple[Traction, ...]:
    out = []
    for i, sec in enumerate(data.get("traction", [])):
        where = f"traction[{i}]"
        group = _group(sec, where)
        if "value" not in sec:
            raise SceneError(f"{where}.value is missing")
        out.append(Traction(group, _vector(sec["value"], f"{where}.value")))  # type: ignore[arg-type]
    return tuple(out)


def _output(data: dict[str, Any]) -> OutputSpec:
    sec = data.get("output", {})
    every = _integer(sec, "every", "output", 1)
    if every < 1:
        raise SceneError(f"output.every must be >= 1, got {every}")
    xdmf = sec.get("xdmf", True)
    if not isinstance(xdmf, bool):
        raise SceneError(f"output.xdmf must be true or false, got {xdmf!r}")
    probes_raw = sec.get("probes", {})
    if not isinstance(probes_raw, dict):
        raise SceneError("output.probes must be a table of name = [x, y, z]")
    probes = {}
    for name, point in probes_raw.items():
        if not name.replace("_", "").isalnum():
            raise SceneError(f"output.probes: name {name!r} must be letters, digits or _")
        probes[name] = _vector(point, f"output.probes.{name}")
    return OutputSpec(every, xdmf, probes)  # type: ignore[arg-type]


def _solver(data: dict[str, Any]) -> SolverSpec:
    sec = data.get("solver", {})
    if sec and (data.get("discretization") or {}).get("method") == "mass-spring":
        raise SceneError("[solver] does not apply to discretization.method = \"mass-spring\" "
                         "(it has its own Newton solver): remove the section")
    preset = _choice(sec, "preset", "solver", PRESET_NAMES, "auto")
    options = sec.get("options", {})
    if not isinstance(options, dict):
        raise SceneError("solver.options must be a table of PETSc option = value")
    return SolverSpec(preset, {str(k).lstrip("-"): str(v) for k, v in options.items()})


def _reflection(data: dict[str, Any]) -> Reflection | None:
    initial = data.get("initial") or {}
    if "reflect" not in initial:
        return None
    ref = initial["reflect"]
    if not isinstance(ref, dict) or set(ref) != {"point", "normal"}:
        raise SceneError("initial.reflect must be { point = [x, y, z], normal = [nx, ny, nz] }")
    normal = _vector(ref["normal"], "initial.reflect.normal")
    if math.hypot(*normal) == 0.0:
        raise SceneError("initial.reflect.normal must not be zero")
    return Reflection(_vector(ref["point"], "initial.reflect.point"), normal)  # type: ignore[arg-type]


def _gravity(data: dict[str, Any]) -> tuple[float, float, float] | None:
    gravity = data.get("gravity")
    if gravity is None:
        return None
    return _vector(gravity.get("acceleration"), "gravity.acceleration")  # type: ignore[return-value]


def _initial_velocity(data: dict[str, Any]) -> tuple[float, float, float] | None:
    initial = data.get("initial") or {}
    if "velocity" not in initial:
        return None
    return _vector(initial["velocity"], "initial.velocity")  # type: ignore[return-value]


def _initial_spin(data: dict[str, Any]) -> Any:
    initial = data.get("initial") or {}
    if "angular_velocity" not in initial:
        return None
    return (_vector(initial["angular_velocity"], "initial.angular_velocity"),
            _vector(initial.get("center", [0.0, 0.0, 0.0]), "initial.center"))


def _parts(data: dict[str, Any], base: Path) -> dict[str, Any]:
    """The validators of the scene's fields, in the order they are checked."""
    # the mass check needs the integrator's name only; a bad name is the time part's problem
    integrator = str((data.get("time") or {}).get("integrator", "implicit-euler"))
    return {
        "mesh": lambda: _mesh(data, base),
        "material": lambda: _material(data),
        "time": lambda: _time(data),
        "discretization": lambda: _discretization(data, integrator),
        "gravity": lambda: _gravity(data),
        "dirichlet": lambda: _dirichlet(data),
        "traction": lambda: _traction(data),
        "initial_velocity": lambda: _initial_velocity(data),
        "initial_reflection": lambda: _reflection(data),
        "initial_spin": lambda: _initial_spin(data),
        "output": lambda: _output(data),
        "solver": lambda: _solver(data),
    }


def parse_scene(data: dict[str, Any], base: Path, path: Path | None = None) -> Scene:
    """Validate a scene given as a TOML-like dictionary.

    Args:
        data: the parsed TOML document.
        base: the folder that relative paths (``mesh.file``) are taken from.
        path: the scene file, if any, for messages and the summary.

    Raises:
        SceneError: naming the first offending key or value (:func:`scene_problems` lists
            them all).
    """
    _check_keys(data)
    fields = {name: build() for name, build in _parts(data, base).items()}
    return Scene(path=path, raw=data, **fields)


def scene_problems(data: dict[str, Any], base: Path) -> tuple[list[str], dict[str, Any]]:
    """Return every problem of a scene dictionary, and the parts that are valid.

    Unlike :func:`parse_scene`, which stops at the first problem, this checks the unknown
    sections and keys of every section and then every part (``mesh``, ``material``, ...,
    the fields of :class:`Scene`) on its own: one message per offending key or section.
    """
    problems: list[str] = []
    usable: dict[str, Any] = {}
    for name, value in data.items():
        try:
            _check_keys({name: value})
            usable[name] = value
        except SceneError as err:
            problems.append(str(err))
            if name in _SECTIONS:  # keep the known keys of the section: check them too
                keys = _SECTIONS[name]
                tables = value if isinstance(value, list) else [value]
                kept = [{k: v for k, v in t.items() if k in keys} for t in tables
                        if isinstance(t, dict)]
                if name in _ARRAYS and isinstance(value, list):
                    usable[name] = kept
                elif name not in _ARRAYS and kept:
                    usable[name] = kept[0]
    valid: dict[str, Any] = {}
    for name, build in _parts(usable, base).items():
        try:
            valid[name] = build()
        except SceneError as err:
            if str(err) not in problems:
                problems.append(str(err))
    return problems, valid


def load_scene(path: str | Path) -> Scene:
    """Read and validate the scene file at ``path``.

    Raises:
        SceneError: for a missing or unreadable file, TOML syntax errors and invalid values.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise SceneError(f"cannot read scene file {str(path)!r}: {err.strerror}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{path}: invalid TOML: {err}") from None
    return parse_scene(data, path.parent, path)


def with_overrides(scene: Scene, steps: int | None = None, preset: str | None = None) -> Scene:
    """Return ``scene`` with ``--steps`` or ``--preset`` applied (``None`` keeps the scene's)."""
    if steps is not None:
        if steps < 1:
            raise SceneError(f"--steps must be >= 1, got {steps}")
        scene = replace(scene, time=replace(scene.time, steps=steps))
    if preset is not None:
        if scene.discretization.method == "mass-spring":
            raise SceneError("--preset does not apply to the mass-spring model (it has its own "
                             "Newton solver)")
        if preset not in PRESET_NAMES:
            raise SceneError(f"--preset {preset!r} is not known; choose one of "
                             f"{', '.join(PRESET_NAMES)}")
        scene = replace(scene, solver=replace(scene.solver, preset=preset))
    return scene
