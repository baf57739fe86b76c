"""Hysteresis of the passive stiffness: more passive torque while a joint is stretched than
while it is released (the paper's pull tests).

On top of Eq. 7 each joint's elastic torque tau_el = c1 e^(c2 th) - c3 e^(c4 th) + c5 + c6 th
gains fraction * |tau_el| * tanh(th_dot / smoothing_velocity) in the resisting sense: moving
against the elastic torque (stretching) it resists more, moving with it (release) it helps
less. fraction dimensionless, smoothing_velocity rad/s. Null: fraction = 0.
"""

import math

import numba

from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.equations import joint_passive_torque
from fesloop.leg.layout import X_HIP_ANGLE, X_HIP_VELOCITY, X_KNEE_ANGLE, X_KNEE_VELOCITY

CODE = 4
SPEC = EffectSpec(
    name="passive_hysteresis",
    code=CODE,
    doc="passive elastic torque larger while a joint is stretched than when it is released",
    parameters=(
        EffectParameter("fraction", 0.3, 0.0, 0.0, 1.0, "-", "extra elastic torque while stretching, of |tau_el|"),
        EffectParameter("smoothing_velocity", 0.05, 0.05, 0.005, 1.0, "rad/s",
                        "velocity over which the direction is smoothed"),
    ),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def torque(epar, po, x, so, p):
    fraction, smoothing = epar[po], epar[po + 1]
    # tau_el: Eq. 7 at zero velocity
    hip = abs(joint_passive_torque(p, 0, x[X_HIP_ANGLE], 0.0)) * math.tanh(x[X_HIP_VELOCITY] / smoothing)
    knee = abs(joint_passive_torque(p, 1, x[X_KNEE_ANGLE], 0.0)) * math.tanh(x[X_KNEE_VELOCITY] / smoothing)
    return -fraction * hip, -fraction * knee  # flexion direction: opposes the motion
