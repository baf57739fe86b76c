"""Nonlinear least squares with honest 95 % confidence intervals, shared by every fit here.

`fit_least_squares(residual, x0, ...)` runs `scipy.optimize.least_squares` and returns an
`Estimate`: the values, their standard errors and 95 % intervals from the Jacobian at the
solution, covariance = s^2 (J^T J)^-1 with s^2 = sum(r^2) / (n - p), intervals value +- t(0.975,
n - p) * standard error, and the correlation matrix. Directions the data do not determine at all
(a zero singular value of the column-scaled Jacobian) get an infinite error, not a pseudo-inverse's
small one; nearly collinear pairs (|r| > 0.95) are listed by `Estimate.collinear`. The intervals
are the linearised (Wald) ones: they assume the model is right and the noise independent and of
one size; near a bound or for strongly nonlinear parameters they are approximate.

Units are whatever the residual is in; each parameter carries its unit as a label.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fesloop.progress import step

__all__ = ["Estimate", "fit_least_squares", "make_estimate", "covariance_from_jacobian", "COLLINEAR"]

COLLINEAR = 0.95
"""|correlation| above which two parameters are reported as nearly collinear."""


@dataclass(frozen=True)
class Estimate:
    """Fitted parameters with their uncertainty.

    names, units (p,); values, stderr (p,); intervals (p, 2) 95 % [low, high]; covariance (p, p)
    (inf where undetermined); correlation (p, p) (NaN where undetermined); at_bound (p,) True
    where the solution sits on a bound (the interval is then unreliable); rms: residual root
    mean square (in residual_unit); samples n and dof = n - p; fixed: the names and values of
    parameters held, not fitted.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    intervals: np.ndarray
    covariance: np.ndarray
    correlation: np.ndarray
    at_bound: tuple[bool, ...]
    rms: float
    samples: int
    dof: int
    residual_unit: str = ""
    fixed: tuple[tuple[str, float], ...] = ()

    def __post_init__(self):
        p = len(self.names)
        for label, array, shape in (("values", self.values, (p,)), ("stderr", self.stderr, (p,)),
                                    ("intervals", self.intervals, (p, 2)), ("covariance", self.covariance, (p, p)),
                                    ("correlation", self.correlation, (p, p))):
            if np.shape(array) != shape:
                raise ValueError(f"Estimate.{label} has shape {np.shape(array)}, expected {shape}")
        if len(self.units) != p or len(self.at_bound) != p:
            raise ValueError("Estimate: names, units and at_bound differ in length")

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no fitted parameter {name!r} (fitted: {', '.join(self.names)})") from None

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.index(name)])

    def interval(self, name: str) -> tuple[float, float]:
        low, high = self.intervals[self.index(name)]
        return float(low), float(high)

    def collinear(self, threshold: float = COLLINEAR) -> list[tuple[str, str, float]]:
        """Pairs (a, b, r) with |r| > threshold, the most correlated first."""
        pairs = []
        for i in range(len(self.names)):
            for j in range(i + 1, len(self.names)):
                r = self.correlation[i, j]
                if np.isfinite(r) and abs(r) > threshold:
                    pairs.append((self.names[i], self.names[j], float(r)))
        return sorted(pairs, key=lambda pair: -abs(pair[2]))

    def undetermined(self) -> list[str]:
        """Names whose standard error is infinite (the data say nothing about them)."""
        return [n for n, e in zip(self.names, self.stderr) if not np.isfinite(e)]

    def as_dict(self) -> dict:
        """JSON-ready: per parameter value, stderr, ci95, unit, at_bound; rms, samples, collinear."""
        def number(x):
            return float(x) if np.isfinite(x) else None

        return {
            "parameters": {name: {"value": number(v), "stderr": number(e), "ci95": [number(lo), number(hi)],
                                  "unit": unit, "at_bound": bool(b)}
                           for name, unit, v, e, (lo, hi), b in zip(self.names, self.units, self.values,
                                                                     self.stderr, self.intervals, self.at_bound)},
            "fixed": dict(self.fixed),
            "rms": number(self.rms),
            "residual_unit": self.residual_unit,
            "samples": self.samples,
            "dof": self.dof,
            "collinear": [{"a": a, "b": b, "r": r} for a, b, r in self.collinear()],
            "undetermined": self.undetermined(),
        }


def standard_errors(estimate: Estimate, subject_names: dict[str, str]) -> dict[str, float | None]:
    """The standard errors a subject file keeps (`Subject.with_uncertainty`): estimate name ->
    subject parameter name in `subject_names`. None where the data did not determine a value or
    it sits on a bound (its interval is then unreliable): the refitted value has no identified
    error, and an old one no longer applies."""
    out = {}
    for name, subject_name in subject_names.items():
        i = estimate.index(name)
        error = float(estimate.stderr[i])
        out[subject_name] = error if np.isfinite(error) and error > 0.0 and not estimate.at_bound[i] else None
    return out


