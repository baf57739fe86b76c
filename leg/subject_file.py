"""Subject model files (TOML): read with every key checked, write losslessly.

Layout (all keys required; the paper's symbols in brackets)::

    name = "default"
    gravity = 9.81                       # m/s^2
    [thigh]  mass, length, com, inertia  # m_T kg, L_T m, d_T m (from the hip), J_CT kg m^2
    [shank]  mass, length, com, inertia  # shank + foot: m_S, L_S, d_S (from the knee), J_CS
    [passive.hip]  stiffness = [c1..c6], viscosity = K     # Eq. 7
    [passive.knee] stiffness = [c1..c6], viscosity = K
    [muscles.<hip_flexor|hip_extensor|knee_flexor|knee_extensor>]
        natural_frequency (rad/s), delay (s), torque_angle = [a0, a1, a2], torque_velocity = [b1, b2]
    [effects.<name>]  parameters of an effect (optional; see fesloop.leg.effects)
    [uncertainty]     "<parameter>" = standard error (optional): 1 SD of a base parameter, by its
                      `fesloop.leg.parameters` name (e.g. "passive.knee.viscosity", "passive.knee.c5",
                      "muscles.knee_extensor.a0", "shank.inertia"), in its unit; `fesloop fit` writes
                      the ones it estimates, `fesloop discover` holds its base refit to them
    [[terms]]         joint = "hip" | "knee", feature = "<name>", coefficient = c (optional, any
                      number of them): a free term, torque c f(x) at the joint (flexion direction,
                      N m per feature unit), f one of `fesloop.leg.terms.FEATURES` of the joint's
                      simulated state (bias, angle, velocity, direction, velocity_squared,
                      flexor_activation, extensor_activation); `fesloop discover` writes the
                      ones it proposes from data when they pass its held-out test

Each table is declared once below (`SubjectTable` and its parts, an effect's table from its
`EffectSpec`) and parsed by `fesloop.schema.parse`: every mistake is one `UserError`,
``<file>: <table.key>: expected <what>, got <value>``. `dump_subject` writes a subject from the
same declaration (its order, units and docs as comments); `update_subject_text` writes a subject
back into an existing file's text, keeping its comments (what ``fesloop fit --out`` does).
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
from msgspec import Meta, inspect as mi

from fesloop.leg import effects as effect_registry
from fesloop.leg import terms as free_terms
from fesloop.leg.parameters import (BASE_PARAMETERS, JOINTS, MUSCLES, EffectConfig, Muscle, Muscles, Passive,
                                    PassiveJoint, Segment, Subject, parameter_info)
from fesloop.schema import Table, invalid, number, parse, read_toml
from fesloop.subjects import default_subject_path
from fesloop.whole_file import write_text

__all__ = ["load_subject", "parse_subject", "dump_subject", "save_subject", "update_subject_text", "subject_schema",
           "default_subject_path", "SubjectTable"]

Finite = number()


class SegmentTable(Table):
    """A segment of the leg: the thigh, or the shank with the foot (Eq. 5)."""

    mass: number(gt=0, unit="kg")
    length: number(gt=0, unit="m", doc="joint to joint")
    com: number(ge=0, unit="m", doc="from the proximal joint to the centre of mass, at most length")
    inertia: number(ge=0, unit="kg m^2", doc="about the centre of mass")

    def __post_init__(self):
        if self.com > self.length:
            raise invalid("com", f"a number in [0, length = {self.length}] (m)", self.com)
        if self.com == 0.0 and self.inertia == 0.0:
            # m d^2 + J = 0: no inertia about the joint, the mass matrix of Eq. 5 is singular
            raise invalid("inertia", "a number > 0 when com = 0 (else Eq. 5's mass matrix is singular)",
                          self.inertia)


class PassiveJointTable(Table):
    """A joint's passive moment c1 e^(c2 th) - c3 e^(c4 th) + c5 + c6 th + K th_dot (Eq. 7)."""

    stiffness: Annotated[tuple[Finite, Finite, Finite, Finite, Finite, Finite],
                         Meta(description="c1 N m, c2 1/rad, c3 N m, c4 1/rad, c5 N m, c6 N m/rad")]
    viscosity: number(ge=0, unit="N m s/rad", doc="K")


