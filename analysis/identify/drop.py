"""The drop (pendulum) test: inertia, stiffness and viscosity from a released joint's swing.

Data (CSV, header row, any order):
  time   s, strictly increasing; the first row is the instant of release (cut the held part)
  angle  rad, the free joint's flexion angle

knee: the shank released with the thigh held at `other_angle` = theta_H (0: thigh vertical,
standing or hanging; pi/2: thigh horizontal, sitting or supine with the shank over the table
edge as in the Wartenberg test); hip: the whole leg with the knee braced at `other_angle` =
theta_K (standing on a stair). The released joint starts from rest; small drops (5-10 deg) and
drops from flexion are less likely to elicit reflexes, which would change the damping.

Two fits of the same trace:

(a) `fit_second_order`: the underdamped second-order response the paper fits,
    theta(t) = offset + exp(-zeta w_n t) (magnitude cos(w_d t) + quadrature sin(w_d t)),
    w_d = w_n sqrt(1 - zeta^2), t from release: offset (rad, the equilibrium), magnitude (rad,
    the displacement from it at release), natural frequency w_n (rad/s), damping ratio zeta.
    `effective_parameters` turns it into the joint's effective inertia J, stiffness k and
    viscosity K by linearising J theta'' + K theta' + k (theta - offset) = 0 about the offset:
    k = J w_n^2 and K = 2 zeta w_n J. One of J, k must be assumed:
      assume="inertia" (default): J from the segment parameters (Winter's tables; M22 for the
        knee, M11 at the braced knee for the hip); then k - k_gravity is the passive stiffness;
      assume="stiffness": k = k_gravity + the model's passive stiffness at the offset (e.g.
        from a pull test); then J is measured (lower than the tables in atrophied limbs).
    These are small-swing values: for large drops the nonlinear stiffness makes them depend on
    the amplitude.
(b) `fit_drop_model`: the model itself, simulated (`joint.pendulum`: Eq. 5 reduced with the
    other joint locked, Eq. 7 for the passive torque, RK4) and fitted to the trace by nonlinear
    least squares: the named parameters (default viscosity, c5, c6: the damping, the
    equilibrium and the stiffness about it, which a swing determines; any of c1..c6, viscosity
    and inertia may be freed, at the price of wide, correlated intervals) together with the
    release angle and velocity (nuisance parameters, so the first sample's noise does not bias
    the fit). The other parameters stay as in the starting subject (a pull fit first, ideally).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fesloop.analysis.identify import joint as joint_model
from fesloop.analysis.identify.data import require_increasing, require_radians, require_rows, require_span
from fesloop.analysis.identify.estimate import Estimate, fit_least_squares, make_estimate, standard_errors
from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns
from fesloop.leg.parameters import Subject

__all__ = ["DropFit", "read_drop", "second_order_response", "fit_second_order", "effective_parameters",
           "fit_drop_model", "fit_drop", "DEFAULT_FREE", "ASSUMPTIONS", "MIN_ROWS", "MIN_SPAN"]

SECOND_ORDER = ("offset", "magnitude", "quadrature", "natural_frequency", "damping_ratio")
SECOND_ORDER_UNITS = ("rad", "rad", "rad", "rad/s", "-")
EFFECTIVE = ("inertia", "stiffness", "gravity_stiffness", "passive_stiffness", "viscosity", "rest_passive_torque")
EFFECTIVE_UNITS = ("kg m^2", "N m/rad", "N m/rad", "N m/rad", "N m s/rad", "N m")
DEFAULT_FREE = ("viscosity", "c5", "c6")
ASSUMPTIONS = ("inertia", "stiffness")
MIN_ROWS = 30
MIN_SPAN = np.radians(2.0)
MAX_DAMPING_RATIO = 0.95
MIN_EXPLAINED = 0.5
"""The second-order response must explain this fraction of the angle's variance, else it is noise."""


