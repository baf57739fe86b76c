"""The statistics of simulation residuals: noise level, effective sample size, a likelihood-ratio
test that respects a bound, and bootstrap intervals.

Simulation residuals are not independent samples: a model error shows as a slow curve, so
consecutive residuals are strongly correlated. Every count of samples in a test or an interval
here is the effective one (`effective_samples`), or the test would see significance in every
wiggle.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["noise_level", "effective_samples", "likelihood_ratio_test", "bootstrap_rms", "bootstrap_pooled_rms",
           "correlation_band"]


def noise_level(residuals: np.ndarray) -> float:
    """Standard deviation of the white part of residuals (n,) or (n, k), from first differences:
    a smooth model error barely changes from sample to sample, white noise adds 2 sigma^2 to
    every difference's variance. Median-based, so stimulation onsets do not inflate it."""
    r = np.asarray(residuals, dtype=float)
    r = r.reshape(r.shape[0], -1)
    d = np.diff(r, axis=0).ravel()
    if d.size == 0:
        return float("nan")
    # MAD of a zero-mean normal is 0.6745 sigma; the difference has sigma * sqrt(2)
    return float(np.median(np.abs(d - np.median(d))) / 0.6745 / math.sqrt(2.0))


def autocorrelation_time(series: np.ndarray, max_lag: int | None = None) -> float:
    """1 + 2 sum of the autocorrelation up to its first lag below 0.05 (Geyer's initial
    positive sequence, truncated): how many samples one independent sample is worth."""
    x = np.asarray(series, dtype=float)
    x = x - x.mean()
    n = x.size
    if n < 4 or not np.any(x):
        return 1.0
    max_lag = min(n // 4, 2000) if max_lag is None else max_lag
    size = 1 << int(math.ceil(math.log2(2 * n)))
    spectrum = np.fft.rfft(x, size)
    acf = np.fft.irfft(spectrum * np.conj(spectrum), size)[: max_lag + 1]
    acf = acf / acf[0]
    tau = 1.0
    for lag in range(1, max_lag + 1):
        if acf[lag] < 0.05:
            break
        tau += 2.0 * acf[lag]
    return float(tau)


def effective_samples(residuals: np.ndarray) -> float:
    """Effective number of independent samples in residuals (n, k): per column n / tau, summed."""
    r = np.asarray(residuals, dtype=float)
    r = r.reshape(r.shape[0], -1)
    return float(sum(r.shape[0] / autocorrelation_time(r[:, j]) for j in range(r.shape[1])))


def likelihood_ratio_test(sse_null: float, sse_alternative: float, effective_n: float, switches: int,
                          nuisance: int) -> tuple[float, float]:
    """(statistic, p-value) of the nested test that `switches` parameters sit at their bound.

    statistic = n_eff ln(SSE0 / SSE1) (Gaussian errors, variance profiled out). Under the null
    a switch sits on the boundary of its range, so the statistic follows a chi-bar-square: a
    binomial(switches, 1/2) mixture of chi-square laws, here with `nuisance` degrees of freedom
    added to each (parameters that only matter when the effect is on: counting them keeps the
    test on the safe side of the Davies problem).
    """
    from scipy import stats

    if not (sse_alternative > 0.0 and sse_null > 0.0):
        return 0.0, 1.0
    statistic = max(0.0, effective_n * math.log(sse_null / sse_alternative))
    p_value = 0.0
    for j in range(switches + 1):
        weight = math.comb(switches, j) / 2.0 ** switches
        dof = j + nuisance
        p_value += weight * (float(stats.chi2.sf(statistic, dof)) if dof > 0 else float(statistic <= 0.0))
    return statistic, min(1.0, p_value)


def bootstrap_rms(residuals: np.ndarray, rng: np.random.Generator, *, draws: int = 400,
                  level: float = 0.95) -> tuple[float, float]:
    """95 % interval of the RMS of residuals (n, k) by a moving-block bootstrap, with blocks as
    long as the residuals' autocorrelation time (so slow errors are resampled whole)."""
    r = np.asarray(residuals, dtype=float)
    r = r.reshape(r.shape[0], -1)
    n = r.shape[0]
    squared = np.sum(r ** 2, axis=1)
    block = int(min(max(1, math.ceil(max(autocorrelation_time(r[:, j]) for j in range(r.shape[1])))), n))
    blocks = int(math.ceil(n / block))
    starts = rng.integers(0, n - block + 1, size=(draws, blocks))
    cumulative = np.concatenate([[0.0], np.cumsum(squared)])
    sums = (cumulative[starts + block] - cumulative[starts]).sum(axis=1)
    rms = np.sqrt(sums / (blocks * block * r.shape[1]))
    tail = (1.0 - level) / 2.0
    return float(np.quantile(rms, tail)), float(np.quantile(rms, 1.0 - tail))


def bootstrap_pooled_rms(sums_of_squares: np.ndarray, counts: np.ndarray, rng: np.random.Generator, *,
                         draws: int = 2000, level: float = 0.95) -> tuple[float, float]:
    """95 % interval of a pooled RMS over trials, resampling whole trials."""
    sums_of_squares = np.asarray(sums_of_squares, dtype=float)
    counts = np.asarray(counts, dtype=float)
    k = sums_of_squares.size
    if k < 2:
        value = float(np.sqrt(sums_of_squares.sum() / counts.sum()))
        return value, value
    picks = rng.integers(0, k, size=(draws, k))
    rms = np.sqrt(sums_of_squares[picks].sum(axis=1) / counts[picks].sum(axis=1))
    tail = (1.0 - level) / 2.0
    return float(np.quantile(rms, tail)), float(np.quantile(rms, 1.0 - tail))


def correlation_band(x: np.ndarray, y: np.ndarray, level: float = 0.95) -> tuple[float, float]:
    """(correlation of x and y, half-width of its band under no correlation), the band widened
    for autocorrelation (Bartlett: var r = (1/n) sum_k rho_x(k) rho_y(k), approximated by the
    product of the two autocorrelation times over n)."""
    from scipy import stats

    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    if x.size < 4 or np.std(x) == 0.0 or np.std(y) == 0.0:
        return 0.0, 1.0
    r = float(np.corrcoef(x, y)[0, 1])
    tau = math.sqrt(autocorrelation_time(x) * autocorrelation_time(y))
    half = float(stats.norm.ppf(0.5 + level / 2.0)) * math.sqrt(tau / x.size)
    return r, min(1.0, half)
