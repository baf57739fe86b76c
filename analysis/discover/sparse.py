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


def _solve(X: np.ndarray, y: np.ndarray, rows: int | None = None) -> np.ndarray:
    """Least squares; rows: of the problem X stands for (a compressed one, `_Compressed`), whose
    size sets lstsq's cutoff for small singular values as it would for the rows themselves."""
    rcond = None if rows is None else np.finfo(float).eps * max(rows, X.shape[1])
    return np.linalg.lstsq(X, y, rcond=rcond)[0]


def stlsq(X: np.ndarray, y: np.ndarray, threshold: float, *, max_terms: int | None = None,
          iterations: int = 20, _scale: np.ndarray | None = None, _rows: int | None = None) -> np.ndarray:
    """Coefficients (p,) of y (n,) on X (n, p), those of standardised size below `threshold`
    (y's unit) set to zero; at most `max_terms` kept (the largest)."""
    scale = X.std(axis=0) if _scale is None else _scale
    scale = np.where(scale > 0.0, scale, 1.0)
    Z = X / scale
    keep = np.ones(X.shape[1], dtype=bool)
    coefficients = np.zeros(X.shape[1])
    for _ in range(iterations):
        coefficients = np.zeros(X.shape[1])
        if keep.any():
            coefficients[keep] = _solve(Z[:, keep], y, _rows)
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


class _Compressed:
    """Each group's rows of (X, y) reduced to p: X_g = Q_g R_g, and Q_g' y_g. Stacked over the
    groups a fold trains on, (R, Q'y) is a least-squares problem with the same normal
    equations, singular values and solution as the fold's own rows (and the columns' SDs come
    from per-group counts, means and squared deviations): the leave-one-group-out STLSQ, which
    solved 16 thresholds x 8 groups x its iterations on some 40,000 rows each (most of an
    out-of-catalogue case's time), solves the same problems on 7 p rows."""

    def __init__(self, X: np.ndarray, y: np.ndarray, groups: np.ndarray):
        self.labels = np.unique(groups)
        self.tests = [groups == g for g in self.labels]
        self.R, self.z, self.count, self.mean, self.m2 = [], [], [], [], []
        for test in self.tests:
            q, r = np.linalg.qr(X[test])
            self.R.append(r)
            self.z.append(q.T @ y[test])
            self.count.append(int(test.sum()))
            self.mean.append(X[test].mean(axis=0))
            self.m2.append(((X[test] - self.mean[-1]) ** 2).sum(axis=0))

    def without(self, k: int):
        """(R, z, the columns' SDs, rows) of every group but the k-th."""
        rest = [i for i in range(len(self.labels)) if i != k]
        n = sum(self.count[i] for i in rest)
        mean = sum(self.count[i] * self.mean[i] for i in rest) / n
        m2 = sum(self.m2[i] + self.count[i] * (self.mean[i] - mean) ** 2 for i in rest)  # Chan et al.
        return (np.vstack([self.R[i] for i in rest]), np.concatenate([self.z[i] for i in rest]),
                np.sqrt(m2 / n), n)


def _cv_errors(X, y, groups, threshold, max_terms, compressed: _Compressed | None = None) -> np.ndarray:
    """Squared error of each group predicted by the fit on the other groups."""
    compressed = compressed or _Compressed(X, y, groups)
    out = []
    for k, test in enumerate(compressed.tests):
        R, z, scale, rows = compressed.without(k)
        coefficients = stlsq(R, z, threshold, max_terms=max_terms, _scale=scale, _rows=rows)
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
    compressed = _Compressed(X, y, groups)
    errors = [_cv_errors(X, y, groups, t, max_terms, compressed) for t in thresholds]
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
