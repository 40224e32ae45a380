"""The scene's checks across keys (:data:`RULES`), each one line per problem naming the key."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from solver.physics.integrators import ERROR_ESTIMATES, EXPLICIT_INTEGRATORS
from solver.physics.materials import MATERIALS, lame_parameters
from solver.scene.parts import material_cases, material_keys, part_problems
from solver.scene.records import body_material
from solver.scene.schema import (
    COMPONENTS,
    MAX_STEPS,
    MIN_DT,
    Section,
    foreign_key,
    missing_note,
)

__all__ = ["RULES", "Rule", "scope_problems"]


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


def _tolerance(values: dict[str, Any]) -> list[str]:
    time = values.get("time", {})
    if "tolerance" in time and time.get("integrator", "implicit-euler") not in ERROR_ESTIMATES:
        return [f"time.tolerance needs an integrator with an error estimate "
                f"({', '.join(ERROR_ESTIMATES)}), got time.integrator = "
                f"\"{time['integrator']}\""]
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
        cell = [f for f in values.get("output", {}).get("fields", ())
                if f not in ("displacement", "velocity")]
        if cell:
            problems.append(f"output.fields: {', '.join(cell)} need the FEM; the mass-spring "
                            "model writes displacement and velocity")
    elif disc.get("spring_damping", 0.0) > 0.0:
        problems.append('discretization.spring_damping is for the "mass-spring" method only, '
                        f"got {disc['spring_damping']}")
    return problems


def _mesh_keys(values: dict[str, Any]) -> list[str]:
    mesh = values.get("mesh", {})
    problems = []
    if "file" in mesh and "size" in mesh:
        problems.append("mesh.size is for mesh.generator, not mesh.file")
    if "file" in mesh and "resolution" in mesh and str(mesh["file"]).endswith(".msh"):
        problems.append("mesh.resolution is for mesh.generator, a .geo or a surface file, "
                        "not a .msh")
    if mesh and "file" not in mesh and "generator" not in mesh:
        problems.append("[mesh] needs exactly one of mesh.file and mesh.generator")
    return problems


def _dirichlet_values(values: dict[str, Any]) -> list[str]:
    problems = []
    for i, d in enumerate(values.get("dirichlet", [])):
        where = f"dirichlet[{i}]"
        comps = d.get("components", list(COMPONENTS))
        disp = d.get("displacement")
        if "rotation" in d and ("displacement" in d or "components" in d):
            problems.append(f"{where}: give either rotation or displacement/components")
        elif disp is not None and len(disp) not in (3, len(comps)):
            problems.append(f"{where}.displacement must be a list of {len(comps)} or 3 numbers, "
                            f"got {disp!r}")
    return problems


def _material_parameters(values: dict[str, Any]) -> list[str]:
    """A body's parameters, as its table merged with ``[material]``'s, and Mooney's sum.

    ``[material]``'s own parameters are its union's (:data:`solver.scene.SCHEMA`); a body's
    case is known only once merged.
    """
    m = values.get("material", {})
    if m.get("model") not in MATERIALS:
        return []
    problems = _positive_sum(m, "material")
    cases = material_cases()
    declared = {k.name for k in material_keys()}
    for i, body in enumerate(values.get("body", [])):
        merged = body_material(body, m)
        where, model = f"body[{i}]", merged["model"]
        own = cases[model]
        problems += [f"{where}.{k.name} is missing{missing_note('model', model, own)}"
                     for k in own if k.name not in merged]
        problems += [foreign_key(where, k, "model", model, cases) for k in body
                     if k in declared - {k.name for k in own}]
        problems += _positive_sum(merged, where)
    return problems


def _positive_sum(m: dict[str, Any], where: str) -> list[str]:
    """Mooney-Rivlin's ``c10 + c01 > 0`` (its small-strain shear modulus is ``2 (c10 + c01)``)."""
    if "c10" in m and "c01" in m and m["c10"] + m["c01"] <= 0:
        return [f"{where}.c10 + {where}.c01 must be > 0, got {m['c10'] + m['c01']}"]
    return []


