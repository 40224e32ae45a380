"""The typed, validated scene: frozen records the builders read (made by :mod:`solver.scene`)."""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from solver.materials import make_material, small_strain_moduli
from solver.obstacles import Obstacle

__all__ = ["ContactSpec", "DampingSpec", "Dirichlet", "Discretization", "MaterialSpec",
           "MeshSpec", "OutputSpec", "Reflection", "Rotation", "Scene", "SolverSpec",
           "TimeSpec", "Traction"]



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
    """The material model name, its parameters (:mod:`solver.materials`) and the density."""

    model: str
    density: float
    parameters: dict[str, float] = field(default_factory=dict)

    def make(self) -> Any:
        """The :class:`solver.materials.Material` of the spec."""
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


