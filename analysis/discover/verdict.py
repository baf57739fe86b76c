"""Whether the final model's residual is the measurement noise, and the verdict that follows.

The test (`noise_test`), on the residuals of every trial discover was given, hip and knee:
- variance: the residual's mean square against the noise variance sigma^2 estimated from the
  same residuals' first differences (`statistics.noise_level`, which a smooth model error does
  not reach); under the noise alone their ratio R is 1 with variance `RATIO_VARIANCE` / N
  (N angle samples; measured on white noise: 4.7, the median-based sigma's own spread included);
  one-sided z = (R - 1) / sqrt(4.7 / N);
- whiteness: Ljung-Box over lags 1..`LAGS` of each trial's and joint's residual, summed over
  them (chi-square, LAGS per series): a model error is slow, so it correlates neighbouring
  samples that the noise leaves independent.
Each at `ALPHA` / 2 (Bonferroni); the residual is consistent with the noise when neither rejects.

The verdict (`verdict`): the first effect named, when one was; `none` only when the residual is
consistent with the noise and no base parameter left its prior (`prior.violations`); otherwise
`unexplained`.
"""

from __future__ import annotations

import math

import numpy as np

from fesloop.leg.parameters import JOINTS

__all__ = ["ALPHA", "LAGS", "RATIO_VARIANCE", "noise_test", "verdict", "VERDICTS"]

ALPHA = 0.01
"""Level of the noise test (both parts together)."""

LAGS = 20
"""Ljung-Box lags: 0.2 s at 100 Hz, longer than the goniometer's noise is correlated, shorter
than a swing."""

RATIO_VARIANCE = 4.7
"""N var(R) of the ratio of mean square to the first-difference noise variance under white noise
(400 draws of 2000 and 20000 samples here: 4.71, 4.73)."""

NOISE_FLOOR_RAD = 1e-6
"""rad: the noise assumed of noise-free (simulated) trials, far below any goniometer's."""

VERDICTS = ("none", "unexplained")  # besides the name of a catalogue effect


def _ljung_box(x: np.ndarray, lags: int) -> float:
    x = x - x.mean()
    n = x.size
    denominator = float(x @ x)
    if n <= lags + 1 or denominator == 0.0:
        return 0.0
    q = 0.0
    for k in range(1, lags + 1):
        rho = float(x[k:] @ x[:-k]) / denominator
        q += rho * rho / (n - k)
    return n * (n + 2) * q


def noise_test(names, residuals, noise_rad: float, *, alpha: float = ALPHA, lags: int = LAGS) -> dict:
    """The test of the module on residuals (per trial (n, 2) rad, names alike); per trial and
    joint: RMS, its ratio to the noise, the RMS above the noise and the Ljung-Box p-value."""
    from scipy import stats

    sigma2 = max(noise_rad, NOISE_FLOOR_RAD) ** 2
    per = []
    q_total, dof = 0.0, 0
    for name, r in zip(names, residuals):
        for j, joint in enumerate(JOINTS):
            x = r[:, j]
            ms = float(np.mean(x ** 2))
            q = _ljung_box(x, lags)
            q_total += q
            dof += lags
            per.append({"trial": name, "joint": joint, "rms_deg": math.degrees(math.sqrt(ms)),
                        "ratio_to_noise": math.sqrt(ms / sigma2),
                        "excess_rms_deg": math.degrees(math.sqrt(max(ms - sigma2, 0.0))),
                        "whiteness_p": float(stats.chi2.sf(q, lags))})
    stacked = np.vstack(residuals)
    n = stacked.size
    ratio = float(np.mean(stacked ** 2) / sigma2)
    z = (ratio - 1.0) / math.sqrt(RATIO_VARIANCE / n)
    variance_p = float(stats.norm.sf(z))
    whiteness_p = float(stats.chi2.sf(q_total, dof))
    level = alpha / 2.0
    return {
        "test": (f"variance ratio (residual mean square / noise variance from first differences, one-sided z) "
                 f"and Ljung-Box whiteness ({lags} lags per trial and joint, summed), each at {level:g}"),
        "level": alpha, "noise_deg": math.degrees(noise_rad),
        "variance_ratio": ratio, "variance_z": z, "variance_p": variance_p,
        "whiteness_q": q_total, "whiteness_dof": dof, "whiteness_p": whiteness_p,
        "rms_deg": math.degrees(math.sqrt(float(np.mean(stacked ** 2)))),
        "excess_rms_deg": math.degrees(math.sqrt(max(float(np.mean(stacked ** 2)) - sigma2, 0.0))),
        "consistent": bool(variance_p >= level and whiteness_p >= level),
        "per_trial": per,
    }


def verdict(effects, consistent: bool, violations) -> str:
    """A catalogue effect's name, 'none' or 'unexplained' (see the module)."""
    if effects:
        return effects[0]
    return "none" if consistent and not violations else "unexplained"