class PassiveTable(Table):
    hip: PassiveJointTable
    knee: PassiveJointTable


class MuscleTable(Table):
    """A stimulated muscle group: activation dynamics, torque-angle and torque-velocity (Eq. 2-4)."""

    natural_frequency: number(gt=0, unit="rad/s", doc="omega_p")
    delay: number(ge=0, le=1, unit="s", doc="d")
    torque_angle: Annotated[tuple[Finite, Finite, Finite],
                            Meta(description="a0 N m, a1 N m/rad, a2 N m/rad^2 of F = a0 + a1 th + a2 th^2")]
    torque_velocity: Annotated[tuple[Finite, Finite],
                               Meta(description="b1 s/rad, b2 (the cap, >= 1) of G = 1 + b1 omega")]

    def __post_init__(self):
        if self.torque_velocity[1] < 1.0:
            # Eq. 4 caps g at b2, and g must be 1 when isometric (G = 1 at omega = 0)
            raise invalid("torque_velocity[1]", "b2 >= 1 (g = 1 when isometric, Eq. 4)", self.torque_velocity[1])


MusclesTable = msgspec.defstruct("MusclesTable", [(muscle, MuscleTable) for muscle in MUSCLES], bases=(Table,),
                                 frozen=True, forbid_unknown_fields=True, kw_only=True)


def _effect_table(spec) -> type:
    """The table of one effect, declared from its `EffectSpec` (bounds, unit, default)."""
    return msgspec.defstruct(f"{spec.name}_table", [
        (p.name, number(ge=p.lower, le=p.upper, unit=p.unit, doc=p.doc), p.default) for p in spec.parameters],
        bases=(Table,), namespace={"__doc__": spec.doc}, frozen=True, forbid_unknown_fields=True, kw_only=True)


EffectsTable = msgspec.defstruct("EffectsTable", [
    (name, _effect_table(spec) | None, None) for name, spec in effect_registry.EFFECTS.items()],
    bases=(Table,), frozen=True, forbid_unknown_fields=True, kw_only=True)


class TermTable(Table):
    """A free term: coefficient x feature of the joint's simulated state, a torque at the joint."""

    joint: Annotated[Literal["hip", "knee"], Meta(description="where the torque acts")]
    feature: Annotated[Literal[free_terms.FEATURE_NAMES], Meta(
        description="f, of the joint's simulated state (fesloop.leg.terms)",
        extra={"expected": f"a feature the leg model evaluates: one of {', '.join(free_terms.FEATURE_NAMES)} "
                           "(discover's delayed-level and activation-time features have no model form)"})]
    coefficient: number(unit="N m per feature unit", doc="c of tau = c f, flexion direction")


class SubjectTable(Table):
    """A subject file: the leg model's parameters (docs/MODEL.md)."""

    name: Annotated[str, Meta(pattern=r"\S", description="the subject's name", extra={"expected": "a non-empty string"})]
    gravity: number(ge=0, unit="m/s^2")
    thigh: SegmentTable
    shank: SegmentTable
    passive: PassiveTable
    muscles: MusclesTable
    effects: EffectsTable = EffectsTable()
    # checked here, not by msgspec: its messages do not name a key of a free-form table
    uncertainty: Annotated[dict[str, Any], Meta(description="standard errors (1 SD) of base parameters, by name, "
                                                "as fesloop fit estimates them")] = msgspec.field(default_factory=dict)
    terms: Annotated[tuple[TermTable, ...], Meta(description="free terms, torques proportional to a feature of "
                                                 "a joint's state (fesloop.leg.terms)")] = ()

    def __post_init__(self):
        for name, error in self.uncertainty.items():
            if name not in BASE_PARAMETERS:
                close = [n for n in BASE_PARAMETERS if n.startswith(name)] or difflib.get_close_matches(name, BASE_PARAMETERS, n=1)
                hint = f", did you mean {close[0]}?" if close else ""
                raise invalid(f"uncertainty.{name}", "a base parameter's name, e.g. passive.knee.viscosity, "
                              f"muscles.knee_extensor.a0, shank.inertia{hint}", name)
            if isinstance(error, bool) or not isinstance(error, (int, float)) or not error > 0:
                raise invalid(f"uncertainty.{name}", f"a standard error > 0 ({parameter_info(name).unit})", error)


