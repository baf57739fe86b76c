"""What the subject's identification allows the base refit: a Gaussian prior per base parameter,
and the base parameters a refit drove far outside it.

A base parameter of a discovery (`space`) either sets one subject parameter (a viscosity) or
scales several (a joint's elastic c1, c3, c5, c6; a muscle's a0, a1, a2; a segment's inertia).
Its prior SD comes from the subject file's ``[uncertainty]`` table (standard errors, as
``fesloop fit`` estimates them):
- a value: its standard error;
- a scale s on values c_i with errors e_i: each identified c_i says s = 1 within e_i / |c_i|;
  together 1 / sqrt(sum (c_i / e_i)^2) (the product of their Gaussians);
where the subject carries none for a parameter (no coefficient of it identified), the default
relative SD of `DEFAULT_RELATIVE_SD`: the spread of the literature ranges the shipped default
subject was taken from (viscosity: knee pendulum tests 0.1-0.6 N m s/rad about 0.3; strength:
stimulated paraplegic knee torque 20-50 N m about 30).

The prior is a penalty, not a bound (`fit.fit_space`): a base parameter can still leave it when
the data insist. One that ends more than `VIOLATION_Z` prior SDs from its start is reported
(`violations`) as the evidence of a missing effect whose signature it mimics (`MIMICS`): a
viscosity absorbs velocity-dependent torques, a passive stiffness a hysteresis, a strength a
fatigue or a recruitment curve.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DEFAULT_RELATIVE_SD", "VIOLATION_Z", "MIMICS", "base_prior_sd", "violations"]

DEFAULT_RELATIVE_SD = {"viscosity": 0.5, "passive_scale": 0.3, "strength_scale": 0.3, "inertia_scale": 0.2}
"""Prior SD of a base parameter the subject file gives no uncertainty for, relative to its value
(a scale's value is 1)."""

VIOLATION_Z = 3.0
"""Prior SDs from the start beyond which a refitted base parameter is reported (two-sided 0.3 %
under its prior)."""

MIMICS = {
    "viscosity": ("velocity-dependent torque", ("joint_friction", "stretch_reflex", "passive_hysteresis")),
    "passive_scale": ("angle-dependent or path-dependent passive torque", ("passive_hysteresis",)),
    "strength_scale": ("a loss or a bend of muscle force", ("fatigue", "fatigue_reserve",
                                                              "recruitment_nonlinearity")),
    "inertia_scale": ("an acceleration-dependent torque or a timing error (a delay, a lag)", ()),
}
"""Kind of base parameter -> (the signature it can absorb, the catalogue effects with it)."""


def _kind(name: str) -> str:
    """'base.knee_viscosity' -> 'viscosity', 'base.hip_flexor_strength_scale' -> 'strength_scale'."""
    return next(kind for kind in DEFAULT_RELATIVE_SD if name.endswith(kind))


def base_prior_sd(subject, name: str, sets: tuple[str, ...], scales: bool, start: float) -> float:
    """The prior SD of base parameter `name` (see the module), in its own unit."""
    if scales:
        values = dict(zip(sets, _values(subject, sets)))
        information = 0.0
        for key in sets:
            error = subject.standard_error(key)
            if error is not None and values[key] != 0.0:
                information += (values[key] / error) ** 2
        if information > 0.0:
            return 1.0 / math.sqrt(information)
        return DEFAULT_RELATIVE_SD[_kind(name)]
    error = subject.standard_error(sets[0])
    if error is not None:
        return float(error)
    return DEFAULT_RELATIVE_SD[_kind(name)] * max(abs(start), 1e-3)


def _values(subject, names) -> np.ndarray:
    from fesloop.leg.parameters import ParameterSpace

    return ParameterSpace(names).vector(subject)


def violations(space, values, *, z_limit: float = VIOLATION_Z) -> list[dict]:
    """The base parameters of `space` at `values` beyond `z_limit` prior SDs from their start,
    each with its z, what it mimics and the catalogue effects with that signature."""
    out = []
    for parameter, value in zip(space.parameters, values):
        if parameter.prior_sd is None:
            continue
        z = (float(value) - parameter.start) / parameter.prior_sd
        if abs(z) > z_limit:
            signature, effects = MIMICS[_kind(parameter.name)]
            out.append({"parameter": parameter.name, "start": parameter.start, "value": float(value),
                        "prior_sd": parameter.prior_sd, "unit": parameter.unit, "z": z,
                        "ratio_to_start": float(value) / parameter.start if parameter.start else None,
                        "mimics": signature, "effects": list(effects)})
    return out