@dataclass(frozen=True)
class DropFit:
    """Both fits of one drop trace.

    joint, other_angle (rad); time (n,) s, angle (n,) rad: the data; second_order: (a)'s
    Estimate; response (n,) rad: its curve; effective: the Estimate of J, k, k_gravity,
    k_passive, K and the passive torque at rest, under `assumption`; model: (b)'s Estimate
    (free parameters, then release_angle, release_velocity); simulated (n,) rad: the fitted
    model's swing; subject: the starting subject with (b)'s parameters; changed: its keys.
    """

    joint: str
    other_angle: float
    time: np.ndarray
    angle: np.ndarray
    second_order: Estimate
    response: np.ndarray
    effective: Estimate
    assumption: str
    model: Estimate
    simulated: np.ndarray
    subject: Subject
    changed: tuple[str, ...]


def read_drop(path) -> dict[str, np.ndarray]:
    """The drop-test CSV's columns time and angle, checked."""
    columns = dict(read_columns(path, ("time", "angle"), what="drop test"))
    require_rows(path, columns["time"].size, MIN_ROWS, "to fit a damped oscillation")
    require_increasing(path, "time", columns["time"])
    require_radians(path, "angle", columns["angle"])
    require_span(path, "angle", columns["angle"], MIN_SPAN, "rad", "(the joint must swing after release)")
    return columns


def second_order_response(time, offset, magnitude, quadrature, natural_frequency, damping_ratio) -> np.ndarray:
    """The underdamped response (rad) at `time` (s, from release at time[0])."""
    t = np.asarray(time, dtype=float) - float(np.asarray(time)[0])
    sigma = damping_ratio * natural_frequency
    wd = natural_frequency * np.sqrt(max(1.0 - damping_ratio ** 2, 0.0))
    decay = np.exp(-sigma * t)
    return offset + decay * (magnitude * np.cos(wd * t) + quadrature * np.sin(wd * t))


def _second_order_start(t, angle):
    """Grid over (w_n, zeta) with (offset, magnitude, quadrature) by linear least squares."""
    duration = float(t[-1] - t[0])
    nyquist = np.pi / float(np.median(np.diff(t)))
    best, best_cost = None, np.inf
    for wn in np.geomspace(np.pi / duration, nyquist / 4.0, 240):
        for zeta in np.concatenate([[0.0], np.geomspace(0.005, 0.9, 28)]):
            sigma, wd = zeta * wn, wn * np.sqrt(1.0 - zeta ** 2)
            decay = np.exp(-sigma * t)
            basis = np.column_stack([np.ones_like(t), decay * np.cos(wd * t), decay * np.sin(wd * t)])
            coefficients, *_ = np.linalg.lstsq(basis, angle, rcond=None)
            cost = float(np.sum((basis @ coefficients - angle) ** 2))
            if cost < best_cost:
                best, best_cost = np.array([*coefficients, wn, max(zeta, 1e-3)]), cost
    return best


def fit_second_order(time, angle, *, source="drop test") -> Estimate:
    """(a): offset, magnitude, quadrature (rad), natural_frequency (rad/s), damping_ratio.

    Refuses (UserError) a trace that is mostly noise (the response explains under half its
    variance), does not oscillate (damping ratio at its 0.95 bound) or covers less than one period.
    """
    time = np.asarray(time, dtype=float)
    angle = np.asarray(angle, dtype=float)
    t = time - time[0]
    start = _second_order_start(t, angle)
    estimate = fit_least_squares(lambda x: second_order_response(time, *x) - angle, start, SECOND_ORDER,
                                 SECOND_ORDER_UNITS, lower=[-np.inf, -np.inf, -np.inf, 0.0, 0.0],
                                 upper=[np.inf, np.inf, np.inf, np.inf, MAX_DAMPING_RATIO], residual_unit="rad")
    wn, zeta = estimate["natural_frequency"], estimate["damping_ratio"]
    explained = 1.0 - estimate.rms ** 2 / float(np.var(angle))
    if explained < MIN_EXPLAINED:
        raise UserError(f"{source}: column 'angle' shows no damped oscillation above its noise (a second-order "
                        f"response explains only {max(explained, 0.0):.0%} of its variance); a drop test needs "
                        "a clear swing after release")
    if zeta >= MAX_DAMPING_RATIO * (1 - 1e-6):
        raise UserError(f"{source}: column 'angle' does not oscillate (damping ratio >= {MAX_DAMPING_RATIO}); "
                        "a drop test needs an underdamped swing")
    periods = wn * np.sqrt(1 - zeta ** 2) * t[-1] / (2 * np.pi)
    if periods < 1.0:
        raise UserError(f"{source}: column 'time' covers only {periods:.2f} periods of the swing "
                        f"({t[-1]:.3g} s, too short); record at least one full period after release")
    return estimate


