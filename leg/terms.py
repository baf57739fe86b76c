"""Free terms: a torque at one joint, a coefficient times one feature of the simulated state, from
the subject file's ``[[terms]]`` (what ``fesloop discover`` writes when a term it proposed from
the data passes the held-out test and no catalogue effect explains the residual).

tau_j = c f(x) at joint j (hip or knee), in the joint's FLEXION direction, N m; c in N m per
feature unit. The features (`FEATURES`), of joint j's own state as the integrator simulates it:

- bias 1; angle theta_j (rad); velocity omega_j (rad/s);
- direction tanh(omega_j / 0.05 rad/s) (the catalogue friction's smoothed sign);
- velocity_squared omega_j |omega_j| (rad^2/s^2);
- flexor_activation, extensor_activation: A of the joint's muscles (clipped at 0, as Eq. 1).

The sparse regression of discover (`fesloop.analysis.discover.term.FEATURES`) has these and
more that have no form here: the activations times the time since a trial's start (a trial's
clock is not a property of the leg) and the delayed stimulation levels (the kernel's torque hook
sees the state, not the level each muscle holds; and a level term is a muscle's torque by
another name). A subject file naming one of those is refused.

The torque runs inside the integrator's kernel (`fesloop.leg.effects.hooks.torque`, one entry
of the effects' arrays per term: code `CODE`, parameters joint, feature, coefficient).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from fesloop.leg.compile_cache import numba
from fesloop.leg.layout import (X_ACTIVATION, X_HIP_ANGLE, X_HIP_VELOCITY, X_KNEE_ANGLE,
                                X_KNEE_VELOCITY)

__all__ = ["FEATURES", "FEATURE_NAMES", "FreeTerm", "CODE", "coefficient_unit", "feature_unit", "term_parameters"]

CODE = 100  # past the effects' codes (1..6)

SIGN_VELOCITY = 0.05
"""rad/s: the direction feature's smoothing, as the catalogue friction's default."""

# name, unit, symbol (with {j} for the joint); the kernel's feature index is the position here
FEATURES = (
    ("bias", "1", "1"),
    ("angle", "rad", "theta_{j}"),
    ("velocity", "rad/s", "omega_{j}"),
    ("direction", "1", "tanh(omega_{j} / 0.05 rad/s)"),
    ("velocity_squared", "rad^2/s^2", "omega_{j} |omega_{j}|"),
    ("flexor_activation", "1", "A_{j}_flexor"),
    ("extensor_activation", "1", "A_{j}_extensor"),
)
FEATURE_NAMES = tuple(name for name, _, _ in FEATURES)
_JOINTS = ("hip", "knee")


@dataclass(frozen=True)
class FreeTerm:
    """``[[terms]]`` of a subject file: joint ("hip" or "knee"), feature (a `FEATURES` name),
    coefficient (N m per feature unit, flexion direction)."""

    joint: str
    feature: str
    coefficient: float

    def __post_init__(self):
        if self.joint not in _JOINTS:
            raise ValueError(f"free term: joint {self.joint!r}, expected one of {', '.join(_JOINTS)}")
        if self.feature not in FEATURE_NAMES:
            raise ValueError(f"free term: feature {self.feature!r}, expected one of {', '.join(FEATURE_NAMES)}")


def coefficient_unit(unit: str) -> str:
    """The unit of a coefficient on a feature of unit `unit`: 'N m', 'N m/rad', 'N m/(rad^2/s^2)'."""
    return "N m" if unit == "1" else f"N m/({unit})" if any(c in unit for c in " ^/") else f"N m/{unit}"


def feature_unit(feature: str) -> str:
    return next(u for name, u, _ in FEATURES if name == feature)


def term_parameters(term: FreeTerm) -> tuple[float, float, float]:
    """The kernel's parameters of a term: joint index, feature index, coefficient."""
    return float(_JOINTS.index(term.joint)), float(FEATURE_NAMES.index(term.feature)), float(term.coefficient)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def torque(epar, po, x):
    """(hip, knee) torque of the term at epar[po:po + 3], flexion direction, N m."""
    on_hip = epar[po] == 0.0
    feature = int(epar[po + 1])
    angle = x[X_HIP_ANGLE] if on_hip else x[X_KNEE_ANGLE]
    velocity = x[X_HIP_VELOCITY] if on_hip else x[X_KNEE_VELOCITY]
    flexor = X_ACTIVATION if on_hip else X_ACTIVATION + 2  # MUSCLES: hip flexor, extensor, knee's
    if feature == 0:
        value = 1.0
    elif feature == 1:
        value = angle
    elif feature == 2:
        value = velocity
    elif feature == 3:
        value = math.tanh(velocity / SIGN_VELOCITY)
    elif feature == 4:
        value = velocity * abs(velocity)
    else:
        a = x[flexor + feature - 5]  # 5: the flexor's activation, 6: the extensor's
        value = a if a > 0.0 else 0.0
    tau = epar[po + 2] * value
    if on_hip:
        return tau, 0.0
    return 0.0, tau
