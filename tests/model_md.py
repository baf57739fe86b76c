"""docs/MODEL.md written out a second time, in plain numpy, for the tests of the leg model.

Nothing here imports `fesloop.leg.equations` or `fesloop.leg.integrator`: the tests compare
the compiled model with these formulas, which are typed again from ``docs/MODEL.md`` (Eq. 1-7)
and, for the energy, from the kinematics of the two segments (not from Eq. 5). Also: small
builders for subjects and trials.

Conventions (``docs/MODEL.md``): rad, rad/s, N m, kg, m, s; flexion positive; M_T in the hip's
flexion direction, M_S in the knee's EXTENSION direction; muscles in the order hip_flexor,
hip_extensor, knee_flexor, knee_extensor; shank absolute angle phi = hip - knee.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fesloop.leg import PassiveJoint, Trial

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")


# --- builders ---------------------------------------------------------------------------------

def gravity_only(subject):
    """The subject with every passive stiffness coefficient and both viscosities at zero."""
    zero = PassiveJoint(stiffness=(0.0,) * 6, viscosity=0.0)
    passive = dataclasses.replace(subject.passive, hip=zero, knee=zero)
    return dataclasses.replace(subject, passive=passive, effects=())


def with_muscles(subject, **changes):
    """A copy with muscle fields replaced: with_muscles(s, knee_extensor={"delay": 0.02})."""
    muscles = subject.muscles
    for name, fields in changes.items():
        muscles = dataclasses.replace(muscles, **{name: dataclasses.replace(getattr(muscles, name), **fields)})
    return dataclasses.replace(subject, muscles=muscles)


def make_trial(time, hip0=0.0, knee0=0.0, levels=None, torques=None, hip_velocity0=0.0,
               knee_velocity0=0.0, name="trial") -> Trial:
    """A trial on the grid `time` (s): the start pose in the first sample, held inputs."""
    time = np.asarray(time, dtype=float)
    n = time.size
    hip = np.zeros(n)
    knee = np.zeros(n)
    hip[0], knee[0] = hip0, knee0
    levels = np.zeros((n, 4)) if levels is None else np.asarray(levels, dtype=float)
    torques = np.zeros((n, 2)) if torques is None else np.asarray(torques, dtype=float)
    return Trial(time=time, hip_angle=hip, knee_angle=knee, levels=levels, torques=torques,
                 hip_velocity0=hip_velocity0, knee_velocity0=knee_velocity0, name=name)


def staircase(time, steps):
    """A held level on `time`: steps = [(t_on, level), ...] sorted; 0 before the first."""
    time = np.asarray(time, dtype=float)
    out = np.zeros(time.size)
    for t_on, level in steps:
        out[time >= t_on - 1e-12] = level
    return out


# --- Eq. 5 --------------------------------------------------------------------------------------

def eq5_terms(s, hip, knee):
    """(M11, M12, M22, h, g1, g2) of docs/MODEL.md Eq. 5."""
    m_t, l_t, d_t, j_t = s.thigh.mass, s.thigh.length, s.thigh.com, s.thigh.inertia
    m_s, d_s, j_s = s.shank.mass, s.shank.com, s.shank.inertia
    g = s.gravity
    h = m_s * l_t * d_s * np.sin(knee)
    m11 = m_t * d_t ** 2 + j_t + m_s * (l_t ** 2 + d_s ** 2 + 2 * l_t * d_s * np.cos(knee)) + j_s
    m12 = m_s * (d_s ** 2 + l_t * d_s * np.cos(knee)) + j_s
    m22 = m_s * d_s ** 2 + j_s
    g1 = m_t * g * d_t * np.sin(hip) + m_s * g * (l_t * np.sin(hip) + d_s * np.sin(hip - knee))
    g2 = m_s * g * d_s * np.sin(hip - knee)
    return m11, m12, m22, h, g1, g2


def eq5_forward(s, hip, knee, hip_v, knee_v, m_t, m_s):
    """Solve docs/MODEL.md Eq. 5 for (hip_acc, knee_acc), rad/s^2, given M_T and M_S (N m)."""
    m11, m12, m22, h, g1, g2 = eq5_terms(s, hip, knee)
    matrix = np.array([[m11, -m12], [m12, -m22]])
    rhs = np.array([m_t - (-2 * h * hip_v * knee_v + h * knee_v ** 2 + g1),
                    m_s - (-h * hip_v ** 2 + g2)])
    return np.linalg.solve(matrix, rhs)


def linearised(s, hip_stiffness=0.0, knee_stiffness=0.0):
    """Eq. 5 (and Eq. 6/7 with linear passive stiffnesses k_H, k_K in N m/rad, no viscosity)
    linearised about the hanging equilibrium theta_H = theta_K = 0, in the coordinates
    q = (theta_H, theta_K): M q'' + K q = 0 with M, K symmetric.

    Row 1 of Eq. 5 (hip) as it stands; row 2 (knee, extension direction) times -1 so that
    it is the equation of the flexion coordinate theta_K. At q = 0: h = 0, cos = 1,
    g1 = (m_T d_T + m_S L_T) g theta_H + m_S g d_S (theta_H - theta_K),
    g2 = m_S g d_S (theta_H - theta_K); Eq. 6 with Eq. 7: M_T = -k_H theta_H, M_S = +k_K theta_K.
    """
    m_t, l_t, d_t, j_t = s.thigh.mass, s.thigh.length, s.thigh.com, s.thigh.inertia
    m_s, d_s, j_s = s.shank.mass, s.shank.com, s.shank.inertia
    g = s.gravity
    m11 = m_t * d_t ** 2 + j_t + m_s * (l_t + d_s) ** 2 + j_s
    m12 = m_s * (d_s ** 2 + l_t * d_s) + j_s
    m22 = m_s * d_s ** 2 + j_s
    k1 = (m_t * d_t + m_s * l_t) * g
    k2 = m_s * g * d_s
    mass = np.array([[m11, -m12], [-m12, m22]])
    stiffness = np.array([[k1 + k2 + hip_stiffness, -k2], [-k2, k2 + knee_stiffness]])
    return mass, stiffness


# --- energy from the kinematics (not from Eq. 5) ----------------------------------------------

def mechanical_energy(s, hip, knee, hip_v, knee_v):
    """Kinetic + potential energy, J, from the segment kinematics; gravity along -Y, the hip at
    the origin, both angles measured from the downward vertical (shank: phi = hip - knee)."""
    m_t, l_t, d_t, j_t = s.thigh.mass, s.thigh.length, s.thigh.com, s.thigh.inertia
    m_s, d_s, j_s = s.shank.mass, s.shank.com, s.shank.inertia
    phi = hip - knee
    phi_v = hip_v - knee_v
    # positions: thigh centre d_T (sin, -cos)(hip); knee L_T (sin, -cos)(hip);
    # shank centre = knee + d_S (sin, -cos)(phi). Velocities are their time derivatives.
    vtx, vty = d_t * np.cos(hip) * hip_v, d_t * np.sin(hip) * hip_v
    vsx = l_t * np.cos(hip) * hip_v + d_s * np.cos(phi) * phi_v
    vsy = l_t * np.sin(hip) * hip_v + d_s * np.sin(phi) * phi_v
    kinetic = (0.5 * m_t * (vtx ** 2 + vty ** 2) + 0.5 * j_t * hip_v ** 2
               + 0.5 * m_s * (vsx ** 2 + vsy ** 2) + 0.5 * j_s * phi_v ** 2)
    y_thigh = -d_t * np.cos(hip)
    y_shank = -l_t * np.cos(hip) - d_s * np.cos(phi)
    potential = s.gravity * (m_t * y_thigh + m_s * y_shank)
    return kinetic + potential


# --- Eq. 1, 3, 4, 6, 7 ----------------------------------------------------------------------------

def eq3(a, angle):
    a0, a1, a2 = a
    value = a0 + a1 * angle + a2 * angle ** 2
    return value if value >= 0.0 else 0.0


def eq4(b, velocity):
    b1, b2 = b
    value = 1.0 + b1 * velocity
    if value >= b2:
        return b2
    if value <= 0.0:
        return 0.0
    return value


def eq7(joint, angle, velocity):
    c1, c2, c3, c4, c5, c6 = joint.stiffness
    return (c1 * np.exp(c2 * angle) - c3 * np.exp(c4 * angle) + c5 + c6 * angle
            + joint.viscosity * velocity)


def eq6(s, hip, knee, hip_v, knee_v, activation, hip_ext=0.0, knee_ext=0.0):
    """(M_T, M_S), N m: Eq. 1 for each muscle (activation clipped at 0: a muscle only pulls),
    Eq. 7 for the passive torques, and the external torques."""
    tau = {}
    for index, name in enumerate(MUSCLES):
        muscle = getattr(s.muscles, name)
        on_hip = name.startswith("hip")
        angle, velocity = (hip, hip_v) if on_hip else (knee, knee_v)
        tau[name] = (max(activation[index], 0.0) * eq3(muscle.torque_angle, angle)
                     * eq4(muscle.torque_velocity, velocity))
    m_t = tau["hip_flexor"] - tau["hip_extensor"] - eq7(s.passive.hip, hip, hip_v) + hip_ext
    m_s = -tau["knee_flexor"] + tau["knee_extensor"] + eq7(s.passive.knee, knee, knee_v) + knee_ext
    return m_t, m_s


def full_model_rhs(s, x, levels, hip_ext, knee_ext):
    """d/dt of x = (hip, knee, hip_v, knee_v, A[4], A'[4]) with the delayed levels u(t - d)
    given (held): Eq. 2 as Ä = w^2 (u - A) - 2 w A', Eq. 5 with Eq. 6."""
    hip, knee, hip_v, knee_v = x[:4]
    a, a_rate = x[4:8], x[8:12]
    m_t, m_s = eq6(s, hip, knee, hip_v, knee_v, a, hip_ext, knee_ext)
    hip_acc, knee_acc = eq5_forward(s, hip, knee, hip_v, knee_v, m_t, m_s)
    omega = np.array([getattr(s.muscles, m).natural_frequency for m in MUSCLES])
    out = np.empty(12)
    out[:4] = hip_v, knee_v, hip_acc, knee_acc
    out[4:8] = a_rate
    out[8:12] = omega ** 2 * (levels - a) - 2 * omega * a_rate
    return out


def step_response(omega, tau):
    """Eq. 2's response to a unit step at tau = 0 (no delay): (A, A') at tau (array, s)."""
    tau = np.asarray(tau, dtype=float)
    positive = tau > 0
    t = np.where(positive, tau, 0.0)
    value = np.where(positive, 1.0 - (1.0 + omega * t) * np.exp(-omega * t), 0.0)
    rate = np.where(positive, omega ** 2 * t * np.exp(-omega * t), 0.0)
    return value, rate
