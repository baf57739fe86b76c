"""The paper's equations as pure, compiled scalar functions (Eq. 1-7).

Conventions: ``docs/MODEL.md``. Every angle is a joint's flexion angle in rad, every velocity its
flexion velocity in rad/s, every torque in N m. These are the only implementations of the
equations: the integrator, the inverse dynamics of the feedforward controller and the
identification fits all call them. They are numba-compiled and callable from Python too.
"""

from __future__ import annotations

import math

from fesloop.leg.compile_cache import numba
from fesloop.leg.layout import (MUS_A0, MUS_A1, MUS_A2, MUS_B1, MUS_B2, MUS_COUNT, MUS_NATURAL_FREQUENCY,
                                P_GRAVITY, P_MUSCLES, P_PASSIVE_HIP, P_PASSIVE_KNEE, P_SHANK, P_THIGH,
                                PAS_VISCOSITY, SEG_COM, SEG_INERTIA, SEG_LENGTH, SEG_MASS)

__all__ = [
    "torque_angle",
    "torque_velocity",
    "muscle_torque",
    "passive_torque",
    "joint_passive_torque",
    "muscle_torque_of",
    "muscle_natural_frequency",
    "mass_matrix",
    "bias_terms",
    "accelerations",
    "joint_torques",
    "activation_after",
]

# inline="always": numba otherwise reference-counts every array argument of every call,
# which cost the integrator 5x
_jit = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def torque_angle(a0: float, a1: float, a2: float, angle: float) -> float:
    """Eq. 3: f = max(a0 + a1 theta + a2 theta^2, 0), N m; angle in rad."""
    value = a0 + angle * (a1 + a2 * angle)
    return value if value > 0.0 else 0.0


@_jit
def torque_velocity(b1: float, b2: float, velocity: float) -> float:
    """Eq. 4: g = clip(1 + b1 omega, 0, b2), dimensionless; velocity in rad/s (flexion)."""
    value = 1.0 + b1 * velocity
    if value >= b2:
        return b2
    if value <= 0.0:
        return 0.0
    return value


@_jit
def muscle_torque(activation: float, a0: float, a1: float, a2: float, b1: float, b2: float,
                  angle: float, velocity: float) -> float:
    """Eq. 1: tau = A f(theta) g(omega) >= 0, N m, for activation A >= 0."""
    return activation * torque_angle(a0, a1, a2, angle) * torque_velocity(b1, b2, velocity)


@_jit
def passive_torque(c1: float, c2: float, c3: float, c4: float, c5: float, c6: float,
                   viscosity: float, angle: float, velocity: float) -> float:
    """Eq. 7: tau_p = c1 e^(c2 theta) - c3 e^(c4 theta) + c5 + c6 theta + K theta_dot, N m.

    Positive tau_p resists flexion; Eq. 6 carries each joint's sign.
    """
    return (c1 * math.exp(c2 * angle) - c3 * math.exp(c4 * angle) + c5 + c6 * angle
            + viscosity * velocity)


@_jit
def joint_passive_torque(p, joint: int, angle: float, velocity: float) -> float:
    """Eq. 7 of joint 0 (hip) or 1 (knee) with the parameter vector p's coefficients, N m."""
    base = P_PASSIVE_HIP if joint == 0 else P_PASSIVE_KNEE
    return passive_torque(p[base], p[base + 1], p[base + 2], p[base + 3], p[base + 4], p[base + 5],
                          p[base + PAS_VISCOSITY], angle, velocity)


@_jit
def muscle_torque_of(p, muscle: int, activation: float, angle: float, velocity: float) -> float:
    """Eq. 1 for muscle `muscle` (MUSCLES order) with the parameter vector p's Eq. 3, 4
    coefficients, N m, at the flexion angle (rad) and velocity (rad/s) of the joint it crosses;
    activation 1 gives f(theta) g(omega), the torque per unit activation."""
    base = P_MUSCLES + muscle * MUS_COUNT
    return muscle_torque(activation, p[base + MUS_A0], p[base + MUS_A1], p[base + MUS_A2], p[base + MUS_B1],
                         p[base + MUS_B2], angle, velocity)


@_jit
def muscle_natural_frequency(p, muscle: int) -> float:
    """omega_p of muscle `muscle` (MUSCLES order; Eq. 2) in the parameter vector p, rad/s."""
    return p[P_MUSCLES + muscle * MUS_COUNT + MUS_NATURAL_FREQUENCY]


@_jit
def _mass_matrix(p, cos_knee: float, sin_knee: float):
    m_t, l_t = p[P_THIGH + SEG_MASS], p[P_THIGH + SEG_LENGTH]
    d_t, j_t = p[P_THIGH + SEG_COM], p[P_THIGH + SEG_INERTIA]
    m_s, d_s, j_s = p[P_SHANK + SEG_MASS], p[P_SHANK + SEG_COM], p[P_SHANK + SEG_INERTIA]
    m11 = m_t * d_t * d_t + j_t + m_s * (l_t * l_t + d_s * d_s + 2.0 * l_t * d_s * cos_knee) + j_s
    m12 = m_s * (d_s * d_s + l_t * d_s * cos_knee) + j_s
    m22 = m_s * d_s * d_s + j_s
    h = m_s * l_t * d_s * sin_knee
    return m11, m12, m22, h