def effective_parameters(second_order: Estimate, subject: Subject, joint: str, other_angle: float = 0.0,
                         assume: str = "inertia") -> Estimate:
    """(a) turned into J (kg m^2), k, k_gravity, k_passive (N m/rad), K (N m s/rad) and the passive
    torque at rest tau_p(offset) = -G(offset) (N m), with intervals by the delta method.

    assume="inertia": J from the segments; assume="stiffness": k from gravity and the model's
    passive stiffness at the offset. The assumed quantity has no uncertainty of its own.
    """
    if assume not in ASSUMPTIONS:
        raise ValueError(f"assume must be one of {ASSUMPTIONS}, got {assume!r}")
    offset = second_order["offset"]
    wn, zeta = second_order["natural_frequency"], second_order["damping_ratio"]

    def quantities(theta, w, z):
        kg = joint_model.gravity_stiffness(subject, joint, theta, other_angle)
        if assume == "inertia":
            inertia = joint_model.inertia(subject, joint, other_angle)
            k = inertia * w ** 2
        else:
            k = kg + joint_model.passive_stiffness(subject, joint, theta)
            inertia = k / w ** 2
        rest = -float(joint_model.gravity_torque(subject, joint, np.array([theta]), other_angle)[0])
        return np.array([inertia, k, kg, k - kg, 2.0 * z * w * inertia, rest])

    x = np.array([offset, wn, zeta])
    index = [second_order.index(n) for n in ("offset", "natural_frequency", "damping_ratio")]
    cov = second_order.covariance[np.ix_(index, index)]
    values = quantities(*x)
    gradient = np.empty((values.size, 3))
    for j in range(3):
        h = 1e-6 * max(abs(x[j]), 1e-3)
        up, down = x.copy(), x.copy()
        up[j] += h
        down[j] -= h
        gradient[:, j] = (quantities(*up) - quantities(*down)) / (2 * h)
    with np.errstate(invalid="ignore"):
        derived = gradient @ np.where(np.isfinite(cov), cov, 0.0) @ gradient.T
    lost = ~np.isfinite(np.diag(cov))
    if lost.any():
        bad = np.any(np.abs(gradient[:, lost]) > 0, axis=1)
        derived[bad, :] = np.inf
        derived[:, bad] = np.inf
    return make_estimate(EFFECTIVE, EFFECTIVE_UNITS, values, derived, dof=second_order.dof,
                         samples=second_order.samples, fixed={"assume": assume})


def _start_values(subject, joint, free, second_order, other_angle):
    """The model's values, nudged to (a)'s equilibrium, stiffness and damping where free."""
    values = dict(zip(free, joint_model.parameter_values(subject, joint, free)))
    offset = second_order["offset"]
    wn, zeta = second_order["natural_frequency"], second_order["damping_ratio"]
    inertia = joint_model.inertia(joint_model.with_parameters(subject, joint, values), joint, other_angle)
    if "viscosity" in values:
        values["viscosity"] = 2.0 * zeta * wn * inertia
    if "c6" in values:
        current = joint_model.with_parameters(subject, joint, values)
        k_passive = inertia * wn ** 2 - joint_model.gravity_stiffness(subject, joint, offset, other_angle)
        values["c6"] += k_passive - joint_model.passive_stiffness(current, joint, offset)
    if "c5" in values:
        current = joint_model.with_parameters(subject, joint, values)
        rest = -joint_model.gravity_torque(subject, joint, np.array([offset]), other_angle)[0]
        values["c5"] += rest - joint_model.passive_torques(current, joint, np.array([offset]))[0]
    return values


