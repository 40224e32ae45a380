"""Hyperelastic materials: each one is only a strain-energy density ``psi(F)`` in UFL.

Stress, residual and Jacobian are derived from ``psi`` by UFL (see :mod:`solver.problem`).
Each material declares its own parameters (:attr:`Material.PARAMETERS`: name, units, check,
meaning): the scene's ``[material]`` keys, the documentation's material table and the problem's
``dolfinx.fem.Constant`` values all follow from them. The isotropic models take Young's
modulus ``E`` and Poisson's ratio ``nu``:

    mu = E / (2 (1 + nu)),    lambda = E nu / ((1 + nu) (1 - 2 nu)),

with ``E > 0`` and ``-1 < nu < 0.5`` enforced; Mooney-Rivlin takes ``c10``, ``c01`` and a bulk
modulus. Every material gives its small-strain Lame parameters (:meth:`small_strain`), which
Rayleigh damping, the contact stiffness rule and the spring network use.

UFL is imported where ``psi`` is built, not with this module: the scene schema reads the
parameters without loading UFL.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, ClassVar, Protocol, TypeAlias

if TYPE_CHECKING:
    from ufl.core.expr import Expr

    Scalar: TypeAlias = "float | Expr"
    """A parameter's value: a number, or a UFL expression (a ``dolfinx.fem.Constant``)."""

__all__ = ["MATERIALS", "Linear", "Material", "MooneyRivlin", "NeoHookean", "Parameter",
           "StVenantKirchhoff", "StableNeoHookean", "default_quadrature_degree",
           "lame_parameters", "make_material", "material_table", "with_parameters"]


@dataclass(frozen=True)
class Parameter:
    """A material parameter: its ``[material]`` key, units, check and meaning."""

    name: str
    units: str
    check: tuple[Callable[[float], bool], str]
    help: str


_POSITIVE = (lambda v: v > 0, "must be > 0")
_NON_NEGATIVE = (lambda v: v >= 0, "must be >= 0")


class Material(Protocol):
    """A hyperelastic material: a strain-energy density of the deformation gradient."""

    name: ClassVar[str]
    psi_degree: ClassVar[int | None]
    """Polynomial degree of ``psi`` in the entries of ``F`` (``None``: not a polynomial)."""
    requires_positive_j: ClassVar[bool]
    """True when ``psi`` is undefined for ``J = det F <= 0``."""
    PARAMETERS: ClassVar[tuple[Parameter, ...]]
    """The parameters, in the order of the constructor."""

    def psi(self, F: Expr) -> Expr:
        """Return the strain-energy density per unit reference volume at ``F``."""
        ...

    def small_strain(self) -> tuple[Scalar, Scalar]:
        """The Lame parameters ``(mu, lambda)`` of the small-strain limit."""
        ...


def lame_parameters(youngs_modulus: Scalar, poisson_ratio: Scalar) -> tuple[Scalar, Scalar]:
    """Return ``(mu, lambda)`` from ``(E, nu)``.

    ``mu = E / (2 (1 + nu))`` and ``lambda = E nu / ((1 + nu)(1 - 2 nu))``. Numbers are
    checked; UFL expressions (e.g. ``dolfinx.fem.Constant``) give UFL expressions.

    Raises:
        ValueError: if ``E`` is not a finite positive number or ``nu`` is not in ``(-1, 0.5)``.
    """
    E, nu = youngs_modulus, poisson_ratio
    if _is_number(E) and _is_number(nu):
        E, nu = float(E), float(nu)
        if not math.isfinite(E) or E <= 0.0:
            raise ValueError(f"youngs_modulus must be a finite number > 0, got {youngs_modulus!r}")
        if not math.isfinite(nu) or not -1.0 < nu < 0.5:
            raise ValueError(f"poisson_ratio must be in (-1, 0.5), got {poisson_ratio!r}")
    return E / (2.0 * (1.0 + nu)), E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))


def _is_number(value: object) -> bool:
    return isinstance(value, numbers.Real)