def subject_schema() -> dict:
    """The JSON Schema of a subject file, from `SubjectTable` (`fesloop schema subject`)."""
    from fesloop.schema import json_schema

    return json_schema(SubjectTable, "fesloop subject file")


def load_subject(path: str | Path) -> Subject:
    """Read and validate a subject file. ``"default"`` names the shipped default subject."""
    path = default_subject_path() if str(path) == "default" else Path(path)
    data, _ = read_toml(path, "subject file")
    return parse_subject(data, source=str(path))


def parse_subject(data: dict, source: str = "<subject>") -> Subject:
    """Build a `Subject` from a parsed TOML mapping, checking every key and value."""
    table = parse(SubjectTable, data, source=source)

    def segment(t: SegmentTable) -> Segment:
        return Segment(t.mass, t.length, t.com, t.inertia)

    muscles = {m: getattr(table.muscles, m) for m in MUSCLES}
    effects = []
    for name in data.get("effects", {}):      # in the file's order, which the integrator keeps
        params = getattr(table.effects, name)
        # the keys the file gives (a missing one takes its default where it is used): a file
        # written before an effect gained a parameter reads and writes back as it was
        given = data["effects"][name] or {}
        effects.append(EffectConfig(name, tuple((p.name, getattr(params, p.name))
                                                for p in effect_registry.EFFECTS[name].parameters if p.name in given)))
    return Subject(
        name=table.name,
        gravity=table.gravity,
        thigh=segment(table.thigh),
        shank=segment(table.shank),
        passive=Passive(**{j: PassiveJoint(getattr(table.passive, j).stiffness, getattr(table.passive, j).viscosity)
                           for j in JOINTS}),
        muscles=Muscles(**{m: Muscle(t.natural_frequency, t.delay, t.torque_angle, t.torque_velocity)
                           for m, t in muscles.items()}),
        effects=tuple(effects),
        terms=tuple(free_terms.FreeTerm(t.joint, t.feature, t.coefficient) for t in table.terms),
    ).with_uncertainty(table.uncertainty)


def dump_subject(subject: Subject) -> str:
    """The subject as TOML text, written from its declaration (`SubjectTable`): the tables and
    keys in the order they are declared, each key with its unit and doc as a comment, each
    table with its own doc; the effects in the subject's order (the integrator keeps it).
    `parse_subject` of it gives back an equal `Subject`."""
    import tomlkit

    values = msgspec.to_builtins(subject)  # the dataclasses carry the tables' names
    values["effects"] = {effect.name: dict(effect.params) for effect in subject.effects}
    values["uncertainty"] = None  # below: keyed by parameter name, each with its parameter's unit
    values["terms"] = None  # below: each coefficient with its own feature's unit
    document = tomlkit.document()
    document.add(tomlkit.comment(_doc(SubjectTable)))
    _write_table(document, SubjectTable, values)
    if subject.uncertainty:
        table = tomlkit.table()
        table.comment("standard errors (1 SD) of the values above, as fesloop fit estimated them")
        for name, error in subject.uncertainty:
            item = tomlkit.item(error)
            item.comment(parameter_info(name).unit)
            table.add(name, item)
        document.add("uncertainty", table)
    if subject.terms:
        terms = tomlkit.aot()
        for term in subject.terms:
            table = tomlkit.table()
            table.add("joint", term.joint)
            table.add("feature", term.feature)
            item = tomlkit.item(term.coefficient)
            item.comment(f"{free_terms.coefficient_unit(free_terms.feature_unit(term.feature))}, flexion direction")
            table.add("coefficient", item)
            terms.append(table)
        document.add(tomlkit.comment("free terms: tau = coefficient x feature of the joint's simulated state"))
        document.add("terms", terms)
    return tomlkit.dumps(document)


