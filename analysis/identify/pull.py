"""The pull test: Eq. 7's passive stiffness c1..c6 from a slow pull through the joint's range.

Data (CSV, header row, any order):
  angle     rad, the joint's flexion angle (knee: 0 = extended; hip: thigh from the vertical)
  torque    N m, the torque the examiner applied in the joint's FLEXION direction to hold the
            joint during the slow pull (for the knee that is -M_S,ext of ``docs/MODEL.md``)
  velocity  rad/s, flexion velocity (optional; when given, K * velocity is subtracted with the
            viscosity K from `viscosity` or the model, e.g. from a drop test)

The pull is quasi-static (5-10 s through the range, the paper's Section III; ``docs/MODEL.md``),
so the inertial torque J theta'' is neglected and the joint's balance
(`fesloop.analysis.identify.joint`) is

    torque = G(theta) + tau_p(theta, theta'),   G: gravity's torque resisting flexion,

knee: G = m_S g d_S sin(theta_K - theta_H) with the thigh held at `other_angle` = theta_H;
hip: G = g1(theta_H, theta_K) with the knee braced at `other_angle` = theta_K (0: straight).
The elastic part torque - G - K theta' is fitted with

    c1 exp(c2 theta) - c3 exp(c4 theta) + c5 + c6 theta,  c1, c2, c3 > 0 and c4 < 0 (bounds).

The model is linear in c1, c3, c5, c6 for given c2, c4, so the start is the best of a grid over
(c2, c4) with the four linear ones solved by bounded linear least squares, then all six are
refined together. c5, c6 and the two exponentials overlap strongly over a joint's range (an
exponential with a small rate is nearly a line): expect wide, strongly correlated intervals for
them, reported as such; the fitted curve is far better determined than its coefficients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fesloop.analysis.identify import joint as joint_model
from fesloop.analysis.identify.data import require_radians, require_rows, require_span
from fesloop.analysis.identify.estimate import Estimate, fit_least_squares, standard_errors
from fesloop.errors import UserError
from fesloop.leg.csvfile import read_columns
from fesloop.leg.parameters import Subject

__all__ = ["PullFit", "read_pull", "elastic_torque", "fit_pull", "MIN_ROWS", "MIN_SPAN"]

NAMES = ("c1", "c2", "c3", "c4", "c5", "c6")
MIN_ROWS = 20
MIN_SPAN = 0.35
"""rad (20 deg): a pull must sweep a good part of the joint's range to say anything about Eq. 7."""
MIN_EXPLAINED = 0.5
"""Eq. 7 must explain this fraction of the elastic torque's variance, else the data are noise."""


@dataclass(frozen=True)
class PullFit:
    """joint; estimate of c1..c6; subject with them written in; the data: angle (n,) rad and
    elastic (n,) N m, the passive elastic torque left after gravity and viscosity; other_angle
    rad (the held joint); viscosity N m s/rad used; changed: the subject-file keys written."""

    joint: str
    estimate: Estimate
    subject: Subject
    angle: np.ndarray
    torque: np.ndarray
    elastic: np.ndarray
    other_angle: float
    viscosity: float
    changed: tuple[str, ...]


def read_pull(path) -> dict[str, np.ndarray]:
    """The pull-test CSV's columns: angle, torque and optionally velocity."""
    columns = dict(read_columns(path, ("angle", "torque"), ("velocity",), what="pull test"))
    require_rows(path, columns["angle"].size, MIN_ROWS, "to fit Eq. 7's six coefficients")
    require_radians(path, "angle", columns["angle"])
    require_span(path, "angle", columns["angle"], MIN_SPAN, "rad", "(pull the joint slowly through its range)")
    require_span(path, "torque", columns["torque"], 1e-6, "N m", "(the torque must change along the pull)")
    return columns


def _jacobian(c, angle) -> np.ndarray:
    c1, c2, c3, c4, _, _ = c
    e2, e4 = np.exp(c2 * angle), np.exp(c4 * angle)
    return np.column_stack([e2, c1 * angle * e2, -e4, -c3 * angle * e4, np.ones_like(angle), angle])


def elastic_torque(subject: Subject, joint: str, angle, torque, velocity=None, other_angle: float = 0.0,
                   viscosity: float | None = None) -> np.ndarray:
    """The passive elastic torque (N m) in the data: torque - G(angle) - K velocity."""
    angle = np.asarray(angle, dtype=float)
    k = subject.passive.joint(joint).viscosity if viscosity is None else float(viscosity)
    out = np.asarray(torque, dtype=float) - joint_model.gravity_torque(subject, joint, angle, other_angle)
    if velocity is not None:
        out = out - k * np.asarray(velocity, dtype=float)
    return out


