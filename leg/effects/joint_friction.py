"""Joint friction: a Coulomb-like torque opposing motion, with a smoothed sign; optionally a
Stribeck peak (more friction to break away than to keep sliding) and a different level when the
joint extends than when it flexes.

tau = -F_j d(v) (1 + (s - 1) exp(-(v / v_st)^2)) tanh(v / v_s) at joint j (flexion direction),
v = theta_dot_j, d(v) = 1 flexing (v >= 0), e extending (v < 0). F in N m, v_s and v_st in
rad/s, s (static_ratio, the breakaway torque over the sliding one) and e (extension_ratio)
dimensionless. s = e = 1 is plain smoothed Coulomb friction. Null: F_hip = F_knee = 0.
"""

import math

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.layout import X_HIP_VELOCITY, X_KNEE_VELOCITY

CODE = 1
SPEC = EffectSpec(
    name="joint_friction",
    code=CODE,
    doc="Coulomb-like joint friction opposing motion (smoothed sign), with an optional Stribeck peak "
        "and a direction asymmetry",
    parameters=(
        EffectParameter("hip_torque", 0.5, 0.0, 0.0, 10.0, "N m", "friction torque at the hip"),
        EffectParameter("knee_torque", 0.3, 0.0, 0.0, 10.0, "N m", "friction torque at the knee"),
        EffectParameter("smoothing_velocity", 0.05, 0.05, 0.005, 1.0, "rad/s",
                        "velocity over which the sign is smoothed"),
        EffectParameter("static_ratio", 1.0, 1.0, 0.5, 5.0, "-",
                        "breakaway (static) torque over the sliding torque; 1: no Stribeck peak"),
        EffectParameter("stribeck_velocity", 0.3, 0.3, 0.01, 2.0, "rad/s",
                        "velocity over which the breakaway torque falls to the sliding one"),
        EffectParameter("extension_ratio", 1.0, 1.0, 0.2, 5.0, "-",
                        "friction while the joint extends over friction while it flexes"),
    ),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _friction(level, velocity, smoothing, static_ratio, stribeck_velocity, extension_ratio):
    """The friction torque at one joint, flexion direction, N m."""
    if velocity < 0.0:
        level *= extension_ratio
    if static_ratio != 1.0:  # 1: the plain form, bit for bit
        ratio = velocity / stribeck_velocity
        level *= 1.0 + (static_ratio - 1.0) * math.exp(-ratio * ratio)
    return -level * math.tanh(velocity / smoothing)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def torque(epar, po, x, so):
    smoothing, static_ratio, stribeck_velocity, extension_ratio = epar[po + 2], epar[po + 3], epar[po + 4], epar[po + 5]
    return (_friction(epar[po], x[X_HIP_VELOCITY], smoothing, static_ratio, stribeck_velocity, extension_ratio),
            _friction(epar[po + 1], x[X_KNEE_VELOCITY], smoothing, static_ratio, stribeck_velocity, extension_ratio))
