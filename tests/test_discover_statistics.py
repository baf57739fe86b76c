"""The statistics under `fesloop discover`: each checked against a case with a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from fesloop.analysis.discover.statistics import (autocorrelation_time, bootstrap_rms, correlation_band,
                                                  effective_samples, likelihood_ratio_test, noise_level)


def _ar1(rng, n, phi):
    x = np.zeros(n)
    e = rng.standard_normal(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + e[k]
    return x


def test_noise_level_sees_the_white_noise_under_a_smooth_model_error():
    rng = np.random.default_rng(0)
    t = np.arange(0, 60, 0.01)
    smooth = np.radians(3.0) * np.sin(2 * np.pi * 0.2 * t) * np.exp(-t / 20)
    white = np.radians(0.5) * rng.standard_normal(t.size)
    assert noise_level(smooth + white) == pytest.approx(np.radians(0.5), rel=0.05)
    assert noise_level(smooth) < np.radians(0.01)


def test_effective_samples_of_an_ar1_series_follow_its_correlation_time():
    rng = np.random.default_rng(1)
    phi = 0.9
    x = _ar1(rng, 200_000, phi)
    expected = (1 + phi) / (1 - phi)  # 19
    assert autocorrelation_time(x) == pytest.approx(expected, rel=0.15)
    assert effective_samples(rng.standard_normal((5000, 2))) == pytest.approx(10_000, rel=0.1)


def test_the_bounded_likelihood_ratio_test_holds_its_level_under_the_null():
    """y = theta x + noise with theta >= 0 and true theta = 0: half of the fits sit on the bound;
    the chi-bar-square p-value must reject about 5 % at 0.05 (a plain chi-square would give 2.5 %,
    ignoring the bound 10 %)."""
    rng = np.random.default_rng(2)
    n, rejections, trials = 400, 0, 4000
    x = rng.standard_normal(n)
    for _ in range(trials):
        y = rng.standard_normal(n)
        theta = max(0.0, float(x @ y / (x @ x)))
        sse0, sse1 = float(y @ y), float(np.sum((y - theta * x) ** 2))
        _, p = likelihood_ratio_test(sse0, sse1, n, switches=1, nuisance=0)
        rejections += p < 0.05
    assert rejections / trials == pytest.approx(0.05, abs=0.012)


def test_the_test_finds_a_real_effect():
    rng = np.random.default_rng(3)
    n = 400
    x = rng.standard_normal(n)
    y = 0.4 * x + rng.standard_normal(n)
    theta = float(x @ y / (x @ x))
    _, p = likelihood_ratio_test(float(y @ y), float(np.sum((y - theta * x) ** 2)), n, 1, 0)
    assert p < 1e-6, p


def test_a_block_bootstrap_interval_covers_the_rms_of_correlated_residuals():
    rng = np.random.default_rng(4)
    covered = 0
    for _ in range(60):
        r = _ar1(rng, 3000, 0.95)[:, None] * 0.1
        low, high = bootstrap_rms(r, rng, draws=300)
        covered += low <= 0.1 * np.sqrt(1 / (1 - 0.95 ** 2)) <= high
    assert covered / 60 >= 0.8  # a 95 % interval; i.i.d. resampling covers far less on such data


def test_the_correlation_band_holds_its_level_for_autocorrelated_series():
    """Independent slow series correlate by chance far beyond the white-noise band; the widened
    band flags about 5 % of them."""
    rng = np.random.default_rng(5)
    flagged = flagged_white = 0
    pairs = 120
    for _ in range(pairs):
        a, b = _ar1(rng, 2000, 0.98), _ar1(rng, 2000, 0.98)
        r, band = correlation_band(a, b)
        flagged += abs(r) > band
        flagged_white += abs(r) > 1.96 / np.sqrt(2000)
    assert flagged / pairs <= 0.12
    assert flagged_white / pairs >= 0.4
