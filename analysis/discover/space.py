"""The parameters a discovery fits: a few base parameters and the candidate effects' own.

A `ModelSpace` is a subject, the effects switched on in it and the free parameters, each with
bounds. ``values`` (p,) map to the integrator's flat vectors (`vectors`) without building a
`Subject` on every evaluation, and to a `Subject` for the output file (`subject_at`).

Base parameters (refit so that a plain parameter error is not taken for a missing effect):
the two joints' viscosities (N m s/rad), a scale on each joint's passive elastic torque
(c1, c3, c5, c6 of Eq. 7), a scale on each muscle's strength (a0, a1, a2 of Eq. 3) and a scale
on each segment's inertia. Each candidate effect frees the parameters in `FREE_EFFECT_PARAMETERS`
(the others stay at their defaults); its "switches" are those whose null value turns it off.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from fesloop.leg import layout
from fesloop.leg.effects import EFFECTS, effect_arrays
from fesloop.leg.parameters import EffectConfig, Subject, parameter_vector

__all__ = ["FreeParameter", "ModelSpace", "FREE_EFFECT_PARAMETERS", "CANDIDATES"]

CANDIDATES = ("fatigue", "fatigue_reserve", "stretch_reflex", "passive_hysteresis", "joint_friction",
              "recruitment_nonlinearity")

# Which of an effect's parameters a fit frees. The rest keep the effect's default: the data of
# such trials barely determine them (the reflex loop's time constant and the smoothing
# velocities sit below the noise). Two forms of fatigue compete: Riener's fitness, which costs
# force from the first active second, and a reserve, which holds full force until it runs out.
FREE_EFFECT_PARAMETERS: dict[str, tuple[str, ...]] = {
    "fatigue": ("fatigue_rate", "recovery_time", "floor"),
    "fatigue_reserve": ("fatigue_rate", "recovery_time"),
    "stretch_reflex": ("gain", "threshold"),
    "passive_hysteresis": ("fraction",),
    "joint_friction": ("hip_torque", "knee_torque"),
    "recruitment_nonlinearity": ("weight", "midpoint", "slope"),
}


@dataclass(frozen=True)
class FreeParameter:
    """One fitted number. ``name`` is 'base.<...>' or '<effect>.<parameter>'; ``null`` the value
    at which an effect parameter switches its effect off (None: not a switch)."""

    name: str
    unit: str
    start: float
    lower: float
    upper: float
    null: float | None = None

    @property
    def effect(self) -> str | None:
        group = self.name.split(".", 1)[0]
        return None if group == "base" else group


def _base_parameters(subject: Subject) -> list[FreeParameter]:
    params = [FreeParameter(f"base.{joint}_viscosity", "N m s/rad", subject.passive.joint(joint).viscosity, 0.0, 5.0)
              for joint in layout.JOINTS]
    params += [FreeParameter(f"base.{joint}_passive_scale", "-", 1.0, 0.3, 3.0) for joint in layout.JOINTS]
    params += [FreeParameter(f"base.{muscle}_strength_scale", "-", 1.0, 0.3, 2.0) for muscle in layout.MUSCLES]
    params += [FreeParameter(f"base.{segment}_inertia_scale", "-", 1.0, 0.5, 2.0) for segment in ("thigh", "shank")]
    return params


def effect_parameters(name: str, start_fraction: float = 0.5) -> list[FreeParameter]:
    """The free parameters of candidate `name`; switches start at `start_fraction` of the way
    from null to default (a start exactly at the null gives the others no gradient)."""
    spec = EFFECTS[name]
    out = []
    for parameter_name in FREE_EFFECT_PARAMETERS[name]:
        parameter = spec.parameter(parameter_name)
        is_switch = parameter.null != parameter.default
        start = parameter.null + start_fraction * (parameter.default - parameter.null) if is_switch else parameter.default
        out.append(FreeParameter(f"{name}.{parameter_name}", parameter.unit, start, parameter.lower, parameter.upper,
                                 parameter.null if is_switch else None))
    return out


# where each base parameter acts in the flat parameter vector
_PASSIVE_BASE = {"hip": layout.P_PASSIVE_HIP, "knee": layout.P_PASSIVE_KNEE}
_ELASTIC_SCALED = (0, 2, 4, 5)  # c1, c3, c5, c6: the torque-sized coefficients of Eq. 7
_SEGMENT_BASE = {"thigh": layout.P_THIGH, "shank": layout.P_SHANK}


class ModelSpace:
    """A subject with effects switched on and the parameters a fit may move.

    subject: the model to start from (its own effects stay, at their values); effects: names
    of candidate effects to add; refit_base: free the base parameters too.
    """

    def __init__(self, subject: Subject, effects: tuple[str, ...] = (), *, refit_base: bool = True):
        for name in effects:
            if name not in FREE_EFFECT_PARAMETERS:
                raise KeyError(f"unknown candidate effect {name!r}; known: {', '.join(CANDIDATES)}")
        self.subject = subject
        self.effects = tuple(effects)
        with_effects = subject
        for name in self.effects:
            if with_effects.effect(name) is None:
                with_effects = with_effects.with_effect(EffectConfig(name))
        self._template = with_effects
        self.parameters: list[FreeParameter] = _base_parameters(subject) if refit_base else []
        for name in self.effects:
            self.parameters += effect_parameters(name)
        self._p0 = parameter_vector(with_effects)
        arrays = effect_arrays(with_effects)
        self.codes, self.par_offsets, self.state_offsets = arrays.codes, arrays.par_offsets, arrays.state_offsets
        self._epar0 = arrays.params
        self.rested_state = arrays.rested_state
        self._effect_index = {}
        for config, offset in zip(with_effects.effects, arrays.par_offsets):
            for k, parameter in enumerate(EFFECTS[config.name].parameters):
                self._effect_index[f"{config.name}.{parameter.name}"] = int(offset) + k

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def lower(self) -> np.ndarray:
        return np.array([p.lower for p in self.parameters])

    @property
    def upper(self) -> np.ndarray:
        return np.array([p.upper for p in self.parameters])

    @property
    def start(self) -> np.ndarray:
        return np.array([p.start for p in self.parameters])

    def index(self, name: str) -> int:
        return self.names.index(name)

    def switches(self, effect: str) -> list[int]:
        """Indices of `effect`'s switch parameters (their null turns the effect off)."""
        return [i for i, p in enumerate(self.parameters) if p.effect == effect and p.null is not None]

    def start_from(self, values: dict[str, float]) -> np.ndarray:
        """The start vector, with every parameter named in `values` (a previous fit) taken from it."""
        return np.array([values.get(p.name, p.start) for p in self.parameters])

    def null_values(self, effect: str, values: np.ndarray) -> np.ndarray:
        """`values` with `effect`'s switches at their null (the nested base model)."""
        out = np.array(values, dtype=float)
        for i in self.switches(effect):
            out[i] = self.parameters[i].null
        return out

    def vectors(self, values) -> tuple[np.ndarray, np.ndarray]:
        """(p, epar): the integrator's base and effect parameter vectors at `values`."""
        p = self._p0.copy()
        epar = self._epar0.copy()
        for parameter, value in zip(self.parameters, values):
            name = parameter.name
            if parameter.effect is not None:
                epar[self._effect_index[name]] = value
                continue
            key = name[len("base."):]
            if key.endswith("_viscosity"):
                p[_PASSIVE_BASE[key.split("_")[0]] + layout.PAS_VISCOSITY] = value
            elif key.endswith("_passive_scale"):
                base = _PASSIVE_BASE[key.split("_")[0]]
                for k in _ELASTIC_SCALED:
                    p[base + k] = self._p0[base + k] * value
            elif key.endswith("_strength_scale"):
                muscle = layout.MUSCLES.index(key[: -len("_strength_scale")])
                base = layout.P_MUSCLES + muscle * layout.MUS_COUNT + layout.MUS_A0
                p[base:base + 3] = self._p0[base:base + 3] * value
            elif key.endswith("_inertia_scale"):
                index = _SEGMENT_BASE[key.split("_")[0]] + layout.SEG_INERTIA
                p[index] = self._p0[index] * value
        return p, epar

    def subject_at(self, values) -> Subject:
        """The subject (a valid subject-file model) at `values`."""
        subject = self._template
        values = dict(zip(self.names, (float(v) for v in values)))
        passive = subject.passive
        for joint in layout.JOINTS:
            old = passive.joint(joint)
            scale = values.get(f"base.{joint}_passive_scale", 1.0)
            stiffness = tuple(c * scale if k in _ELASTIC_SCALED else c for k, c in enumerate(old.stiffness))
            new = dataclasses.replace(old, stiffness=stiffness,
                                      viscosity=values.get(f"base.{joint}_viscosity", old.viscosity))
            passive = dataclasses.replace(passive, **{joint: new})
        muscles = subject.muscles
        for name in layout.MUSCLES:
            old = muscles.muscle(name)
            scale = values.get(f"base.{name}_strength_scale", 1.0)
            muscles = dataclasses.replace(muscles, **{name: dataclasses.replace(
                old, torque_angle=tuple(a * scale for a in old.torque_angle))})
        segments = {}
        for name in ("thigh", "shank"):
            old = getattr(subject, name)
            segments[name] = dataclasses.replace(old, inertia=old.inertia * values.get(f"base.{name}_inertia_scale", 1.0))
        effects = []
        for config in subject.effects:
            # every parameter written out, so the model file says what it assumes
            params = tuple((parameter.name, values.get(f"{config.name}.{parameter.name}",
                                                       config.value(parameter.name, parameter.default)))
                           for parameter in EFFECTS[config.name].parameters)
            effects.append(EffectConfig(config.name, params))
        return dataclasses.replace(subject, passive=passive, muscles=muscles, effects=tuple(effects), **segments)
