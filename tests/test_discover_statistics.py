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


def test_the_noise_test_holds_its_level_on_white_noise_and_sees_a_smooth_error_of_a_fifth_of_it():
    """The residual-vs-noise test of the verdict: 200 residuals of white noise alone (5 trials
    of 20 s, hip and knee) are called consistent at about its level (0.01); a slow error of
    0.1 deg RMS (a fifth of the 0.5 deg noise) is seen every time."""
    from fesloop.analysis.discover.statistics import noise_level
    from fesloop.analysis.discover.verdict import noise_test

    rng = np.random.default_rng(6)
    t = np.arange(0.0, 20.0, 0.01)
    sigma = np.radians(0.5)
    names = [f"trial_{k}" for k in range(5)]
    rejected = missed = 0
    draws = 200
    for _ in range(draws):
        noise = [sigma * rng.standard_normal((t.size, 2)) for _ in names]
        rejected += not noise_test(names, noise, noise_level(np.vstack(noise)))["consistent"]
    for _ in range(20):
        slow = np.radians(0.1) * np.sqrt(2) * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 6))[:, None]
        residuals = [sigma * rng.standard_normal((t.size, 2)) + slow for _ in names]
        check = noise_test(names, residuals, noise_level(np.vstack(residuals)))
        missed += check["consistent"]
    assert rejected / draws <= 0.04, rejected  # 2.5 % of 400 draws (nominal 1 %)
    assert missed == 0
    assert check["excess_rms_deg"] < 0.2 and check["per_trial"][0]["trial"] == "trial_0"


def test_named_effects_are_accepted_only_if_the_residual_is_the_noise_or_they_explain_a_third_of_the_misfit():
    """The acceptance of `verdict`, on the confusion benchmark's numbers: the moment-arm case's
    friction (held out 6.83 -> 6.50 deg, noise 0.5 deg: 9 % of the misfit above the noise) is
    refused; Dahl's hysteresis (1.16 -> 0.89 deg: 0.77x the RMS, but 51 % above the noise) is
    kept; the noise alone suffices; the line is at a third."""
    from fesloop.analysis.discover.verdict import MIN_EXPLAINED, acceptance, verdict

    refused = acceptance(("joint_friction",), False, 6.83, 6.50, 0.5)
    assert not refused["accepted"] and refused["explained_above_noise"] == pytest.approx(0.095, abs=0.005)
    assert "9 %" in refused["reason"] and "not consistent with the noise" in refused["reason"]
    dahl = acceptance(("passive_hysteresis",), False, 1.16, 0.89, 0.5)
    assert dahl["accepted"] and dahl["explained_above_noise"] == pytest.approx(0.51, abs=0.01)
    baseline, noise = 2.0, 0.5
    at_line = (noise ** 2 + (1 - MIN_EXPLAINED) * (baseline ** 2 - noise ** 2)) ** 0.5
    assert acceptance(("fatigue",), False, baseline, at_line * 0.999, noise)["accepted"]
    assert not acceptance(("fatigue",), False, baseline, at_line * 1.001, noise)["accepted"]
    assert acceptance(("fatigue",), True, 4.0, 3.9, 0.5)["accepted"]  # the noise alone suffices
    assert not acceptance(("fatigue",), False, 0.5, 0.4, 0.5)["accepted"]  # nothing above the noise to explain
    # nothing accepted: never 'none', even when the given model's residual passes the noise test
    assert verdict((), True, [], partial=True) == "unexplained"
    assert verdict((), True, []) == "none" and verdict(("fatigue",), False, []) == "fatigue"


def test_sequentially_thresholded_least_squares_finds_the_few_features_of_a_sparse_law():
    """y = -2.5 tanh(v / 0.05) + 0.8 v|v| + noise among ten candidate features, several of them
    correlated with the true ones: the leave-one-group-out threshold keeps exactly the two."""
    from fesloop.analysis.discover.sparse import sparse_fit, stlsq

    rng = np.random.default_rng(7)
    n, groups = 6000, np.repeat(np.arange(6), 1000)
    v = np.sin(np.linspace(0, 60, n)) * 2.0 + 0.1 * rng.standard_normal(n)
    angle = np.cumsum(v) * 0.01
    X = np.column_stack([np.ones(n), angle, v, np.tanh(v / 0.05), v * np.abs(v), angle ** 2,
                         rng.standard_normal(n), np.sin(angle), v ** 3, np.cos(angle)])
    y = -2.5 * X[:, 3] + 0.8 * X[:, 4] + 1.0 * rng.standard_normal(n)
    fit = sparse_fit(X, y, groups)
    assert list(fit.support) == [3, 4], fit.coefficients
    assert fit.coefficients[3] == pytest.approx(-2.5, rel=0.05) and fit.coefficients[4] == pytest.approx(0.8, rel=0.1)
    assert fit.cv_rms == pytest.approx(1.0, rel=0.05) and fit.null_cv_rms > 1.5  # down to the noise
    assert np.count_nonzero(stlsq(X, y, threshold=1e9)) == 0  # above every coefficient: nothing kept
    # pure noise: nothing predicts a group from the others
    assert sparse_fit(X, rng.standard_normal(n), groups).support.size == 0


def test_a_base_parameters_prior_comes_from_the_subject_files_uncertainty_or_the_stated_default():
    from fesloop.analysis.discover.prior import DEFAULT_RELATIVE_SD
    from fesloop.analysis.discover.space import ModelSpace
    from fesloop.leg import load_subject

    plain = load_subject("default")
    known = plain.with_uncertainty({"passive.knee.viscosity": 0.02, "muscles.knee_extensor.a0": 3.0,
                                    "muscles.knee_extensor.a1": 4.0})
    priors = {p.name: p.prior_sd for p in ModelSpace(known).parameters}
    defaults = {p.name: p.prior_sd for p in ModelSpace(plain).parameters}
    assert priors["base.knee_viscosity"] == 0.02
    assert defaults["base.knee_viscosity"] == pytest.approx(DEFAULT_RELATIVE_SD["viscosity"] * 0.3)
    # a strength scale s on a0 = 30 +- 3 and a1 = 40 +- 4 N m: each says s = 1 +- 0.1; together 0.1 / sqrt(2)
    assert priors["base.knee_extensor_strength_scale"] == pytest.approx(0.1 / np.sqrt(2))
    assert priors["base.hip_flexor_strength_scale"] == DEFAULT_RELATIVE_SD["strength_scale"]
    assert all(p.prior_sd is None for p in ModelSpace(plain, ("fatigue",)).parameters if p.effect == "fatigue")
