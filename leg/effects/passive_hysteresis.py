"""Hysteresis of the passive stiffness: more passive torque while a joint is stretched than
while it is released (the paper's pull tests).

On top of Eq. 7 each joint's elastic torque tau_el = c1 e^(c2 th) - c3 e^(c4 th) + c5 + c6 th
gains fraction * |tau_el| * z in the resisting sense: moving against the elastic torque
(stretching) it resists more, moving with it (release) it helps less. The direction z is either
rate-dependent, z = tanh(th_dot / smoothing_velocity) (memory_angle = 0), or rate-independent,
a Dahl memory state per joint, dz/dt = (th_dot - |th_dot| z) / memory_angle (memory_angle > 0;
z turns over within about memory_angle of a reversal, whatever the speed). fraction
dimensionless, smoothing_velocity rad/s, memory_angle rad. Null: fraction = 0.
"""

import math

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.equations import joint_passive_torque
from fesloop.leg.layout import X_HIP_ANGLE, X_HIP_VELOCITY, X_KNEE_ANGLE, X_KNEE_VELOCITY

CODE = 4
# the memory state's rate |th_dot| / memory_angle must stay within RK4's reach at the
# integrator's 2.5 ms step at the leg's ~5 rad/s: a smaller memory angle is taken as this
_MIN_MEMORY_ANGLE = 0.01
SPEC = EffectSpec(
    name="passive_hysteresis",
    code=CODE,
    doc="passive elastic torque larger while a joint is stretched than when it is released",
    parameters=(
        EffectParameter("fraction", 0.3, 0.0, 0.0, 1.0, "-", "extra elastic torque while stretching, of |tau_el|"),
        EffectParameter("smoothing_velocity", 0.05, 0.05, 0.005, 1.0, "rad/s",
                        "velocity over which the direction is smoothed (rate-dependent form)"),
        EffectParameter("memory_angle", 0.0, 0.0, 0.0, 0.5, "rad",
                        "angle over which the direction turns over after a reversal (0: the rate-dependent form)"),
    ),
    state_names=("hysteresis_hip", "hysteresis_knee"),
    rested_state=(0.0, 0.0),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def torque(epar, po, x, so, p):
    fraction, smoothing, memory = epar[po], epar[po + 1], epar[po + 2]
    if memory > 0.0:
        hip_direction, knee_direction = x[so], x[so + 1]
    else:
        hip_direction = math.tanh(x[X_HIP_VELOCITY] / smoothing)
        knee_direction = math.tanh(x[X_KNEE_VELOCITY] / smoothing)
    # tau_el: Eq. 7 at zero velocity
    hip = abs(joint_passive_torque(p, 0, x[X_HIP_ANGLE], 0.0)) * hip_direction
    knee = abs(joint_passive_torque(p, 1, x[X_KNEE_ANGLE], 0.0)) * knee_direction
    return -fraction * hip, -fraction * knee  # flexion direction: opposes the motion


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def rate(epar, po, x, so, activation, dx):
    memory = epar[po + 2]
    if memory <= 0.0:
        return  # the rate-dependent form: the states stay at 0
    memory = max(memory, _MIN_MEMORY_ANGLE)
    hip_velocity, knee_velocity = x[X_HIP_VELOCITY], x[X_KNEE_VELOCITY]
    dx[so] = (hip_velocity - abs(hip_velocity) * x[so]) / memory
    dx[so + 1] = (knee_velocity - abs(knee_velocity) * x[so + 1]) / memory
