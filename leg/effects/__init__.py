"""Effects the base model lacks, switched on from the subject file as ``[effects.<name>]``.

Each effect declares its parameters and states (`EffectSpec`) and plugs into the integrator
through the hooks of `fesloop.leg.effects.hooks`; the core equations are never edited.
`effect_arrays` packs a subject's enabled effects for the compiled integrator, and after them its
free terms (`fesloop.leg.terms`: one entry each, no states).
"""

from __future__ import annotations

import numpy as np

from fesloop.leg import terms as free_terms
from fesloop.leg.effects import (fatigue, fatigue_reserve, joint_friction, passive_hysteresis,
                                  recruitment_nonlinearity, stretch_reflex)
from fesloop.leg.effects.spec import EffectParameter, EffectSpec

__all__ = ["EFFECTS", "EffectParameter", "EffectSpec", "EffectArrays", "effect_arrays", "spec"]

EFFECTS: dict[str, EffectSpec] = {module.SPEC.name: module.SPEC for module in (
    joint_friction, fatigue, fatigue_reserve, stretch_reflex, passive_hysteresis, recruitment_nonlinearity)}


def spec(name: str) -> EffectSpec:
    try:
        return EFFECTS[name]
    except KeyError:
        raise KeyError(f"unknown effect {name!r}; known effects: {', '.join(sorted(EFFECTS))}") from None


class EffectArrays:
    """A subject's enabled effects as the integrator's arrays.

    codes, par_offsets, state_offsets: int64 per effect; params: float64, all effects'
    parameters in order; rested_state: the effect states' rested values; n_states: count.
    """

    def __init__(self, effects, state_base: int, terms=()):
        codes, par_offsets, state_offsets, params, rested, names = [], [], [], [], [], []
        offset = state_base
        for config in effects:
            effect_spec = spec(config.name)
            codes.append(effect_spec.code)
            par_offsets.append(len(params))
            state_offsets.append(offset)
            params.extend(config.value(p.name, p.default) for p in effect_spec.parameters)
            rested.extend(effect_spec.rested_state)
            names.extend(f"{effect_spec.name}.{s}" for s in effect_spec.state_names)
            offset += effect_spec.n_states
        for term in terms:
            codes.append(free_terms.CODE)
            par_offsets.append(len(params))
            state_offsets.append(offset)
            params.extend(free_terms.term_parameters(term))
        self.codes = np.array(codes, dtype=np.int64)
        self.par_offsets = np.array(par_offsets, dtype=np.int64)
        self.state_offsets = np.array(state_offsets, dtype=np.int64)
        self.params = np.array(params, dtype=np.float64)
        self.rested_state = np.array(rested, dtype=np.float64)
        self.state_names = tuple(names)
        self.n_states = offset - state_base


def effect_arrays(subject) -> EffectArrays:
    from fesloop.leg.layout import STATE_BASE

    return EffectArrays(subject.effects, STATE_BASE, subject.terms)