@dataclass(frozen=True)
class _Isotropic:
    """An isotropic material of Young's modulus ``E`` and Poisson's ratio ``nu``.

    ``(E, nu)`` are numbers, or UFL expressions such as ``dolfinx.fem.Constant`` (then one
    compiled kernel serves every value, see :func:`with_parameters`).
    """

    youngs_modulus: Scalar
    poisson_ratio: Scalar
    mu: Scalar = field(init=False, compare=False)
    lmbda: Scalar = field(init=False, compare=False)

    PARAMETERS: ClassVar[tuple[Parameter, ...]] = (
        Parameter("youngs_modulus", "Pa", _POSITIVE, "`E`"),
        Parameter("poisson_ratio", "", (lambda v: -1.0 < v < 0.5, "must be in (-1, 0.5)"),
                  "`nu`"),
    )

    def __post_init__(self) -> None:
        mu, lmbda = lame_parameters(self.youngs_modulus, self.poisson_ratio)
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "lmbda", lmbda)

    def small_strain(self) -> tuple[Scalar, Scalar]:
        """``(mu, lambda)`` from ``(E, nu)``."""
        return self.mu, self.lmbda


def parameters(material: Material) -> dict[str, Scalar]:
    """The material's parameter values by name (:attr:`Material.PARAMETERS`)."""
    return {p.name: getattr(material, p.name) for p in material.PARAMETERS}


def with_parameters(material: Material, **values: Scalar) -> Material:
    """Return the same model with other parameters, e.g. ``dolfinx.fem.Constant`` values."""
    return replace(material, **values)  # type: ignore[type-var]


def linear_psi(mu: Scalar, lmbda: Scalar, F: Expr) -> Expr:
    """``mu eps:eps + lambda/2 tr(eps)^2`` with ``eps = sym(F - I)`` (UFL)."""
    import ufl

    from solver.physics import kinematics

    eps = kinematics.small_strain(F)
    return mu * ufl.inner(eps, eps) + 0.5 * lmbda * ufl.tr(eps) ** 2


@dataclass(frozen=True)
class Linear(_Isotropic):
    """Linear elasticity ``psi = mu eps:eps + lambda/2 tr(eps)^2``, ``eps = sym(grad u)``.

    For verification only: ``eps = sym(F - I)`` is not invariant under rotations.
    """

    name: ClassVar[str] = "linear"
    psi_degree: ClassVar[int | None] = 2
    requires_positive_j: ClassVar[bool] = False

    def psi(self, F: Expr) -> Expr:
        """Return ``mu eps:eps + lambda/2 tr(eps)^2``."""
        return linear_psi(self.mu, self.lmbda, F)


@dataclass(frozen=True)
class StVenantKirchhoff(_Isotropic):
    """St. Venant-Kirchhoff: ``psi = mu E:E + lambda/2 tr(E)^2``, ``E = (C - I)/2``."""

    name: ClassVar[str] = "stvk"
    psi_degree: ClassVar[int | None] = 4
    requires_positive_j: ClassVar[bool] = False

    def psi(self, F: Expr) -> Expr:
        """Return ``mu E:E + lambda/2 tr(E)^2``."""
        import ufl

        from solver.physics import kinematics

        E = kinematics.green_lagrange(F)
        return self.mu * ufl.inner(E, E) + 0.5 * self.lmbda * ufl.tr(E) ** 2


@dataclass(frozen=True)
class NeoHookean(_Isotropic):
    """Neo-Hookean ``psi = mu/2 (tr C - 3) - mu ln J + lambda/2 (ln J)^2`` (needs ``J > 0``).

    Compressible; undefined for ``J <= 0``.
    """

    name: ClassVar[str] = "neo-hookean"
    psi_degree: ClassVar[int | None] = None
    requires_positive_j: ClassVar[bool] = True

    def psi(self, F: Expr) -> Expr:
        """Return ``mu/2 (I_C - 3) - mu ln J + lambda/2 (ln J)^2``."""
        import ufl

        from solver.physics import kinematics

        d = F.ufl_shape[0]
        ln_j = ufl.ln(kinematics.volume_ratio(F))
        return (
            0.5 * self.mu * (kinematics.first_invariant(F) - d)
            - self.mu * ln_j
            + 0.5 * self.lmbda * ln_j**2
        )