def _start(angle, elastic) -> np.ndarray:
    """Variable projection on a (c2, c4) grid: for each pair the linear c1, c3 >= 0, c5, c6 by
    least squares (c1 or c3 set to 0 where the free solution makes them negative)."""
    reach = max(float(np.max(np.abs(angle))), 0.1)
    ones = np.ones_like(angle)
    best, best_cost = None, np.inf
    for c2 in np.geomspace(0.2, min(40.0, 40.0 / reach), 24):
        rising = np.exp(c2 * angle)
        for c4 in -np.geomspace(0.2, min(60.0, 40.0 / reach), 24):
            basis = np.column_stack([rising, -np.exp(c4 * angle), ones, angle])
            scale = np.max(np.abs(basis), axis=0)
            for keep in ((0, 1, 2, 3), (1, 2, 3), (0, 2, 3), (2, 3)):
                solution, *_ = np.linalg.lstsq(basis[:, keep] / scale[list(keep)], elastic, rcond=None)
                if np.any(solution[:len(keep) - 2] < 0.0):
                    continue
                coefficients = np.zeros(4)
                coefficients[list(keep)] = solution / scale[list(keep)]
                cost = float(np.sum((basis @ coefficients - elastic) ** 2))
                if cost < best_cost:
                    c1, c3, c5, c6 = coefficients
                    best, best_cost = np.array([c1, c2, c3, c4, c5, c6]), cost
                break
    return best


def fit_pull(subject: Subject, joint: str, angle, torque, velocity=None, *, other_angle: float = 0.0,
             viscosity: float | None = None, source: str = "pull test") -> PullFit:
    """Fit Eq. 7's c1..c6 of `joint` ('knee' or 'hip') to a pull test; see the module docstring.

    angle (n,) rad; torque (n,) N m applied in flexion; velocity (n,) rad/s or None; other_angle
    rad: the held joint (knee test: the hip angle; hip test: the braced knee angle); viscosity
    N m s/rad to subtract (None: the model's). The returned subject has the new stiffness and,
    when `viscosity` is given, that viscosity. Refuses (UserError, naming `source`) data that
    Eq. 7 explains less than half of: noise, no stiffness to see.
    """
    angle = np.asarray(angle, dtype=float)
    torque = np.asarray(torque, dtype=float)
    elastic = elastic_torque(subject, joint, angle, torque, velocity, other_angle, viscosity)
    if not np.all(np.isfinite(elastic)):
        raise UserError(f"{source}: column 'torque' is not finite after subtracting gravity")
    starts = [_start(angle, elastic), np.array(subject.passive.joint(joint).stiffness, dtype=float)]
    # c1, c2, c3 >= 0 and c4 <= 0: the bounds of the model's conventions
    space = joint_model.space(joint, NAMES)
    # Eq. 7 itself comes from fesloop.leg.equations (through the joint module), at zero velocity
    pack = space.packer(subject)

    def residual(c):
        return joint_model.passive_torques(pack(c)[0], joint, angle) - elastic

    best = None
    for start in starts:
        start = start.copy()
        start[1] = max(start[1], 1e-3)
        start[3] = min(start[3], -1e-3)
        start[0] = max(start[0], 1e-6)
        start[2] = max(start[2], 1e-6)
        estimate = fit_least_squares(residual, start, NAMES, space.units,
                                     lower=space.lower, upper=space.upper, jac=lambda c: _jacobian(c, angle),
                                     residual_unit="N m", max_nfev=200 * len(NAMES))
        if best is None or estimate.rms < best.rms:
            best = estimate
    explained = 1.0 - best.rms ** 2 / float(np.var(elastic))
    if explained < MIN_EXPLAINED:
        raise UserError(f"{source}: column 'torque', after subtracting gravity, varies no more than its noise "
                        f"(Eq. 7 explains only {max(explained, 0.0):.0%} of it): the pull shows no passive "
                        "stiffness; check the joint, the held angle and that the joint was moved")
    values = dict(zip(NAMES, best.values))
    if viscosity is not None:
        values["viscosity"] = float(viscosity)
    errors = standard_errors(best, {name: f"passive.{joint}.{name}" for name in NAMES})
    if viscosity is not None:
        errors[f"passive.{joint}.viscosity"] = None  # given, not estimated: no identified error
    fitted = joint_model.with_parameters(subject, joint, values).with_uncertainty(errors)
    k = fitted.passive.joint(joint).viscosity
    return PullFit(joint=joint, estimate=best, subject=fitted, angle=angle, torque=torque, elastic=elastic,
                   other_angle=float(other_angle), viscosity=float(k),
                   changed=tuple(joint_model.subject_keys(joint, values)))
