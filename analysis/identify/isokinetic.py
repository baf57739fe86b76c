"""The isokinetic dynamometer (CYBEX, KINCOM): Eq. 3's a0..a2 and Eq. 4's b1, b2 of one muscle.

Data (CSV, header row, any order), one row per contraction (or per sample of its plateau):
  angle     rad, the joint's flexion angle during the contraction
  velocity  rad/s, the joint's FLEXION velocity set by the dynamometer (0 when isometric; an
            extensor shortens, a concentric contraction, when the joint extends: velocity < 0;
            a flexor shortens when velocity > 0)
  torque    N m, the muscle's measured torque, a magnitude >= 0 in the muscle's own direction,
            with the passive and gravity torques already removed (the dynamometer's baseline)
  level     stimulation level in (0, 1] (optional; default `level`, 1 = maximal)

The contraction is held long enough for the activation to settle, so A = level (Eq. 2 has unit
gain) and torque = level f(angle) g(velocity) (Eq. 1). Rows with |velocity| < `tolerance` are
isometric (g = 1) and fit Eq. 3, f = max(a0 + a1 theta + a2 theta^2, 0), in N m; the others are
normalised to the isometric value at their angle, g = torque / (level f(angle)) (rows where f is
below 20 % of its peak are left out: the ratio is noise there), and fit Eq. 4,
g = clip(1 + b1 omega, 0, b2), with b1 > 0 for extensors and b1 < 0 for flexors (bounds). The
cap b2 is seen only in lengthening (eccentric) contractions that reach it; without them b2 is
not determined and is kept from the model (raised to the highest g the data need), and b1 is
fitted alone; `IsokineticFit.b2_fitted` says which.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from fesloop.analysis.identify.data import require_radians, require_rows
from fesloop.analysis.identify.estimate import Estimate, fit_least_squares, make_estimate, standard_errors
from fesloop.errors import UserError
from fesloop.leg import equations as eq
from fesloop.leg.csvfile import read_columns
from fesloop.leg.parameters import MUSCLES, Subject

__all__ = ["IsokineticFit", "read_isokinetic", "fit_torque_angle", "fit_torque_velocity", "fit_isokinetic",
           "DEFAULT_TOLERANCE", "MIN_NORMALISED"]

DEFAULT_TOLERANCE = 0.05
"""rad/s: rows slower than this count as isometric."""
MIN_NORMALISED = 0.2
"""Isokinetic rows are used where f(angle) >= this fraction of f's peak."""


@dataclass(frozen=True)
class IsokineticFit:
    """muscle; torque_angle: Estimate of a0, a1, a2 (N m, N m/rad, N m/rad^2); torque_velocity:
    Estimate of b1 (s/rad) and b2 (-) or of b1 alone (b2 in its `fixed`); b2_fitted; subject
    with the muscle's new factors; the data (angle, velocity, torque, level (n,)); isometric
    (n,) bool; used (n,) bool: the isokinetic rows that were normalised; normalised (n,): g of
    those rows (NaN elsewhere); changed: the subject-file keys written."""

    muscle: str
    torque_angle: Estimate
    torque_velocity: Estimate
    b2_fitted: bool
    subject: Subject
    angle: np.ndarray
    velocity: np.ndarray
    torque: np.ndarray
    level: np.ndarray
    isometric: np.ndarray
    used: np.ndarray
    normalised: np.ndarray
    changed: tuple[str, ...]

    @property
    def b1(self) -> float:
        return self.torque_velocity["b1"]

    @property
    def b2(self) -> float:
        return self.torque_velocity["b2"] if self.b2_fitted else dict(self.torque_velocity.fixed)["b2"]


def read_isokinetic(path, level: float | None = None) -> dict[str, np.ndarray]:
    """The dynamometer CSV's columns angle, velocity, torque and level ((n,), from `level` or 1
    when the file has no level column)."""
    table = read_columns(path, ("angle", "velocity", "torque"), ("level",), what="isokinetic")
    columns = dict(table)
    n = columns["angle"].size
    require_rows(path, n, 5, "(isometric rows at 3 or more angles and isokinetic rows)")
    require_radians(path, "angle", columns["angle"])
    if "level" in columns:
        if level is not None:
            raise UserError(f"{path}: has a 'level' column; --level is for files without one")
        bad = (columns["level"] <= 0.0) | (columns["level"] > 1.0)
        if bad.any():
            row = int(np.argmax(bad))
            raise table.error(row, "level", f"expected a stimulation level in (0, 1], got {columns['level'][row]!r}")
    else:
        level = 1.0 if level is None else float(level)
        if not 0.0 < level <= 1.0:
            raise UserError(f"--level: expected a stimulation level in (0, 1], got {level!r}")
        columns["level"] = np.full(n, level)
    if np.all(columns["torque"] <= 0.0):
        raise UserError(f"{path}: column 'torque' has no positive value; give the muscle's torque as a "
                        "magnitude >= 0 (N m)")
    return columns