def _checked_free(free) -> tuple[str, ...]:
    free = tuple(free)
    for name in free:
        if name not in joint_model.PARAMETERS:
            raise UserError(f"--free: unknown parameter {name!r} (expected some of: "
                            f"{', '.join(joint_model.PARAMETERS)})")
    if not free or len(set(free)) != len(free):
        raise UserError(f"--free: expected distinct parameter names, got {', '.join(free) or 'none'}")
    return free


def fit_drop_model(subject: Subject, joint: str, time, angle, *, free=DEFAULT_FREE, other_angle: float = 0.0,
                   second_order: Estimate | None = None, max_step: float = 1e-3) -> tuple[Estimate, np.ndarray]:
    """(b): fit the `free` parameters (+ release_angle rad, release_velocity rad/s) by simulating
    the one-joint model. Returns (Estimate, the fitted swing (n,) rad)."""
    free = _checked_free(free)
    time = np.asarray(time, dtype=float)
    angle = np.asarray(angle, dtype=float)
    second_order = fit_second_order(time, angle) if second_order is None else second_order
    start = _start_values(subject, joint, free, second_order, other_angle)
    space = joint_model.space(joint, free)
    pack = space.packer(subject)
    t = time - time[0]
    # (a)'s velocity at release: -sigma magnitude + w_d quadrature
    wn, zeta = second_order["natural_frequency"], second_order["damping_ratio"]
    release_velocity = (-zeta * wn * second_order["magnitude"]
                        + wn * np.sqrt(1.0 - zeta ** 2) * second_order["quadrature"])

    def simulate(x):
        return joint_model.pendulum(pack(x[:-2])[0], joint, t, x[-2], x[-1], other_angle, max_step)[0]

    def residual(x):
        out = simulate(x) - angle
        return np.where(np.isfinite(out), out, 10.0)

    x0 = [start[n] for n in free] + [second_order["offset"] + second_order["magnitude"], release_velocity]
    lower = list(space.lower) + [-np.inf, -np.inf]
    upper = list(space.upper) + [np.inf, np.inf]
    names = free + ("release_angle", "release_velocity")
    units = space.units + ("rad", "rad/s")
    estimate = fit_least_squares(residual, x0, names, units, lower=lower, upper=upper, residual_unit="rad",
                                 diff_step=1e-7)
    return estimate, simulate(estimate.values)


def fit_drop(subject: Subject, joint: str, time, angle, *, other_angle: float = 0.0, free=DEFAULT_FREE,
             assume: str = "inertia", source: str = "drop test") -> DropFit:
    """Both fits, (a) then (b) started from (a); see the module docstring."""
    free = _checked_free(free)
    time = np.asarray(time, dtype=float)
    angle = np.asarray(angle, dtype=float)
    second_order = fit_second_order(time, angle, source=source)
    effective = effective_parameters(second_order, subject, joint, other_angle, assume)
    model, simulated = fit_drop_model(subject, joint, time, angle, free=free, other_angle=other_angle,
                                      second_order=second_order)
    fitted = joint_model.with_parameters(subject, joint, {n: model[n] for n in free}).with_uncertainty(
        standard_errors(model, {n: joint_model.space(joint, (n,)).names[0] for n in free}))
    return DropFit(joint=joint, other_angle=float(other_angle), time=time, angle=angle, second_order=second_order,
                   response=second_order_response(time, *second_order.values), effective=effective,
                   assumption=assume, model=model, simulated=simulated, subject=fitted,
                   changed=tuple(joint_model.subject_keys(joint, free)))