@_jit
def _bias_terms(p, sin_hip: float, cos_hip: float, sin_knee: float, cos_knee: float,
                hip_velocity: float, knee_velocity: float):
    g = p[P_GRAVITY]
    m_t, l_t, d_t = p[P_THIGH + SEG_MASS], p[P_THIGH + SEG_LENGTH], p[P_THIGH + SEG_COM]
    m_s, d_s = p[P_SHANK + SEG_MASS], p[P_SHANK + SEG_COM]
    h = m_s * l_t * d_s * sin_knee
    # sin(hip - knee) from the joints' sines and cosines: sin and cos of one angle compile to
    # one sincos call, so a state costs two calls instead of three (5% of a RK4 step)
    shank_sin = sin_hip * cos_knee - cos_hip * sin_knee
    g1 = m_t * g * d_t * sin_hip + m_s * g * (l_t * sin_hip + d_s * shank_sin)
    g2 = m_s * g * d_s * shank_sin
    b_t = -2.0 * h * hip_velocity * knee_velocity + h * knee_velocity * knee_velocity + g1
    b_s = -h * hip_velocity * hip_velocity + g2
    return b_t, b_s


@_jit
def mass_matrix(p, knee_angle: float):
    """Eq. 5 inertia terms (M11, M12, M22, h) at the knee flexion angle, kg m^2.

    ``p`` is the parameter vector of `fesloop.leg.layout`.
    """
    return _mass_matrix(p, math.cos(knee_angle), math.sin(knee_angle))


@_jit
def bias_terms(p, hip_angle: float, knee_angle: float, hip_velocity: float, knee_velocity: float):
    """The velocity and gravity terms of Eq. 5 for (hip, knee): N m.

    Returns (b_T, b_S) with M_T = M11 hip_acc - M12 knee_acc + b_T and
    M_S = M12 hip_acc - M22 knee_acc + b_S.
    """
    return _bias_terms(p, math.sin(hip_angle), math.cos(hip_angle), math.sin(knee_angle),
                       math.cos(knee_angle), hip_velocity, knee_velocity)


@_jit
def accelerations(p, hip_angle: float, knee_angle: float, hip_velocity: float, knee_velocity: float,
                  hip_torque: float, knee_torque: float):
    """Forward dynamics (Eq. 5 solved): joint flexion accelerations, rad/s^2.

    hip_torque is M_T (flexion direction), knee_torque is M_S (EXTENSION direction), N m.
    """
    sin_hip, cos_hip = math.sin(hip_angle), math.cos(hip_angle)
    sin_knee, cos_knee = math.sin(knee_angle), math.cos(knee_angle)
    m11, m12, m22, _ = _mass_matrix(p, cos_knee, sin_knee)
    b_t, b_s = _bias_terms(p, sin_hip, cos_hip, sin_knee, cos_knee, hip_velocity, knee_velocity)
    r_t = hip_torque - b_t
    r_s = knee_torque - b_s
    # [[m11, -m12], [m12, -m22]] @ [hip_acc, knee_acc] = [r_t, r_s]
    det = -m11 * m22 + m12 * m12
    hip_acc = (-m22 * r_t + m12 * r_s) / det
    knee_acc = (-m12 * r_t + m11 * r_s) / det
    return hip_acc, knee_acc


@_jit
def joint_torques(p, hip_angle: float, knee_angle: float, hip_velocity: float, knee_velocity: float,
                  hip_acceleration: float, knee_acceleration: float):
    """Inverse dynamics (Eq. 5): the net torques (M_T flexion, M_S extension), N m, that
    produce the given flexion accelerations (rad/s^2) at the given state."""
    m11, m12, m22, _ = mass_matrix(p, knee_angle)
    b_t, b_s = bias_terms(p, hip_angle, knee_angle, hip_velocity, knee_velocity)
    return (m11 * hip_acceleration - m12 * knee_acceleration + b_t,
            m12 * hip_acceleration - m22 * knee_acceleration + b_s)


@_jit
def activation_after(activation: float, rate: float, level: float, natural_frequency: float,
                     duration: float):
    """Eq. 2 solved exactly over `duration` s with the (delayed) level held constant.

    The critically damped filter A'' = w^2 (u - A) - 2 w A' from (A, A') gives
    A(t) = u + (e + (A' + w e) t) exp(-w t), e = A - u. Returns (A, A').
    """
    w = natural_frequency
    e = activation - level
    c2 = rate + w * e
    decay = math.exp(-w * duration)
    return level + (e + c2 * duration) * decay, (rate - w * c2 * duration) * decay