def _doc(kind: type) -> str:
    """The first line of a table's own docstring (not one inherited from `Table`)."""
    doc = kind.__dict__.get("__doc__")
    return doc.strip().splitlines()[0] if doc else ""


def _write_table(container, kind: type, values: dict) -> None:
    """`values` into the tomlkit `container` as table `kind` declares them. A table of optional
    sub-tables ([effects]) keeps the order of `values`."""
    import tomlkit

    fields = {field.name: field for field in mi.type_info(kind).fields}
    optional = all(field.default is None for field in fields.values())
    for name in (list(values) if optional else fields):
        value = values.get(name)
        if value is None:
            continue
        info, extra = _declared(fields[name].type)
        if isinstance(info, mi.StructType):
            members = [_declared(field.type)[0] for field in info.fields]
            table = tomlkit.table(is_super_table=all(isinstance(m, mi.StructType) for m in members))
            if not table.is_super_table() and _doc(info.cls):
                table.comment(_doc(info.cls))
            _write_table(table, info.cls, value)
            container.add(name, table)
        else:
            item = tomlkit.item(value)
            comment = ", ".join(text for text in (extra.get("unit"), extra.get("doc")) if text)
            if comment:
                item.comment(comment)
            container.add(name, item)


def _declared(info):
    """(the type without its metadata, {"unit", "doc"}) of a field's type; `x | None` is x."""
    extra = {}
    while isinstance(info, mi.Metadata):
        extra.update(info.extra or {})
        if (info.extra_json_schema or {}).get("description"):  # where msgspec keeps Meta(description=...)
            extra["doc"] = info.extra_json_schema["description"]
        info = info.type
    if isinstance(info, mi.UnionType):
        info = next(t for t in info.types if not isinstance(t, mi.NoneType))
        return _declared(info)[0], extra
    return info, extra


def update_subject_text(text: str, subject: Subject, *, source: str = "<subject>") -> str:
    """The subject file `text` with its values set to `subject`'s, keeping its comments and
    layout (a value that did not change keeps its spelling, e.g. 0.430); `parse_subject` of the
    result is `subject`."""
    import tomllib

    import tomlkit

    document = tomlkit.parse(text)
    _update(document, tomllib.loads(dump_subject(subject)))
    updated = tomlkit.dumps(document)
    if parse_subject(tomllib.loads(updated), source=source) != subject:   # a guard on tomlkit's writing
        raise ValueError(f"{source}: the updated subject file does not read back as the subject")
    return updated


def _update(document, values: dict) -> None:
    import tomlkit

    for key in [k for k in document if k not in values]:
        del document[key]                              # e.g. an effect the subject no longer has
    for key, value in values.items():
        if isinstance(value, dict) and key in document and isinstance(document[key], dict):
            _update(document[key], value)
        elif key not in document:
            document[key] = value
        elif document[key].unwrap() != value:
            old, new = document[key], tomlkit.item(value)
            new.trivia.comment_ws, new.trivia.comment = old.trivia.comment_ws, old.trivia.comment   # keep "# ..."
            document[key] = new


def save_subject(subject: Subject, path: str | Path) -> Path:
    path = Path(path)
    write_text(path, dump_subject(subject))
    return path
