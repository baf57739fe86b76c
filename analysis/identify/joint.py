"""One joint alone, the other locked: Eq. 5 reduced, for the pull and drop (pendulum) tests.

Conventions: ``docs/MODEL.md`` (rad, rad/s, N m, kg m^2, s; flexion positive). With one joint held
still (its velocity and acceleration zero) the free joint's row of Eq. 5 stands alone:

    knee, thigh held at hip angle theta_H:
        J theta_K'' = -G(theta_K) - tau_p(theta_K, theta_K') + tau_applied
        J = M22 = m_S d_S^2 + J_CS,   G = -g2 = m_S g d_S sin(theta_K - theta_H)
    hip, knee braced at knee angle theta_K (the whole leg swings as one body):
        J theta_H'' = -G(theta_H) - tau_p(theta_H, theta_H') + tau_applied
        J = M11(theta_K),             G = g1(theta_H, theta_K)

G is gravity's torque resisting flexion, tau_p the joint's passive torque (Eq. 7, with its
viscosity) and tau_applied an external torque in the flexion direction (the examiner's hand;
for the knee that is -M_S,ext). The locked joint's constraint torque appears only in its own row,
so these are exact, not approximations. Every term comes from `fesloop.leg.equations`
(`mass_matrix`, `bias_terms`, `passive_torque`); `pendulum` integrates the free joint with
fixed-step RK4 (steps no longer than max_step, landing on every sample), compiled with numba.

Parameters are addressed by name (`PARAMETERS`: c1..c6, viscosity, inertia); `space` gives the
`fesloop.leg.parameters.ParameterSpace` of some of them, which reads them from a `Subject`,
writes them into one and into the integrator's vector (`parameter_values`, `with_parameters`).
"""

from __future__ import annotations

import numpy as np

from fesloop.leg import equations as eq
from fesloop.leg.compile_cache import numba
from fesloop.leg.parameters import ParameterSpace, Subject, parameter_vector

__all__ = ["JOINT_INDEX", "PARAMETERS", "inertia", "gravity_torque", "gravity_stiffness", "passive_torques",
           "passive_stiffness", "pendulum", "space", "parameter_values", "with_parameters", "subject_keys"]

JOINT_INDEX = {"hip": 0, "knee": 1}
PARAMETERS = ("c1", "c2", "c3", "c4", "c5", "c6", "viscosity", "inertia")

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


def _joint(joint: str) -> int:
    if joint not in JOINT_INDEX:
        raise ValueError(f"joint must be 'hip' or 'knee', got {joint!r}")
    return JOINT_INDEX[joint]


def _subject_parameter(joint: str, name: str) -> str:
    """The `fesloop.leg.parameters` name of `joint`'s `name` (c1..c6, viscosity, inertia).

    inertia is the segment's own inertia about its centre of mass: the shank's J_CS for the
    knee, the thigh's J_CT for the hip (the shank's is measured at the knee first).
    """
    _joint(joint)
    if name not in PARAMETERS:
        raise ValueError(f"unknown parameter {name!r} (expected one of: {', '.join(PARAMETERS)})")
    if name == "inertia":
        return f"{'thigh' if joint == 'hip' else 'shank'}.inertia"
    return f"passive.{joint}.{name}"


def space(joint: str, names) -> ParameterSpace:
    """The parameters `names` (some of `PARAMETERS`) of `joint`, in that order: their values,
    SI units and bounds, and how they are written into a subject or the integrator's vector."""
    return ParameterSpace(_subject_parameter(joint, name) for name in names)


def subject_keys(joint: str, names) -> list[str]:
    """The subject-file keys that parameters `names` of `joint` live in, in `PARAMETERS` order."""
    return list(space(joint, sorted(names, key=PARAMETERS.index)).keys)


def parameter_values(subject: Subject, joint: str, names) -> np.ndarray:
    return space(joint, names).vector(subject)


def with_parameters(subject: Subject, joint: str, values: dict[str, float]) -> Subject:
    """A copy of `subject` with the named parameters of `joint` replaced."""
    return space(joint, values).with_vector(subject, list(values.values()))


# --- compiled kernels ----------------------------------------------------------------------------

@_jit
def _inertia(p, joint, angle, other):
    if joint == 0:
        m11, _, _, _ = eq.mass_matrix(p, other)
        return m11
    _, _, m22, _ = eq.mass_matrix(p, angle)
    return m22


