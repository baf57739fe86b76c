"""The parameters a discovery fits: a few base parameters and the candidate effects' own.

A `ModelSpace` is a subject, the effects switched on in it and the free parameters, each with
bounds. ``values`` (p,) map to the integrator's flat vectors (`vectors`) without building a
`Subject` on every evaluation, and to a `Subject` for the output file (`subject_at`), both
through one `fesloop.leg.parameters.ParameterSpace` of the subject parameters they set.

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

from fesloop.analysis.discover.prior import base_prior_sd
from fesloop.leg.effects import EFFECTS
from fesloop.leg.parameters import JOINTS, MUSCLES, EffectConfig, ParameterSpace, Subject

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
    at which an effect parameter switches its effect off (None: not a switch); ``sets`` the
    subject parameters (`fesloop.leg.parameters` names) it sets, to its value or, when
    ``scales``, to their starting values times it."""

    name: str
    unit: str
    start: float
    lower: float
    upper: float
    null: float | None = None
    sets: tuple[str, ...] = ()
    scales: bool = False
    prior_sd: float | None = None
    """A base parameter's prior: Gaussian about ``start`` with this SD (`prior.base_prior_sd`);
    None for an effect's parameter (free within its bounds)."""

    @property
    def effect(self) -> str | None:
        group = self.name.split(".", 1)[0]
        return None if group == "base" else group


# c1, c3, c5, c6: the torque-sized coefficients of Eq. 7, which a passive scale multiplies
_ELASTIC_SCALED = ("c1", "c3", "c5", "c6")


def _base_parameters(subject: Subject) -> list[FreeParameter]:
    params = [FreeParameter(f"base.{joint}_viscosity", "N m s/rad", subject.passive.joint(joint).viscosity, 0.0, 5.0,
                            sets=(f"passive.{joint}.viscosity",)) for joint in JOINTS]
    params += [FreeParameter(f"base.{joint}_passive_scale", "-", 1.0, 0.3, 3.0,
                             sets=tuple(f"passive.{joint}.{c}" for c in _ELASTIC_SCALED), scales=True)
               for joint in JOINTS]
    params += [FreeParameter(f"base.{muscle}_strength_scale", "-", 1.0, 0.3, 2.0,
                             sets=tuple(f"muscles.{muscle}.{a}" for a in ("a0", "a1", "a2")), scales=True)
               for muscle in MUSCLES]
    params += [FreeParameter(f"base.{segment}_inertia_scale", "-", 1.0, 0.5, 2.0, sets=(f"{segment}.inertia",),
                             scales=True) for segment in ("thigh", "shank")]
    return [dataclasses.replace(p, prior_sd=base_prior_sd(subject, p.name, p.sets, p.scales, p.start))
            for p in params]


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
                                 parameter.null if is_switch else None, sets=(f"effects.{name}.{parameter_name}",)))
    return out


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
        # every subject parameter a free parameter sets, and which one sets it
        self._subject_space = ParameterSpace(name for parameter in self.parameters for name in parameter.sets)
        self._owner = np.array([i for i, parameter in enumerate(self.parameters) for _ in parameter.sets],
                               dtype=np.int64)
        self._scaled = np.array([parameter.scales for parameter in self.parameters for _ in parameter.sets], dtype=bool)
        self._at_start = self._subject_space.vector(with_effects)
        self._pack = self._subject_space.packer(with_effects)
        arrays = self._pack.arrays
        self.codes, self.par_offsets, self.state_offsets = arrays.codes, arrays.par_offsets, arrays.state_offsets
        self.rested_state = arrays.rested_state

    @property
    def has_base(self) -> bool:
        """Whether the base parameters are free (refit_base)."""
        return any(p.name.startswith("base.") for p in self.parameters)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @property
    def lower(self) -> np.ndarray:
        return np.array([p.lower for p in self.parameters])

    @property
    def prior(self) -> tuple[np.ndarray, np.ndarray]:
        """(indices, SDs) of the parameters with a prior (the base ones; about their start)."""
        index = [i for i, p in enumerate(self.parameters) if p.prior_sd is not None]
        return np.array(index, dtype=np.int64), np.array([self.parameters[i].prior_sd for i in index])

    def torques(self, values, trial) -> np.ndarray:
        """The external torques (n, 2) (hip flexion, knee extension), N m, a simulation of
        `trial` at `values` is driven by: the trial's own (a proposed term adds to them)."""
        return trial.torques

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

    def _subject_values(self, values) -> np.ndarray:
        """The values of the subject parameters that `values` (of the free parameters) set."""
        mine = np.asarray(values, dtype=float)[self._owner]
        return np.where(self._scaled, self._at_start * mine, mine)

    def vectors(self, values) -> tuple[np.ndarray, np.ndarray]:
        """(p, epar): the integrator's base and effect parameter vectors at `values`."""
        return self._pack(self._subject_values(values))

    def subject_at(self, values) -> Subject:
        """The subject (a valid subject-file model) at `values`."""
        subject = self._subject_space.with_vector(self._template, self._subject_values(values))
        # every effect parameter written out, so the model file says what it assumes
        effects = tuple(EffectConfig(config.name, tuple((parameter.name, config.value(parameter.name, parameter.default))
                                                        for parameter in EFFECTS[config.name].parameters))
                        for config in subject.effects)
        return dataclasses.replace(subject, effects=effects)