def _torque_angle(a, angle) -> np.ndarray:
    return np.array([eq.torque_angle(a[0], a[1], a[2], x) for x in angle])


def _torque_velocity(b1, b2, velocity) -> np.ndarray:
    return np.array([eq.torque_velocity(b1, b2, w) for w in velocity])


def fit_torque_angle(angle, torque, level, *, source="isokinetic data") -> Estimate:
    """Eq. 3 from isometric contractions: a0 (N m), a1 (N m/rad), a2 (N m/rad^2) at full activation."""
    angle, torque, level = (np.asarray(x, dtype=float) for x in (angle, torque, level))
    distinct = np.unique(np.round(angle, 3))
    if distinct.size < 3 or angle.size < 4:
        raise UserError(f"{source}: column 'angle': isometric rows (|velocity| below the tolerance) at only "
                        f"{distinct.size} angles ({angle.size} rows); Eq. 3 needs 3 or more angles and 4 or "
                        "more rows")
    if np.ptp(angle) < 0.2:
        raise UserError(f"{source}: column 'angle': the isometric rows span only {np.ptp(angle):.3g} rad; "
                        "need 0.2 rad or more to fit Eq. 3's curvature")
    start = np.polyfit(angle, torque / level, 2)[::-1]

    def residual(a):
        return level * _torque_angle(a, angle) - torque

    def jacobian(a):
        positive = (a[0] + a[1] * angle + a[2] * angle ** 2) > 0.0
        return (level * positive)[:, None] * np.column_stack([np.ones_like(angle), angle, angle ** 2])

    return fit_least_squares(residual, start, ("a0", "a1", "a2"), ("N m", "N m/rad", "N m/rad^2"), jac=jacobian,
                             residual_unit="N m")


def fit_torque_velocity(velocity, normalised, *, extensor: bool, b2_model: float,
                        source="isokinetic data") -> tuple[Estimate, bool]:
    """Eq. 4 from normalised isokinetic contractions: (Estimate of b1 [, b2], b2_fitted)."""
    velocity, normalised = np.asarray(velocity, dtype=float), np.asarray(normalised, dtype=float)
    sign = 1.0 if extensor else -1.0
    slope_rows = (normalised > 0.05) & (normalised < 0.98) & (sign * velocity < 0)
    if not slope_rows.any():
        slope_rows = (normalised > 1.0) & (sign * velocity > 0)
    if slope_rows.any():
        w, g = velocity[slope_rows], normalised[slope_rows]
        b1 = float(np.sum(w * (g - 1.0)) / np.sum(w * w))
    else:
        b1 = 0.0
    b1 = sign * max(abs(b1), 1e-3) if b1 * sign <= 0 else b1
    b2 = max(b2_model, float(np.max(normalised)))
    b1_bounds = (0.0, np.inf) if extensor else (-np.inf, 0.0)

    estimate = fit_least_squares(lambda x: _torque_velocity(x[0], x[1], velocity) - normalised, [b1, b2],
                                 ("b1", "b2"), ("s/rad", "-"), lower=[b1_bounds[0], 1.0],
                                 upper=[b1_bounds[1], 10.0], residual_unit="-")
    b1, b2 = estimate.values
    on_cap = int(np.sum(1.0 + b1 * velocity >= b2))
    b2_fitted = on_cap >= 2 and "b2" not in estimate.undetermined()
    if not b2_fitted:
        # the cap is not reached by the data: keep the model's, but never below what the data show
        start_b1 = b1
        b2 = max(b2_model, float(np.max(normalised)))
        estimate = fit_least_squares(lambda x: _torque_velocity(x[0], b2, velocity) - normalised, [start_b1],
                                     ("b1",), ("s/rad",), lower=[b1_bounds[0]], upper=[b1_bounds[1]],
                                     residual_unit="-", fixed={"b2": b2})
        b2 = max(b2, float(np.max(1.0 + estimate["b1"] * velocity)))
        estimate = dataclasses.replace(estimate, fixed=(("b2", b2),))
    if "b1" in estimate.undetermined() or estimate.at_bound[0]:
        direction = "extends (velocity < 0)" if extensor else "flexes (velocity > 0)"
        raise UserError(f"{source}: column 'velocity': the isokinetic rows do not determine b1 (Eq. 4): a "
                        f"{'extensor' if extensor else 'flexor'}'s torque must fall while the joint {direction}; "
                        "check the velocity's sign (flexion velocity, rad/s) and give rows at several speeds")
    return estimate, b2_fitted