@dataclass(frozen=True)
class StableNeoHookean(_Isotropic):
    """Stable neo-Hookean (Smith, de Goes, Kim 2018), finite for ``J <= 0``.

    ``psi = mu'/2 (I_C - 3) + lambda'/2 (J - alpha)^2 - mu'/2 ln(I_C + 1) - psi_0`` with
    ``alpha = 1 + mu'/lambda' - mu'/(4 lambda')`` (zero stress at ``F = I``) and the Lamé
    parameters re-fitted so that the small-strain limit is linear elasticity with the given
    ``(E, nu)``: ``mu' = 4/3 mu``, ``lambda' = lambda + 5/6 mu`` (the paper's section 3.4).
    The constant ``psi_0 = lambda'/2 (1 - alpha)^2 - mu'/2 ln 4`` makes ``psi(I) = 0`` (it does
    not change stresses; it keeps reported elastic energies zero at rest).
    """

    name: ClassVar[str] = "stable-neo-hookean"
    psi_degree: ClassVar[int | None] = None
    requires_positive_j: ClassVar[bool] = False

    @property
    def mu_s(self) -> float:
        """The re-fitted shear parameter ``mu' = 4/3 mu``."""
        return 4.0 / 3.0 * self.mu

    @property
    def lambda_s(self) -> float:
        """The re-fitted bulk parameter ``lambda' = lambda + 5/6 mu``."""
        return self.lmbda + 5.0 / 6.0 * self.mu

    @property
    def alpha(self) -> float:
        """The rest-state shift ``alpha = 1 + mu'/lambda' - mu'/(4 lambda')``."""
        return 1.0 + self.mu_s / self.lambda_s - self.mu_s / (4.0 * self.lambda_s)

    @property
    def rest_energy(self) -> float:
        """``psi_0 = lambda'/2 (1 - alpha)^2 - mu'/2 ln 4``, the raw energy at ``F = I``."""
        return 0.5 * self.lambda_s * (1.0 - self.alpha) ** 2 - 0.5 * self.mu_s * math.log(4.0)

    def psi(self, F: Expr) -> Expr:
        """Return ``mu'/2 (I_C - 3) + lambda'/2 (J - alpha)^2 - mu'/2 ln(I_C + 1) - psi_0``."""
        import ufl

        from solver.physics import kinematics

        d = F.ufl_shape[0]
        i_c = kinematics.first_invariant(F)
        J = kinematics.volume_ratio(F)
        return (
            0.5 * self.mu_s * (i_c - d)
            + 0.5 * self.lambda_s * (J - self.alpha) ** 2
            - 0.5 * self.mu_s * ufl.ln(i_c + 1.0)
            - self.rest_energy
        )