def _bodies(values: dict[str, Any]) -> list[str]:
    groups = [b.get("group") for b in values.get("body", [])]
    problems = [f"body[{i}].group = {g!r} is named by an earlier [[body]] too"
                for i, g in enumerate(groups) if g is not None and g in groups[:i]]
    problems += [f"body[{i}].center needs body[{i}].angular_velocity"
                 for i, b in enumerate(values.get("body", []))
                 if "center" in b and "angular_velocity" not in b]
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


def _mesh_obstacles(values: dict[str, Any]) -> list[str]:
    meshed = [i for i, ob in enumerate(values.get("obstacle", [])) if ob.get("shape") == "mesh"]
    disc = values.get("discretization", {})
    if not meshed:
        return []
    if disc.get("method") == "mass-spring":
        return [f'obstacle[{meshed[0]}] shape = "mesh" is for the FEM; the "mass-spring" model '
                "meets planes and spheres"]
    return []


def _contact_use(values: dict[str, Any]) -> list[str]:
    integrator = values.get("time", {}).get("integrator")
    problems = []
    if "contact" in values and not values.get("obstacle") and not values["contact"].get("self"):
        problems.append("[contact] has no effect without an [[obstacle]] or self = true: add "
                        "one or remove it")
    return problems + _self_contact(values, integrator)


def _self_contact(values: dict[str, Any], integrator: Any) -> list[str]:
    contact = values.get("contact", {})
    if not contact.get("self"):
        if contact.get("self_friction", 0.0) > 0.0:
            return ["contact.self_friction needs contact.self = true"]
        return []
    if integrator in EXPLICIT_INTEGRATORS:
        return [f"contact.self needs an implicit integrator (its barrier is minimised), "
                f'got time.integrator = "{integrator}"']
    return []


def scope_problems(schema: Sequence[Section], values: dict[str, Any]) -> list[str]:
    """The sections a scene has where its model or integrator cannot take them.

    Each section declares it (:attr:`solver.scene.schema.Section.fem_only`, ``implicit_only``).
    """
    method = values.get("discretization", {}).get("method")
    integrator = values.get("time", {}).get("integrator")
    problems = []
    for section in schema:
        if section.name not in values:
            continue
        if section.fem_only is not None and method == "mass-spring":
            problems.append(f'{section.head} does not apply to discretization.method = '
                            f'"mass-spring": it is for the FEM ({section.fem_only})')
        if section.implicit_only is not None and integrator in EXPLICIT_INTEGRATORS:
            problems.append(f"{section.head} needs an implicit integrator "
                            f'({section.implicit_only}), got time.integrator = "{integrator}"')
    return problems


RULES: tuple[Rule, ...] = (
    Rule("time: 1/dt^2 is a number", _small_dt),
    _exactly_one("mesh", "file", "generator"),
    Rule("mesh: keys of the mesh source", _mesh_keys),
    _exactly_one("time", "end", "steps"),
    Rule("time: end is a whole number of steps", _whole_steps),
    Rule("time: steps or end given", lambda v: [] if "time" not in v or {"end", "steps"} & set(
        v["time"]) else ["[time] needs exactly one of time.end and time.steps"]),
    Rule("time: a tolerance needs an error estimate", _tolerance),
    Rule("discretization: the mass an integrator and a model need", _mass_kind),
    Rule("discretization: what the mass-spring model cannot use", _mass_spring),
    Rule("dirichlet: a displacement or a rotation", _dirichlet_values),
    Rule("material: the parameters of its model", _material_parameters),
    Rule("material: finite Lame parameters", _lame_finite),
    Rule("body: one spec per group, a centre with a spin", _bodies),
    Rule("body: groups of [mesh], or parts with their own meshes", part_problems),
    Rule("obstacle: a mesh obstacle is the FEM's", _mesh_obstacles),
    Rule("obstacle, contact, damping: where they apply", _contact_use),
)
"""The checks across keys, in the order they are reported."""


