"""The typed, validated scene: frozen records the builders read (made by :mod:`solver.scene`).

The flat sections' records are their section classes (:mod:`solver.scene.sections`).

A :class:`Scene` is its canonical values (the TOML-like dict ``summary.json`` echoes) and the
typed parts computed from them, once, when it is made: the parts cannot be replaced on their
own (``dataclasses.replace(scene, time=...)`` is refused), so the echo is never stale. Every
default comes from the schema (:data:`solver.scene.SCHEMA`), which fills it into the values or,
for a section the file does not have, gives its default table (``defaults``).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from solver.contact.obstacles import Obstacle, make_obstacle
from solver.physics.materials import make_material, small_strain_moduli
from solver.physics.motion import Placement, placement_of
from solver.scene.parts import body_name, is_part
from solver.scene.sections import (
    ContactSpec,
    DampingSpec,
    Discretization,
    OutputSpec,
    SolverSpec,
    TimeSpec,
    Traction,
)

__all__ = [
    "BodySpec",
    "Dirichlet",
    "InitialSpec",
    "MaterialSpec",
    "MeshSpec",
    "PartSpec",
    "Reflection",
    "Rotation",
    "Scene",
    "body_material",
    "body_spec",
    "contact_spec",
    "dirichlet_spec",
    "mesh_spec",
    "output_spec",
    "scene_mesh_spec",
    "traction_spec",
    "typed_parts",
]


@dataclass(frozen=True)
class PartSpec:
    """A body's own mesh (:class:`MeshSpec` without parts) and where it is placed.

    Attributes:
        name: its volume group and the prefix of its facet groups (``name.face``).
        mesh: its source.
        placement: from the source's coordinates to the scene's.
    """

    name: str
    mesh: MeshSpec
    placement: Placement


@dataclass(frozen=True)
class MeshSpec:
    """Where the mesh comes from: a file, the ``box`` generator, or bodies placed from parts."""

    file: Path | None = None
    generator: str | None = None
    size: tuple[float, float, float] | None = None
    resolution: float | None = None
    """The element size of the generator or of a ``.geo`` file (``None``: the file's own)."""
    parts: tuple[PartSpec, ...] = ()
    """The bodies' own meshes, placed and merged into one (``[[body]]`` with ``file``)."""


@dataclass(frozen=True)
class MaterialSpec:
    """The material model name, its parameters (:mod:`solver.physics.materials`) and the density."""

    model: str
    density: float
    parameters: dict[str, float] = field(default_factory=dict)

    def make(self) -> Any:
        """The :class:`solver.physics.materials.Material` of the spec."""
        return make_material(self.model, **self.parameters)

    @property
    def youngs_modulus(self) -> float:
        """``E``, given or of the small-strain limit (the contact and spring rules use it)."""
        if "youngs_modulus" in self.parameters:
            return self.parameters["youngs_modulus"]
        return small_strain_moduli(self.make())[0]

    @property
    def poisson_ratio(self) -> float:
        """``nu``, given or of the small-strain limit."""
        if "poisson_ratio" in self.parameters:
            return self.parameters["poisson_ratio"]
        return small_strain_moduli(self.make())[1]


@dataclass(frozen=True)
class BodySpec:
    """A ``[[body]]``: a volume group, its material and its initial motion.

    ``velocity`` and ``spin`` (``(omega, center)``) are ``None`` where the body takes
    ``[initial]``'s.
    """

    group: str
    material: MaterialSpec
    velocity: tuple[float, float, float] | None
    spin: tuple[tuple[float, float, float], tuple[float, float, float]] | None


def body_material(body: dict[str, Any], material: dict[str, Any]) -> dict[str, Any]:
    """The ``[material]`` table of a body: its own keys over ``[material]``'s.

    A body that changes the model takes only the new model's parameters from
    ``[material]``.
    """
    from solver.physics.materials import MATERIALS

    model = body.get("model", material["model"])
    table = {"model": model, "density": body.get("density", material["density"])}
    for p in MATERIALS[model].PARAMETERS:
        if p.name in body or p.name in material:
            table[p.name] = body.get(p.name, material.get(p.name))
    return table


def body_spec(body: dict[str, Any], material: dict[str, Any], group: str) -> BodySpec:
    """The typed ``[[body]]`` of its table, over ``[material]``; ``group`` its volume group."""
    spin = None
    if "angular_velocity" in body:
        spin = (_vec(body["angular_velocity"]), _vec(body.get("center", (0.0, 0.0, 0.0))))
    velocity = _vec(body["velocity"]) if "velocity" in body else None
    return BodySpec(group, _material_spec(body_material(body, material)), velocity, spin)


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
    components: tuple[int, ...]
    ramp: float
    rotation: Rotation | None = None


@dataclass(frozen=True)
class Reflection:
    """An initial state mirrored through the plane through ``point`` with ``normal``."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]


@dataclass(frozen=True)
class InitialSpec:
    """``[initial]``: the initial velocity, spin and reflection (``None``: none).

    The spin ``(omega, center)`` adds ``omega x (X - center)`` to the velocity.
    """

    velocity: tuple[float, float, float] | None = None
    spin: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    reflection: Reflection | None = None


Defaults = Callable[[str], dict[str, Any]]
"""The default table of a section the file does not have (from the schema)."""


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene (make changed copies with :func:`solver.scene.with_changes`).

    Attributes:
        path: the scene file, if any.
        values: the canonical TOML-like form, defaults filled in (read it through
            :meth:`to_dict`).
        defaults: the schema's default table of a section (for absent sections).

    The other attributes are the typed parts, computed from ``values``.
    """

    path: Path | None
    values: dict[str, Any] = field(repr=False)
    defaults: Defaults = field(repr=False, compare=False)
    mesh: MeshSpec = field(init=False, compare=False)
    material: MaterialSpec = field(init=False, compare=False)
    discretization: Discretization = field(init=False, compare=False)
    time: TimeSpec = field(init=False, compare=False)
    gravity: tuple[float, float, float] | None = field(init=False, compare=False)
    dirichlet: tuple[Dirichlet, ...] = field(init=False, compare=False)
    bodies: tuple[BodySpec, ...] = field(init=False, compare=False)
    traction: tuple[Traction, ...] = field(init=False, compare=False)
    initial: InitialSpec = field(init=False, compare=False)
    output: OutputSpec = field(init=False, compare=False)
    solver: SolverSpec = field(init=False, compare=False)
    obstacles: tuple[Obstacle, ...] = field(init=False, compare=False)
    contact: ContactSpec = field(init=False, compare=False)
    damping: DampingSpec | None = field(init=False, compare=False)

    def __post_init__(self) -> None:
        for name, part in typed_parts(self.values, self.defaults).items():
            object.__setattr__(self, name, part)

    def to_dict(self) -> dict[str, Any]:
        """Return the scene as a TOML-like dict that :func:`parse_scene` turns back into it."""
        return copy.deepcopy(self.values)


COMPONENTS = ("x", "y", "z")


def _vec(v: Sequence[float]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def mesh_spec(m: dict[str, Any]) -> MeshSpec:
    """The ``[mesh]`` spec of canonical values (or of a part's ``[[body]]``)."""
    if "file" in m:
        return MeshSpec(file=Path(m["file"]), resolution=m.get("resolution"))
    size = m.get("size", [1.0, 1.0, 1.0])
    return MeshSpec(generator=m["generator"], size=_vec(size),
                    resolution=m.get("resolution", min(size) / 4))


def scene_mesh_spec(values: dict[str, Any]) -> MeshSpec:
    """``[mesh]``'s spec, or that of the parts the bodies bring (then there is no ``[mesh]``)."""
    if "mesh" in values:
        return mesh_spec(values["mesh"])
    return MeshSpec(parts=tuple(PartSpec(body_name(b, i), mesh_spec(b), placement_of(b))
                                for i, b in enumerate(values.get("body", [])) if is_part(b)))


def dirichlet_spec(d: dict[str, Any]) -> Dirichlet:
    """One ``[[dirichlet]]`` spec of canonical values."""
    if "rotation" in d:
        r = d["rotation"]
        return Dirichlet(d["group"], (0.0, 0.0, 0.0), (0, 1, 2), d["ramp"],
                         Rotation(_vec(r["axis"]), _vec(r["center"]), r["rate"]))
    comps = tuple(COMPONENTS.index(c) for c in d["components"])
    return Dirichlet(d["group"], tuple(d["displacement"]), comps, d["ramp"])


def traction_spec(t: dict[str, Any]) -> Traction:
    """One ``[[traction]]`` spec."""
    return Traction(t["group"], _vec(t["value"]))


def contact_spec(c: dict[str, Any]) -> ContactSpec:
    """The ``[contact]`` spec of its full table."""
    return ContactSpec(c.get("distance"), c["stiffness"], c["friction_velocity"],
                       tuple(c.get("groups", ())), c["friction_iterations"],
                       c["friction_tolerance"], c["self"], c["self_friction"])


def output_spec(o: dict[str, Any]) -> OutputSpec:
    """The ``[output]`` spec of its full table."""
    return OutputSpec(every=o["every"], xdmf=o["xdmf"], fields=tuple(o["fields"]),
                      probes={k: _vec(v) for k, v in o["probes"].items()})


def _initial(i: dict[str, Any]) -> InitialSpec:
    reflect = i.get("reflect")
    return InitialSpec(
        _vec(i["velocity"]) if "velocity" in i else None,
        (_vec(i["angular_velocity"]), _vec(i["center"])) if "angular_velocity" in i else None,
        Reflection(_vec(reflect["point"]), _vec(reflect["normal"])) if reflect else None)


def _material_spec(m: dict[str, Any]) -> MaterialSpec:
    from solver.physics.materials import MATERIALS

    own = [p.name for p in MATERIALS[m["model"]].PARAMETERS]
    return MaterialSpec(m["model"], m["density"], {k: m[k] for k in own})


def _spec(cls: type[Any], table: dict[str, Any]) -> Any:
    """The spec ``cls`` whose fields are the keys of ``table`` (absent ones: ``None``)."""
    return cls(**{f.name: table.get(f.name) for f in fields(cls)})


def typed_parts(values: dict[str, Any], defaults: Defaults) -> dict[str, Any]:
    """The typed parts of canonical, valid ``values`` by :class:`Scene` attribute."""
    def table(name: str) -> dict[str, Any]:
        return values[name] if name in values else defaults(name)

    return {
        "mesh": scene_mesh_spec(values),
        "material": _material_spec(values["material"]),
        "discretization": _spec(Discretization, values["discretization"]),
        "time": _spec(TimeSpec, values["time"]),
        "gravity": _vec(values["gravity"]["acceleration"]) if "gravity" in values else None,
        "dirichlet": tuple(dirichlet_spec(d) for d in values.get("dirichlet", [])),
        "bodies": tuple(body_spec(b, values["material"], body_name(b, i))
                        for i, b in enumerate(values.get("body", []))),
        "traction": tuple(traction_spec(t) for t in values.get("traction", [])),
        "initial": _initial(values.get("initial", {})),
        "output": output_spec(values["output"]),
        "solver": _spec(SolverSpec, table("solver")),
        "obstacles": tuple(make_obstacle(ob) for ob in values.get("obstacle", [])),
        "contact": contact_spec(table("contact")),
        "damping": _spec(DampingSpec, values["damping"]) if "damping" in values else None,
    }