@dataclass(frozen=True)
class MooneyRivlin:
    """Mooney-Rivlin ``psi = c10 (I1_bar - 3) + c01 (I2_bar - 3) + K/2 (J - 1)^2``.

    Compressible, in the isochoric invariants, undefined for ``J <= 0``:
    ``I1_bar = J^(-2/3) tr C``, ``I2_bar = J^(-4/3) (tr(C)^2 - tr(C^2))/2`` and the bulk modulus
    ``K``. Its small-strain limit is linear elasticity with ``mu = 2 (c10 + c01)`` and
    ``lambda = K - 2 mu / 3``.
    """

    c10: Scalar
    c01: Scalar
    bulk_modulus: Scalar

    name: ClassVar[str] = "mooney-rivlin"
    psi_degree: ClassVar[int | None] = None
    requires_positive_j: ClassVar[bool] = True
    PARAMETERS: ClassVar[tuple[Parameter, ...]] = (
        Parameter("c10", "Pa", _NON_NEGATIVE, "`c10`, of `I1_bar - 3`"),
        Parameter("c01", "Pa", _NON_NEGATIVE, "`c01`, of `I2_bar - 3` (`c10 + c01 > 0`)"),
        Parameter("bulk_modulus", "Pa", _POSITIVE, "`K`, of `(J - 1)^2 / 2`"),
    )

    def small_strain(self) -> tuple[Scalar, Scalar]:
        """``mu = 2 (c10 + c01)``, ``lambda = K - 2 mu / 3``."""
        mu = 2.0 * (self.c10 + self.c01)
        return mu, self.bulk_modulus - 2.0 * mu / 3.0

    def psi(self, F: Expr) -> Expr:
        """Return ``c10 (I1_bar - 3) + c01 (I2_bar - 3) + K/2 (J - 1)^2``."""
        import ufl

        from solver.physics import kinematics

        C = F.T * F
        J = kinematics.volume_ratio(F)
        i1 = ufl.tr(C)
        i2 = 0.5 * (i1**2 - ufl.tr(C * C))
        return (self.c10 * (J ** (-2.0 / 3.0) * i1 - 3.0)
                + self.c01 * (J ** (-4.0 / 3.0) * i2 - 3.0)
                + 0.5 * self.bulk_modulus * (J - 1.0) ** 2)


MATERIALS: dict[str, type[Material]] = {
    cls.name: cls
    for cls in (Linear, StVenantKirchhoff, NeoHookean, StableNeoHookean, MooneyRivlin)
}
"""Material classes by their scene name (the one list)."""


def make_material(model: str, *args: float, **values: float) -> Material:
    """Return the material called ``model`` with its parameters (in order, or by name).

    Raises:
        ValueError: for an unknown model (the message lists the known ones) or bad parameters.
    """
    try:
        cls = MATERIALS[model]
    except KeyError:
        known = ", ".join(f'"{k}"' for k in MATERIALS)
        raise ValueError(f"unknown material model {model!r}; known models: {known}") from None
    return cls(*args, **values)  # type: ignore[no-any-return]


def small_strain_moduli(material: Material) -> tuple[float, float]:
    """Young's modulus and Poisson's ratio of the small-strain limit."""
    mu, lmbda = (float(v) for v in material.small_strain())
    return mu * (3 * lmbda + 2 * mu) / (lmbda + mu), lmbda / (2 * (lmbda + mu))


def material_table() -> str:
    """The Markdown table of the materials and their parameters (docs/getting-started.md)."""
    rows = ["| `model` | parameters | defined for `J <= 0` | strain energy |", "|---|---|---|---|"]
    for name, cls in MATERIALS.items():
        params = ", ".join(f"`{p.name}` ({p.units or '-'})" for p in cls.PARAMETERS)
        doc = " ".join((cls.__doc__ or "").split("\n\n")[0].split()).replace("``", "`")
        rows.append(f"| `{name}` | {params}, `density` | "
                    f"{'no' if cls.requires_positive_j else 'yes'} | {doc} |")
    return "\n".join(rows) + "\n"


def default_quadrature_degree(material: Material, degree: int) -> int:
    """Return the documented quadrature degree for ``material`` on Lagrange degree ``degree``.

    On affine tetrahedra ``grad u`` has degree ``p - 1``, so:

    * P1: ``F`` is constant per cell, every integrand is exact at degree 1;
    * polynomial ``psi`` of degree ``q`` in ``F``: degree ``q (p - 1)`` (exact energy);
    * non-polynomial ``psi`` (neo-Hookean, stable neo-Hookean): degree ``2 p`` (4 for P2),
      instead of UFL's estimate (17 for P2 neo-Hookean, about 50 times the kernel work).
    """
    if degree < 1:
        raise ValueError(f"degree must be >= 1, got {degree}")
    if degree == 1:
        return 1
    if material.psi_degree is not None:
        return material.psi_degree * (degree - 1)
    return 2 * degree
