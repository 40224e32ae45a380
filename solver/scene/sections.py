"""The flat sections of a scene as section classes: each field is its key too.

A field's metadata is its scene key (``field(metadata=key(...))``: kind, default, check, units,
help), so :data:`solver.scene.SCHEMA` takes these sections' keys from the classes
(:func:`solver.scene.schema.keys_of`), and the typed record a builder reads is the same
declaration. The canonical values fill every field (defaults included) before a record is
made (:mod:`solver.scene.records`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from solver.nonlinear.presets import PRESET_NAMES
from solver.physics.integrators import INTEGRATORS
from solver.scene.schema import (
    AT_LEAST_ONE,
    MAX_QUADRATURE_DEGREE,
    MAX_STEPS,
    NON_NEGATIVE,
    POSITIVE,
    REQUIRED,
    key,
)

__all__ = ["FRICTION_ITERATIONS", "FRICTION_TOLERANCE", "OUTPUT_FIELDS", "ContactSpec",
           "DampingSpec", "Discretization", "OutputSpec", "SolverSpec", "TimeSpec", "Traction"]


FRICTION_ITERATIONS = 1
"""Refreshes of the lagged friction per step (measured: see the docs' Contact page)."""


FRICTION_TOLERANCE = 1e-2
"""Relative change of the normal forces under which no further refresh is made."""


@dataclass(frozen=True)
class Discretization:
    """``[discretization]``: the model, the FEM space and the mass matrix."""

    method: str = field(metadata=key(
        "choice", "fem", choices=lambda: ("fem", "mass-spring"),
        help='`"fem"` or `"mass-spring"` (the reference model: degree 1, lumped mass)'))
    degree: int = field(metadata=key(
        "integer", 1, (lambda v: v in (1, 2), "must be 1 or 2"),
        help="Lagrange degree"))
    mass: str = field(metadata=key(
        "choice", lambda s: None, choices=lambda: ("consistent", "lumped"),
        help='`"consistent"` or `"lumped"` (HRZ diagonal); default `"lumped"` for explicit '
             'integrators and the mass-spring model, else `"consistent"`'))
    quadrature_degree: int | None = field(metadata=key(
        "integer",
        check=(lambda v: 0 <= v <= MAX_QUADRATURE_DEGREE,
               f"must be in [0, {MAX_QUADRATURE_DEGREE}]"),
        help="of the elastic forms (default P1: 1; P2: `linear` 2, others 4)"))
    spring_damping: float = field(metadata=key(
        "number", 0.0, NON_NEGATIVE, units="N s/m",
        help="dashpots along the springs (mass-spring only)"))
    """Dashpot coefficient along the springs of the mass-spring model (N s/m)."""


@dataclass(frozen=True)
class TimeSpec:
    """The integrator, its step ``dt``, the number of steps and the step-size control."""

    integrator: str = field(metadata=key(
        "choice", "implicit-euler", choices=lambda: tuple(INTEGRATORS),
        help='`"implicit-euler"`, `"bdf2"` (second order), `"quasi-static"` (no inertia, loads '
             'ramped by `t/end`), `"explicit-euler"`, `"symplectic-euler"` (lumped mass, no '
             "solve)"))
    dt: float = field(metadata=key(
        "number", REQUIRED, POSITIVE, units="s",
        help="the (largest) step"))
    steps: int = field(metadata=key(
        "integer", check=(lambda v: 1 <= v <= MAX_STEPS, f"must be in [1, {MAX_STEPS}]"),
        help="the number of steps (or give `end`)"))
    max_cutbacks: int = field(metadata=key(
        "integer", 8, (lambda v: 0 <= v <= 40, "must be in [0, 40]"),
        help="halvings of a failed step before the run stops"))
    tolerance: float | None = field(metadata=key(
        "number", check=(lambda v: 0 < v < 1, "must be in (0, 1)"),
        help="steps chosen by a local error estimate relative to the displacement, at most `dt` "
             "(`implicit-euler`, `bdf2`; off by default)"))
    """The relative local error per step that chooses the steps (``None``: ``dt`` throughout)."""

    @property
    def end(self) -> float:
        """The final time ``steps * dt``."""
        return self.steps * self.dt


@dataclass(frozen=True)
class Traction:
    """A constant surface traction (force per reference area) on a named facet group."""

    group: str = field(metadata=key("text", REQUIRED, help="a facet group"))
    value: tuple[float, float, float] = field(metadata=key(
        "vector", REQUIRED, units="Pa",
        help="force per reference area"))


OUTPUT_FIELDS: dict[str, tuple[str, str, int]] = {
    "displacement": ("Vector", "Node", 3),
    "velocity": ("Vector", "Node", 3),
    "cauchy_stress": ("Tensor", "Cell", 9),
    "von_mises": ("Scalar", "Cell", 1),
    "J": ("Scalar", "Cell", 1),
}
"""The fields ``[output] fields`` chooses from: XDMF ``(AttributeType, Center, components)``.
Nodal fields are P1 vertex values, cell fields the averages over each cell."""


@dataclass(frozen=True)
class OutputSpec:
    """What to write: the XDMF ``fields`` every ``every`` steps and the probe points."""

    every: int = field(metadata=key(
        "integer", 1, AT_LEAST_ONE,
        help="XDMF every N steps (and the last)"))
    xdmf: bool = field(metadata=key("bool", True, help="write `displacement.xdmf`"))
    fields: tuple[str, ...] = field(metadata=key(
        "subset", ["displacement", "velocity"], choices=lambda: tuple(OUTPUT_FIELDS),
        units="m, m/s, Pa, Pa, 1",
        help="the XDMF fields: P1 vertex values of `displacement`, `velocity`; cell averages of "
             "the Cauchy stress `cauchy_stress` (3x3), `von_mises`, `J = det F` (FEM only)"))
    probes: dict[str, tuple[float, float, float]] = field(metadata=key(
        "points", {}, units="m",
        help="`{ name = [x, y, z] }`: columns of `steps.csv`; a point outside the mesh by at most "
             "1% of its bounding-box diagonal moves onto it, with a warning"))


@dataclass(frozen=True)
class SolverSpec:
    """A named PETSc option set plus raw options (raw options win)."""

    preset: str = field(metadata=key(
        "choice", "auto", choices=lambda: PRESET_NAMES,
        help="a named PETSc option set"))
    options: dict[str, str] = field(metadata=key(
        "options", {},
        help="PETSc options without prefix, over the preset"))


@dataclass(frozen=True)
class ContactSpec:
    """``[contact]``: ``d_hat``, the barrier stiffness, ``eps_v``, the facet groups, self-contact.

    ``distance = None``: the default fraction of the bounding box; ``stiffness = 0``: the
    automatic rule; ``groups = ()``: the whole boundary.
    """

    distance: float | None = field(metadata=key(
        "number", check=POSITIVE, units="m",
        help="`d_hat`: the barrier acts below this gap (default 1e-3 of the mesh's bounding-box "
             "diagonal; at most 0.1 of it)"))
    stiffness: float = field(metadata=key(
        "number", 0.0, NON_NEGATIVE, units="Pa/m",
        help="barrier stiffness `kappa` (0: `E / d_hat`)"))
    friction_velocity: float = field(metadata=key(
        "number", 1e-3, (lambda v: 1e-12 <= v <= 1e6, "must be in [1e-12, 1e6]"), units="m/s",
        help="`eps_v`: slip speed below which friction is smoothed"))
    groups: tuple[str, ...] = field(metadata=key(
        "names",
        help="facet groups that may touch (default the whole boundary)"))
    friction_iterations: int = field(metadata=key(
        "integer", FRICTION_ITERATIONS, (lambda v: 0 <= v <= 20, "must be in [0, 20]"),
        help="times per step the friction's normal forces and tangents are refreshed at the "
             "solution and the step solved again (0: lagged at the step's start only)"))
    friction_tolerance: float = field(metadata=key(
        "number", FRICTION_TOLERANCE, NON_NEGATIVE,
        help="no refresh once the normal forces change by less than this (relative)"))
    self: bool = field(metadata=key(
        "bool", False,
        help="the mesh's boundary touches itself: its bodies each other and themselves (IPC "
             "Toolkit; on P2 its linear proxy; the mass-spring network's boundary too)"))
    self_friction: float = field(metadata=key(
        "number", 0.0, NON_NEGATIVE,
        help="Coulomb coefficient between the mesh's own surfaces (with `self`)"))


@dataclass(frozen=True)
class DampingSpec:
    """``[damping]``: Rayleigh ``alpha`` (1/s, mass) and ``beta`` (s, stiffness)."""

    mass: float = field(metadata=key(
        "number", 0.0, NON_NEGATIVE, units="1/s",
        help="Rayleigh `alpha`"))
    stiffness: float = field(metadata=key(
        "number", 0.0, NON_NEGATIVE, units="s",
        help="Rayleigh `beta` (times the small-strain stiffness `K_0`)"))
