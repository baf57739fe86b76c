"""Subject parameters: the immutable description of one person's leg (Eq. 1-7).

Conventions (see ``docs/MODEL.md``): SI units, angles in rad with flexion positive, the hip fixed
in space, gravity along -Y. A `Subject` is built once (from a subject file, see
`fesloop.leg.subject_file`) and never changed; a fit makes a new one with
`dataclasses.replace`. Mutable state lives in `fesloop.leg.state.LegState`.

The compiled integrator reads a flat float64 vector; `parameter_vector` packs a subject into
it in the order of `fesloop.leg.layout`. Every number of a subject also has a name
(`BASE_PARAMETERS`, "effects.<effect>.<parameter>"); a `ParameterSpace` of some names reads
them from a subject, writes them into a copy, or into the integrator's vectors: the one
name <-> vector mapping that identification and discovery share.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from fesloop.leg import layout
from fesloop.leg.effects import EFFECTS, effect_arrays
from fesloop.leg.terms import FreeTerm

__all__ = [
    "MUSCLES",
    "JOINTS",
    "Segment",
    "PassiveJoint",
    "Muscle",
    "Passive",
    "Muscles",
    "EffectConfig",
    "Subject",
    "parameter_vector",
    "ParameterInfo",
    "ParameterSpace",
    "Packer",
    "BASE_PARAMETERS",
    "parameter_info",
]

MUSCLES: tuple[str, ...] = layout.MUSCLES
JOINTS: tuple[str, ...] = layout.JOINTS


@dataclass(frozen=True)
class Segment:
    """A rigid segment (Eq. 5).

    mass: kg; length: m (joint to joint); com: m, from the proximal joint to the centre of
    mass; inertia: kg m^2, about the centre of mass.
    """

    mass: float
    length: float
    com: float
    inertia: float


@dataclass(frozen=True)
class PassiveJoint:
    """Passive elastic and viscous torque of one joint (Eq. 7).

    tau_p = c1 exp(c2 theta) - c3 exp(c4 theta) + c5 + c6 theta + viscosity * theta_dot,
    N m in the flexion direction's opposite sense (it resists flexion when positive).
    stiffness: (c1 [N m], c2 [1/rad], c3 [N m], c4 [1/rad], c5 [N m], c6 [N m/rad]);
    viscosity: K, N m s/rad.
    """

    stiffness: tuple[float, float, float, float, float, float]
    viscosity: float


@dataclass(frozen=True)
class Muscle:
    """One equivalent muscle: activation dynamics (Eq. 2) and torque factors (Eq. 3, 4).

    natural_frequency: omega_p, rad/s; delay: d, s;
    torque_angle: (a0 [N m], a1 [N m/rad], a2 [N m/rad^2]) of F = a0 + a1 theta + a2 theta^2;
    torque_velocity: (b1 [s/rad], b2 [-]) of G = 1 + b1 omega, capped at b2.
    """

    natural_frequency: float
    delay: float
    torque_angle: tuple[float, float, float]
    torque_velocity: tuple[float, float]


@dataclass(frozen=True)
class Passive:
    hip: PassiveJoint
    knee: PassiveJoint

    def joint(self, name: str) -> PassiveJoint:
        return getattr(self, name)


@dataclass(frozen=True)
class Muscles:
    hip_flexor: Muscle
    hip_extensor: Muscle
    knee_flexor: Muscle
    knee_extensor: Muscle

    def __iter__(self):
        return (getattr(self, name) for name in MUSCLES)

    def muscle(self, name: str) -> Muscle:
        return getattr(self, name)


@dataclass(frozen=True)
class EffectConfig:
    """An effect switched on in the subject file: ``[effects.<name>]`` and its parameters.

    params maps the effect's parameter names to values; missing names take the effect's
    default (see `fesloop.leg.effects`).
    """

    name: str
    params: tuple[tuple[str, float], ...] = ()

    def value(self, key: str, default: float) -> float:
        return dict(self.params).get(key, default)


@dataclass(frozen=True)
class Subject:
    """Everything that describes one leg: segments, passive joints, muscles, effects, free terms."""

    name: str
    gravity: float
    thigh: Segment
    shank: Segment
    passive: Passive
    muscles: Muscles
    effects: tuple[EffectConfig, ...] = field(default=())
    uncertainty: tuple[tuple[str, float], ...] = field(default=())
    """Standard errors (1 SD, the parameter's SI unit) of some base parameters, by name
    (`BASE_PARAMETERS`), as `fesloop fit` estimated them: what the subject's identification
    knows. A parameter without one is as uncertain as the subject file's defaults say."""
    terms: tuple[FreeTerm, ...] = field(default=())
    """Free terms (`fesloop.leg.terms`): torques at a joint proportional to a feature of its
    state, as `fesloop discover` proposes them from data; after the effects in the integrator."""

    def standard_error(self, name: str) -> float | None:
        """The standard error of base parameter `name`, None when the subject carries none."""
        return dict(self.uncertainty).get(name)

    def with_uncertainty(self, errors: dict[str, float | None]) -> "Subject":
        """A copy with the standard errors of `errors` set; None or a non-finite value removes
        one (a refitted value the data did not determine has no identified error)."""
        table = dict(self.uncertainty)
        for name, error in errors.items():
            if name not in _BASE:
                raise ValueError(f"uncertainty of an unknown base parameter {name!r}")
            if error is None or not math.isfinite(error) or error <= 0.0:
                table.pop(name, None)
            else:
                table[name] = float(error)
        ordered = tuple((name, table[name]) for name in BASE_PARAMETERS if name in table)
        return dataclasses.replace(self, uncertainty=ordered)

    def effect(self, name: str) -> EffectConfig | None:
        for effect in self.effects:
            if effect.name == name:
                return effect
        return None

    def with_effect(self, effect: EffectConfig) -> "Subject":
        """A copy with `effect` added, or replacing the effect of the same name."""
        others = tuple(e for e in self.effects if e.name != effect.name)
        return dataclasses.replace(self, effects=others + (effect,))

    def without_effects(self) -> "Subject":
        return dataclasses.replace(self, effects=())


# --- names <-> numbers -----------------------------------------------------------------------
# Every number of a subject has one name: its subject-file key, with the elements of a list
# named by their symbol (passive.knee.c2 is passive.knee.stiffness[1]). The table says where
# each sits in the integrator's vector; nothing outside fesloop.leg indexes that vector.

@dataclass(frozen=True)
class ParameterInfo:
    """One named number of a subject (``docs/MODEL.md``, "Parameters").

    name: e.g. "passive.knee.c2", "shank.inertia", "effects.fatigue.floor"; symbol: the
    model's symbol; unit: SI; key: the subject-file key it is stored in (a list's key for an
    element of a list); lower, upper: the bounds the model's conventions put on it (a fit may
    narrow them).
    """

    name: str
    symbol: str
    unit: str
    key: str
    lower: float = -math.inf
    upper: float = math.inf


_INF = math.inf
_SEGMENT_FIELDS = (("mass", "m", "kg", layout.SEG_MASS, 0.0), ("length", "L", "m", layout.SEG_LENGTH, 0.0),
                   ("com", "d", "m", layout.SEG_COM, 0.0), ("inertia", "J_C", "kg m^2", layout.SEG_INERTIA, 0.0))
# Eq. 7's coefficients: c1, c2, c3 >= 0 and c4 <= 0 make the elastic torque resist flexion at
# the top of the range and extension at the bottom; c5, c6 take either sign
_STIFFNESS = (("c1", "N m", 0.0, _INF), ("c2", "1/rad", 0.0, _INF), ("c3", "N m", 0.0, _INF),
              ("c4", "1/rad", -_INF, 0.0), ("c5", "N m", -_INF, _INF), ("c6", "N m/rad", -_INF, _INF))
_MUSCLE_FIELDS = (("natural_frequency", "omega_p", "rad/s", "natural_frequency", layout.MUS_NATURAL_FREQUENCY,
                   0.0, _INF),
                  ("delay", "d", "s", "delay", layout.MUS_DELAY, 0.0, 1.0),
                  ("a0", "a0", "N m", "torque_angle", layout.MUS_A0, -_INF, _INF),
                  ("a1", "a1", "N m/rad", "torque_angle", layout.MUS_A1, -_INF, _INF),
                  ("a2", "a2", "N m/rad^2", "torque_angle", layout.MUS_A2, -_INF, _INF),
                  ("b1", "b1", "s/rad", "torque_velocity", layout.MUS_B1, -_INF, _INF),
                  ("b2", "b2", "-", "torque_velocity", layout.MUS_B2, 1.0, _INF))


def _base_table() -> dict[str, tuple[ParameterInfo, int]]:
    """Every base-model name (Eq. 1-7), its description and its index in the integrator's vector."""
    table = {"gravity": (ParameterInfo("gravity", "g", "m/s^2", "gravity", 0.0), layout.P_GRAVITY)}
    for segment, letter, base in (("thigh", "T", layout.P_THIGH), ("shank", "S", layout.P_SHANK)):
        for field_name, symbol, unit, offset, lower in _SEGMENT_FIELDS:
            name = f"{segment}.{field_name}"
            table[name] = (ParameterInfo(name, f"{symbol}{letter}" if symbol == "J_C" else f"{symbol}_{letter}",
                                         unit, name, lower), base + offset)
    for joint, letter, base in (("hip", "H", layout.P_PASSIVE_HIP), ("knee", "K", layout.P_PASSIVE_KNEE)):
        for offset, (symbol, unit, lower, upper) in enumerate(_STIFFNESS):
            name = f"passive.{joint}.{symbol}"
            table[name] = (ParameterInfo(name, symbol, unit, f"passive.{joint}.stiffness", lower, upper), base + offset)
        name = f"passive.{joint}.viscosity"
        table[name] = (ParameterInfo(name, f"K_{letter}", "N m s/rad", name, 0.0), base + layout.PAS_VISCOSITY)
    for index, muscle in enumerate(MUSCLES):
        base = layout.P_MUSCLES + index * layout.MUS_COUNT
        for field_name, symbol, unit, key, offset, lower, upper in _MUSCLE_FIELDS:
            name = f"muscles.{muscle}.{field_name}"
            table[name] = (ParameterInfo(name, symbol, unit, f"muscles.{muscle}.{key}", lower, upper), base + offset)
    return table


_BASE = _base_table()
BASE_PARAMETERS: tuple[str, ...] = tuple(_BASE)
"""The names of the base model's numbers (Eq. 1-7), in subject-file order."""


def _base_values(subject: Subject) -> dict[str, float]:
    values = {"gravity": subject.gravity}
    for segment in ("thigh", "shank"):
        for field_name, *_ in _SEGMENT_FIELDS:
            values[f"{segment}.{field_name}"] = getattr(getattr(subject, segment), field_name)
    for joint in JOINTS:
        passive = subject.passive.joint(joint)
        for (symbol, *_), value in zip(_STIFFNESS, passive.stiffness):
            values[f"passive.{joint}.{symbol}"] = value
        values[f"passive.{joint}.viscosity"] = passive.viscosity
    for muscle_name in MUSCLES:
        muscle = subject.muscles.muscle(muscle_name)
        numbers = (muscle.natural_frequency, muscle.delay) + tuple(muscle.torque_angle) + tuple(muscle.torque_velocity)
        for (field_name, *_), value in zip(_MUSCLE_FIELDS, numbers):
            values[f"muscles.{muscle_name}.{field_name}"] = value
    return values


def _with_base_values(subject: Subject, values: dict[str, float]) -> Subject:
    """`subject` with the base-model numbers in `values` (by name) replaced."""
    current = _base_values(subject)

    def get(name):
        return float(values[name]) if name in values else current[name]

    segments = {segment: Segment(*(get(f"{segment}.{f}") for f, *_ in _SEGMENT_FIELDS)) for segment in ("thigh", "shank")}
    passive = Passive(**{joint: PassiveJoint(tuple(get(f"passive.{joint}.{c}") for c, *_ in _STIFFNESS),
                                             get(f"passive.{joint}.viscosity")) for joint in JOINTS})
    muscles = {}
    for muscle in MUSCLES:
        n = [get(f"muscles.{muscle}.{f}") for f, *_ in _MUSCLE_FIELDS]
        muscles[muscle] = Muscle(n[0], n[1], (n[2], n[3], n[4]), (n[5], n[6]))
    return dataclasses.replace(subject, gravity=get("gravity"), passive=passive, muscles=Muscles(**muscles),
                               **segments)


def _effect_info(name: str) -> ParameterInfo | None:
    """The description of "effects.<effect>.<parameter>", None for any other name."""
    group, effect, parameter = (name.split(".", 2) + ["", ""])[:3]
    if group != "effects" or effect not in EFFECTS:
        return None
    try:
        spec = EFFECTS[effect].parameter(parameter)
    except KeyError:
        return None
    return ParameterInfo(name, parameter, spec.unit, name, spec.lower, spec.upper)


def parameter_info(name: str) -> ParameterInfo:
    """The description of one parameter name; ValueError naming the known ones otherwise."""
    if name in _BASE:
        return _BASE[name][0]
    info = _effect_info(name)
    if info is None:
        raise ValueError(f"unknown subject parameter {name!r} (expected one of {', '.join(BASE_PARAMETERS)} "
                         "or effects.<effect>.<parameter>)")
    return info


def parameter_vector(subject: Subject) -> np.ndarray:
    """Pack the base model (Eq. 1-7, no effects) into the integrator's float64 vector."""
    p = np.zeros(layout.P_COUNT)
    for name, value in _base_values(subject).items():
        p[_BASE[name][1]] = value
    if not np.all(np.isfinite(p)):
        raise ValueError(f"subject {subject.name!r} has a non-finite parameter")
    return p


class ParameterSpace:
    """Some of a subject's numbers, by name (`ParameterInfo`), as a vector: what a fit moves.

    ``vector(subject)`` reads them, ``with_vector(subject, x)`` writes them into a copy of the
    subject, ``packer(subject)`` writes them into the integrator's vectors without building a
    `Subject` (the inner loop of a fit). Values are in SI units, in the order of `names`.
    """

    def __init__(self, names):
        self.names: tuple[str, ...] = tuple(names)
        for name in self.names:
            if self.names.count(name) > 1:
                raise ValueError(f"parameter {name!r} named twice")
        self.info: tuple[ParameterInfo, ...] = tuple(parameter_info(name) for name in self.names)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def units(self) -> tuple[str, ...]:
        return tuple(info.unit for info in self.info)

    @property
    def lower(self) -> np.ndarray:
        return np.array([info.lower for info in self.info])

    @property
    def upper(self) -> np.ndarray:
        return np.array([info.upper for info in self.info])

    @property
    def keys(self) -> tuple[str, ...]:
        """The subject-file keys the parameters live in, each once, in the order of `names`."""
        return tuple(dict.fromkeys(info.key for info in self.info))

    def vector(self, subject: Subject) -> np.ndarray:
        """The parameters' values in `subject` (an effect's must be switched on in it)."""
        base = _base_values(subject)
        values = []
        for name, info in zip(self.names, self.info):
            if name in base:
                values.append(base[name])
            else:
                config = _effect_config(subject, name)
                values.append(config.value(info.symbol, EFFECTS[config.name].parameter(info.symbol).default))
        return np.array(values, dtype=float)

    def with_vector(self, subject: Subject, values) -> Subject:
        """A copy of `subject` with the parameters set to `values` (an effect's must be on)."""
        values = [float(v) for v in values]
        if len(values) != len(self.names):
            raise ValueError(f"expected {len(self.names)} values, got {len(values)}")
        named = dict(zip(self.names, values))
        subject = _with_base_values(subject, {n: v for n, v in named.items() if n in _BASE})
        for name, info in zip(self.names, self.info):
            if name not in _BASE:
                config = _effect_config(subject, name)
                params = dict(config.params)
                params[info.symbol] = named[name]
                subject = subject.with_effect(dataclasses.replace(config, params=tuple(params.items())))
        return subject

    def packer(self, subject: Subject) -> "Packer":
        return Packer(self, subject)


def _effect_config(subject: Subject, name: str) -> EffectConfig:
    effect = name.split(".")[1]
    config = subject.effect(effect)
    if config is None:
        raise ValueError(f"parameter {name!r}: effect {effect!r} is not switched on in subject {subject.name!r}")
    return config


class Packer:
    """The integrator's vectors of one subject with a `ParameterSpace`'s values written in.

    ``packer(x)`` returns (p, epar): the base-model vector and the effect-parameter vector, new
    arrays each call. ``arrays`` is the subject's `EffectArrays` (codes, offsets, rested state)
    the integrator needs with them.
    """

    def __init__(self, space: ParameterSpace, subject: Subject):
        self.arrays = effect_arrays(subject)
        self._p0 = parameter_vector(subject)
        self._epar0 = self.arrays.params
        offsets = {config.name: int(offset) for config, offset in zip(subject.effects, self.arrays.par_offsets)}
        base, effect = [], []
        for position, (name, info) in enumerate(zip(space.names, space.info)):
            if name in _BASE:
                base.append((position, _BASE[name][1]))
            else:
                spec = EFFECTS[_effect_config(subject, name).name]
                names = [parameter.name for parameter in spec.parameters]
                effect.append((position, offsets[spec.name] + names.index(info.symbol)))
        self._base_from, self._base_to = np.array(base, dtype=np.int64).reshape(-1, 2).T
        self._effect_from, self._effect_to = np.array(effect, dtype=np.int64).reshape(-1, 2).T

    def __call__(self, values) -> tuple[np.ndarray, np.ndarray]:
        values = np.asarray(values, dtype=float)
        p = self._p0.copy()
        epar = self._epar0.copy()
        p[self._base_to] = values[self._base_from]
        epar[self._effect_to] = values[self._effect_from]
        return p, epar


def max_delay(subject: Subject) -> float:
    """The longest activation delay of the four muscles, s."""
    return max(m.delay for m in subject.muscles)


def min_delay(subject: Subject) -> float:
    """The shortest activation delay of the four muscles, s: how long a stimulation level may
    come late without any muscle having seen it yet."""
    return min(m.delay for m in subject.muscles)


