"""Sparse regression: sequentially thresholded least squares (STLSQ, the regression of SINDy),
with its threshold chosen by leave-one-group-out error. numpy only.

`stlsq(X, y, threshold)`: least squares of y on the columns of X, then again on the columns
whose coefficient (on standardised columns: the torque one SD of the feature makes) is at
least `threshold`, until the set stops changing (Brunton, Proctor & Kutz 2016).
`sparse_fit(X, y, groups)`: the threshold from a grid, the one whose support predicts each
group (a trial) best from the others, then the sparsest support within one standard error
of that (the one-standard-error rule: the grid's smallest error is itself noisy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["stlsq", "sparse_fit", "SparseFit"]


def _solve(X: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(X, y, rcond=None)[0]


def stlsq(X: np.ndarray, y: np.ndarray, threshold: float, *, max_terms: int | None = None,
          iterations: int = 20) -> np.ndarray:
    """Coefficients (p,) of y (n,) on X (n, p), those of standardised size below `threshold`
    (y's unit) set to zero; at most `max_terms` kept (the largest)."""
    scale = X.std(axis=0)
    scale = np.where(scale > 0.0, scale, 1.0)
    Z = X / scale
    keep = np.ones(X.shape[1], dtype=bool)
    coefficients = np.zeros(X.shape[1])
    for _ in range(iterations):
        coefficients = np.zeros(X.shape[1])
        if keep.any():
            coefficients[keep] = _solve(Z[:, keep], y)
        size = np.abs(coefficients)
        new = size >= threshold
        if max_terms is not None and new.sum() > max_terms:
            new &= size >= np.sort(size)[-max_terms]
        if np.array_equal(new, keep):
            break
        keep = new
    coefficients[~keep] = 0.0
    return coefficients / scale


@dataclass(frozen=True)
class SparseFit:
    """coefficients (p,) in y's unit per feature unit; threshold (y's unit, on standardised
    columns); cv_rms: leave-one-group-out RMS error of y at it; null_cv_rms: of predicting 0."""

    coefficients: np.ndarray
    threshold: float
    cv_rms: float
    null_cv_rms: float

    @property
    def support(self) -> np.ndarray:
        return np.flatnonzero(self.coefficients)


def _cv_errors(X, y, groups, threshold, max_terms) -> np.ndarray:
    """Squared error of each group predicted by the fit on the other groups."""
    out = []
    for g in np.unique(groups):
        test = groups == g
        coefficients = stlsq(X[~test], y[~test], threshold, max_terms=max_terms)
        out.append(float(np.sum((y[test] - X[test] @ coefficients) ** 2)))
    return np.array(out)


def sparse_fit(X: np.ndarray, y: np.ndarray, groups: np.ndarray, *, max_terms: int = 3,
               grid: int = 16) -> SparseFit:
    """STLSQ of y on X at the threshold chosen by leave-one-group-out error (see the module)."""
    X = np.asarray(X, dtype=float)
    y = np.asarray(y, dtype=float)
    groups = np.asarray(groups)
    scale = np.where(X.std(axis=0) > 0.0, X.std(axis=0), 1.0)
    full = np.abs(_solve(X / scale, y))
    top = float(full.max()) if full.size else 0.0
    null_errors = np.array([float(np.sum(y[groups == g] ** 2)) for g in np.unique(groups)])
    n = y.size
    if top == 0.0:
        return SparseFit(np.zeros(X.shape[1]), 0.0, float(np.sqrt(null_errors.sum() / n)),
                         float(np.sqrt(null_errors.sum() / n)))
    thresholds = top * np.logspace(-3, 0, grid)[::-1] * 1.0001  # the largest keeps at most one term
    errors = [_cv_errors(X, y, groups, t, max_terms) for t in thresholds]
    totals = np.array([e.sum() for e in errors])
    best = int(np.argmin(totals))
    # one standard error of the best total over groups: the sparsest (largest threshold) within it
    k = errors[best].size
    spread = float(np.std(errors[best]) * np.sqrt(k))
    chosen = next(i for i in range(len(thresholds)) if totals[i] <= totals[best] + spread)
    if totals[chosen] >= null_errors.sum():
        return SparseFit(np.zeros(X.shape[1]), float(thresholds[chosen]), float(np.sqrt(null_errors.sum() / n)),
                         float(np.sqrt(null_errors.sum() / n)))
    coefficients = stlsq(X, y, float(thresholds[chosen]), max_terms=max_terms)
    return SparseFit(coefficients, float(thresholds[chosen]), float(np.sqrt(totals[chosen] / n)),
                     float(np.sqrt(null_errors.sum() / n)))
