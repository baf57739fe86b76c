"""What an effect declares: its parameters (with bounds and the null value that recovers the
base model) and its states (with their rested values).

An effect changes the leg through four hooks, each a compiled function in the effect's own
module, called by `fesloop.leg.effects.hooks`:

- ``level(epar, po, m, u) -> u``: the stimulation level of muscle m before the activation
  dynamics (a recruitment curve);
- ``gain(epar, po, x, so, m, a) -> factor``: a factor on the active torque of muscle m at
  activation a (fatigue);
- ``torque(epar, po, x, so[, p]) -> (hip, knee)``: torques it adds, N m, in the FLEXION
  direction at both joints (p, the base parameter vector, for effects that scale a base term);
- ``rate(epar, po, x, so, activation, dx)``: writes the time derivatives of the effect's own
  states x[so:so+n] into dx[so:so+n].

``epar`` is the flat effect-parameter vector, ``po`` this effect's offset in it, ``x`` the
full state (layout in `fesloop.leg.layout`), ``so`` the offset of this effect's states.
The hooks run inside the integrator's kernel, compiled without numba's runtime: they must not
allocate (no arrays, copies or slice assignments); scalars and writes into dx are fine.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["EffectParameter", "EffectSpec"]


@dataclass(frozen=True)
class EffectParameter:
    """One bounded parameter. ``null`` is the value at which the effect does nothing."""

    name: str
    default: float
    null: float
    lower: float
    upper: float
    unit: str
    doc: str


@dataclass(frozen=True)
class EffectSpec:
    name: str
    code: int
    doc: str
    parameters: tuple[EffectParameter, ...]
    state_names: tuple[str, ...] = ()
    rested_state: tuple[float, ...] = ()

    def parameter(self, name: str) -> EffectParameter:
        for parameter in self.parameters:
            if parameter.name == name:
                return parameter
        raise KeyError(name)

    @property
    def n_states(self) -> int:
        return len(self.state_names)