def covariance_from_jacobian(jacobian: np.ndarray, residuals: np.ndarray, n_params: int | None = None):
    """(covariance (p, p), s^2) from the Jacobian (n, p) and the residuals (n,) at a solution.

    covariance = s^2 (J^T J)^-1, computed through the SVD of the column-scaled Jacobian;
    a direction with a singular value below 1e-10 of the largest makes every parameter that
    takes part in it infinitely uncertain.
    """
    jacobian = np.asarray(jacobian, dtype=float)
    n, p = jacobian.shape
    p = p if n_params is None else n_params
    dof = max(n - p, 1)
    s2 = float(np.sum(np.asarray(residuals, dtype=float) ** 2) / dof)
    norms = np.linalg.norm(jacobian, axis=0)
    safe = np.where(norms > 0.0, norms, 1.0)
    _, singular, vt = np.linalg.svd(jacobian / safe, full_matrices=False)
    good = singular > 1e-10 * (singular[0] if singular.size and singular[0] > 0 else 1.0)
    inverse = (vt[good].T / singular[good] ** 2) @ vt[good]
    covariance = s2 * inverse / np.outer(safe, safe)
    lost = np.zeros(jacobian.shape[1], dtype=bool)
    lost |= norms == 0.0
    for k in np.flatnonzero(~good):
        lost |= np.abs(vt[k]) > 1e-6
    covariance[lost, :] = np.inf
    covariance[:, lost] = np.inf
    return covariance, s2


def fit_least_squares(residual: Callable[[np.ndarray], np.ndarray], x0: Sequence[float], names: Sequence[str],
                      units: Sequence[str], *, lower: Sequence[float] | None = None,
                      upper: Sequence[float] | None = None, jac="2-point", residual_unit: str = "",
                      fixed: dict[str, float] | None = None, **options) -> Estimate:
    """Minimise sum(residual(x)^2) from x0 within [lower, upper]; the fit and its intervals.

    residual maps the parameter vector (p,) to residuals (n,); jac is a callable (p,) -> (n, p)
    or a finite-difference scheme; options go to `scipy.optimize.least_squares`.
    """
    from scipy import optimize

    x0 = np.asarray(x0, dtype=float)
    p = x0.size
    lower = np.full(p, -np.inf) if lower is None else np.asarray(lower, dtype=float)
    upper = np.full(p, np.inf) if upper is None else np.asarray(upper, dtype=float)
    # least_squares wants x0 strictly inside finite bounds
    span = np.where(np.isfinite(upper - lower), upper - lower, np.maximum(np.abs(x0), 1.0))
    x0 = np.clip(x0, lower + 1e-9 * span, upper - 1e-9 * span)
    options.setdefault("x_scale", "jac")
    options.setdefault("xtol", 1e-12)
    options.setdefault("ftol", 1e-12)
    options.setdefault("gtol", 1e-12)
    options.setdefault("max_nfev", 2000 * p)
    result = optimize.least_squares(_counted(residual), x0, jac=jac, bounds=(lower, upper), **options)
    residuals = result.fun
    n = residuals.size
    covariance, _ = covariance_from_jacobian(result.jac, residuals)
    dof = max(n - p, 1)
    tolerance = 1e-6 * np.maximum(np.abs(result.x), 1e-3)
    at_bound = tuple(bool(v - lo <= t or hi - v <= t) for v, lo, hi, t in zip(result.x, lower, upper, tolerance))
    return make_estimate(names, units, result.x, covariance, dof=dof, samples=n,
                         rms=float(np.sqrt(np.mean(residuals ** 2))), at_bound=at_bound,
                         residual_unit=residual_unit, fixed=fixed)


def _counted(residual):
    """`residual` reporting its evaluations to the command's progress display, if one is open."""
    evaluations = 0

    def counted(x):
        nonlocal evaluations
        evaluations += 1
        step("least squares: model evaluations", done=evaluations)
        return residual(x)
    return counted


def make_estimate(names, units, values, covariance, *, dof: int, samples: int, rms: float = float("nan"),
                  at_bound=None, residual_unit: str = "", fixed: dict[str, float] | None = None) -> Estimate:
    """An `Estimate` from values (p,) and their covariance (p, p): errors, 95 % t intervals with
    `dof` degrees of freedom, correlations. Also for quantities derived by the delta method."""
    from scipy import stats

    values = np.asarray(values, dtype=float)
    covariance = np.asarray(covariance, dtype=float)
    stderr = np.sqrt(np.clip(np.diag(covariance), 0.0, np.inf))
    half = stats.t.ppf(0.975, max(dof, 1)) * stderr
    intervals = np.column_stack([values - half, values + half])
    with np.errstate(invalid="ignore", divide="ignore"):
        correlation = covariance / np.outer(stderr, stderr)
    correlation[~np.isfinite(correlation)] = np.nan
    np.fill_diagonal(correlation, np.where(np.isfinite(stderr) & (stderr > 0), 1.0, np.nan))
    at_bound = tuple(False for _ in values) if at_bound is None else tuple(at_bound)
    return Estimate(names=tuple(names), units=tuple(units), values=values, stderr=stderr, intervals=intervals,
                    covariance=covariance, correlation=correlation, at_bound=at_bound, rms=rms,
                    samples=int(samples), dof=int(max(dof, 1)), residual_unit=residual_unit,
                    fixed=tuple((fixed or {}).items()))