def _with_normalisation_error(torque_velocity: Estimate, torque_angle: Estimate, angle, velocity, torque,
                              level) -> Estimate:
    """Widen Eq. 4's covariance by the uncertainty of the normalisation f(angle) (Eq. 3's fit):
    cov(b) + D cov(a) D^T with D = db/da = -(J_b^+ J_a) of the normalised residuals. Without
    it the intervals of b1, b2 would treat the fitted isometric curve as exact."""
    b = torque_velocity.values
    fixed = dict(torque_velocity.fixed)

    def residual(bvec, avec):
        b1, b2 = (bvec[0], bvec[1]) if bvec.size == 2 else (bvec[0], fixed["b2"])
        return _torque_velocity(b1, b2, velocity) - torque / (level * _torque_angle(avec, angle))

    def jacobian(function, x):
        columns = []
        for k in range(x.size):
            h = 1e-6 * max(abs(x[k]), 1e-3)
            up, down = x.copy(), x.copy()
            up[k] += h
            down[k] -= h
            columns.append((function(up) - function(down)) / (2 * h))
        return np.column_stack(columns)

    a = torque_angle.values
    j_b = jacobian(lambda x: residual(x, a), b.copy())
    j_a = jacobian(lambda x: residual(b, x), a.copy())
    sensitivity = -np.linalg.pinv(j_b) @ j_a
    covariance = torque_velocity.covariance + sensitivity @ torque_angle.covariance @ sensitivity.T
    return make_estimate(torque_velocity.names, torque_velocity.units, b, covariance, dof=torque_velocity.dof,
                         samples=torque_velocity.samples, rms=torque_velocity.rms, at_bound=torque_velocity.at_bound,
                         residual_unit=torque_velocity.residual_unit, fixed=fixed)


def fit_isokinetic(subject: Subject, muscle: str, angle, velocity, torque, level=1.0, *,
                   tolerance: float = DEFAULT_TOLERANCE, source: str = "isokinetic data") -> IsokineticFit:
    """Fit Eq. 3 and Eq. 4 of `muscle` (one of MUSCLES); see the module docstring.

    angle (n,) rad; velocity (n,) rad/s flexion; torque (n,) N m >= 0; level scalar or (n,) in (0, 1].
    """
    if muscle not in MUSCLES:
        raise UserError(f"--muscle: expected one of {', '.join(MUSCLES)}, got {muscle!r}")
    angle, velocity, torque = (np.asarray(x, dtype=float) for x in (angle, velocity, torque))
    level = np.broadcast_to(np.asarray(level, dtype=float), angle.shape).copy()
    isometric = np.abs(velocity) < tolerance
    torque_angle = fit_torque_angle(angle[isometric], torque[isometric], level[isometric], source=source)
    moving = ~isometric
    if moving.sum() < 2 or np.unique(np.round(velocity[moving], 3)).size < 2:
        raise UserError(f"{source}: column 'velocity': only {int(moving.sum())} isokinetic rows (|velocity| >= "
                        f"{tolerance} rad/s) at {np.unique(np.round(velocity[moving], 3)).size} speeds; Eq. 4 needs "
                        "contractions at 2 or more speeds")
    a = torque_angle.values
    grid = np.linspace(angle[isometric].min(), angle[isometric].max(), 200)
    peak = float(np.max(_torque_angle(a, grid)))
    f = _torque_angle(a, angle)
    used = moving & (f >= MIN_NORMALISED * peak)
    if used.sum() < 2:
        raise UserError(f"{source}: column 'angle': only {int(used.sum())} isokinetic rows lie where the isometric "
                        f"torque (Eq. 3) is at least {MIN_NORMALISED:.0%} of its peak; record them near the peak")
    normalised = np.full(angle.shape, np.nan)
    normalised[used] = torque[used] / (level[used] * f[used])
    torque_velocity, b2_fitted = fit_torque_velocity(velocity[used], normalised[used],
                                                     extensor=muscle.endswith("extensor"),
                                                     b2_model=subject.muscles.muscle(muscle).torque_velocity[1],
                                                     source=source)
    torque_velocity = _with_normalisation_error(torque_velocity, torque_angle, angle[used], velocity[used],
                                                torque[used], level[used])
    b1 = torque_velocity["b1"]
    b2 = torque_velocity["b2"] if b2_fitted else dict(torque_velocity.fixed)["b2"]
    old = subject.muscles.muscle(muscle)
    new = dataclasses.replace(old, torque_angle=tuple(float(x) for x in a), torque_velocity=(float(b1), float(b2)))
    fitted = dataclasses.replace(subject, muscles=dataclasses.replace(subject.muscles, **{muscle: new}))
    errors = standard_errors(torque_angle, {a: f"muscles.{muscle}.{a}" for a in ("a0", "a1", "a2")})
    errors.update(standard_errors(torque_velocity, {b: f"muscles.{muscle}.{b}"
                                                    for b in (("b1", "b2") if b2_fitted else ("b1",))}))
    if not b2_fitted:
        errors[f"muscles.{muscle}.b2"] = None
    fitted = fitted.with_uncertainty(errors)
    changed = [f"muscles.{muscle}.torque_angle", f"muscles.{muscle}.torque_velocity"]
    return IsokineticFit(muscle=muscle, torque_angle=torque_angle, torque_velocity=torque_velocity,
                         b2_fitted=b2_fitted, subject=fitted, angle=angle, velocity=velocity, torque=torque,
                         level=level, isometric=isometric, used=used, normalised=normalised, changed=tuple(changed))