@_jit
def _gravity(p, joint, angle, other):
    if joint == 0:
        b_t, _ = eq.bias_terms(p, angle, other, 0.0, 0.0)
        return b_t
    _, b_s = eq.bias_terms(p, other, angle, 0.0, 0.0)
    return -b_s


@_jit
def _acceleration(p, joint, other, angle, velocity, applied):
    # the locked joint's velocity is 0, so Eq. 5's velocity terms vanish from the free row
    return (applied - _gravity(p, joint, angle, other) - eq.joint_passive_torque(p, joint, angle, velocity)) \
        / _inertia(p, joint, angle, other)


@_jit
def _pendulum(p, joint, other, angle0, velocity0, times, max_step):
    n = times.size
    angles = np.empty(n)
    velocities = np.empty(n)
    x, v = angle0, velocity0
    angles[0], velocities[0] = x, v
    for i in range(1, n):
        span = times[i] - times[i - 1]
        steps = max(1, int(np.ceil(span / max_step - 1e-9)))
        h = span / steps
        for _ in range(steps):
            k1x, k1v = v, _acceleration(p, joint, other, x, v, 0.0)
            k2x, k2v = v + 0.5 * h * k1v, _acceleration(p, joint, other, x + 0.5 * h * k1x, v + 0.5 * h * k1v, 0.0)
            k3x, k3v = v + 0.5 * h * k2v, _acceleration(p, joint, other, x + 0.5 * h * k2x, v + 0.5 * h * k2v, 0.0)
            k4x, k4v = v + h * k3v, _acceleration(p, joint, other, x + h * k3x, v + h * k3v, 0.0)
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        angles[i], velocities[i] = x, v
    return angles, velocities


@_jit
def _map(p, joint, kind, angles, velocities, other):
    out = np.empty(angles.size)
    for i in range(angles.size):
        if kind == 0:
            out[i] = eq.joint_passive_torque(p, joint, angles[i], velocities[i])
        else:
            out[i] = _gravity(p, joint, angles[i], other)
    return out


# --- numpy in, numpy out -------------------------------------------------------------------------

def _vector(subject_or_p) -> np.ndarray:
    return parameter_vector(subject_or_p) if isinstance(subject_or_p, Subject) else np.asarray(subject_or_p, float)


def inertia(subject: Subject, joint: str, other_angle: float = 0.0) -> float:
    """The free joint's moment of inertia about its axis, kg m^2 (M22, or M11 at the braced knee)."""
    return float(_inertia(_vector(subject), _joint(joint), 0.0, float(other_angle)))


def gravity_torque(subject, joint: str, angles, other_angle: float = 0.0) -> np.ndarray:
    """Gravity's torque resisting flexion of the free joint, N m, at each angle (rad)."""
    angles = np.ascontiguousarray(angles, dtype=float)
    return _map(_vector(subject), _joint(joint), 1, angles, np.zeros_like(angles), float(other_angle))


def gravity_stiffness(subject, joint: str, angle: float, other_angle: float = 0.0) -> float:
    """dG/dtheta at `angle`, N m/rad (central difference of `gravity_torque`)."""
    h = 1e-6
    values = gravity_torque(subject, joint, np.array([angle - h, angle + h]), other_angle)
    return float((values[1] - values[0]) / (2 * h))


def passive_torques(subject, joint: str, angles, velocities=None) -> np.ndarray:
    """Eq. 7 of `joint` at each angle (rad) and velocity (rad/s; default 0), N m."""
    angles = np.ascontiguousarray(angles, dtype=float)
    velocities = np.zeros_like(angles) if velocities is None else np.ascontiguousarray(velocities, dtype=float)
    return _map(_vector(subject), _joint(joint), 0, angles, velocities, 0.0)


def passive_stiffness(subject, joint: str, angle: float) -> float:
    """d tau_p / d theta of the elastic part at `angle`, N m/rad."""
    h = 1e-6
    values = passive_torques(subject, joint, np.array([angle - h, angle + h]))
    return float((values[1] - values[0]) / (2 * h))


def pendulum(subject, joint: str, times, angle0: float, velocity0: float = 0.0, other_angle: float = 0.0,
             max_step: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """The free joint released at times[0] from (angle0 rad, velocity0 rad/s), no applied torque.

    `subject` is a `Subject` or its parameter vector. Returns (angles rad, velocities rad/s) at
    `times` (s, increasing).
    """
    times = np.ascontiguousarray(times, dtype=float)
    return _pendulum(_vector(subject), _joint(joint), float(other_angle), float(angle0), float(velocity0), times,
                     float(max_step))
