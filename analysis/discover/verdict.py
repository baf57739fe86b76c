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

The acceptance of the named effects, as a whole (`acceptance`): greedy selection adds an effect
that is significant and cuts the held-out error by 5 %, so physics in no catalogue can be
"explained" in part by a wrong catalogue effect (moment arms that change with the knee angle:
a joint friction cut the held-out gap only to 0.82x, the residual far above the noise). The
effects named are kept only if they explain the misfit:
- the final model's residual is consistent with the noise (the test above, at `ALPHA`, on the
  start-corrected residuals of every trial given), or
- they explain at least `MIN_EXPLAINED` = a third of the misfit the refitted base model leaves
  above the noise: with E the leave-one-trial-out mean square angle error (hip and knee pooled)
  less the noise variance, E_final <= (1 - 1/3) E_baseline. The baseline is the selection's
  (the model every first-round candidate was scored against on the same folds; the model as
  given when the base is not refitted).
Why above the noise: every right case ends at the noise (0.5 deg held out), so a ratio of the
plain RMS errors cannot fall below noise / baseline: another form of hysteresis (Dahl's) from a
baseline of 1.16 deg ends at 0.89 deg, a 0.77x ratio, yet removes 51 % of the misfit above the
noise; the moment-arm case's friction removed 9 %. Why the refitted base model: the base
parameters are refitted with or without an effect, so what the effects must show is what they
add to that refit (with a viscosity off by two, the refit alone halves the given model's gap
and would lend any effect a pass). Otherwise nothing is added: the result is the model as given, the verdict
`unexplained`, the effects are reported as partial explanations, and the residual and the term
proposal start from the baseline.

The verdict (`verdict`): the first effect named, when one was and the effects were accepted;
`none` only when the residual is consistent with the noise and no base parameter left its prior
(`prior.violations`); otherwise `unexplained`.
"""

from __future__ import annotations

import math

import numpy as np

from fesloop.leg.parameters import JOINTS

__all__ = ["ALPHA", "LAGS", "MIN_EXPLAINED", "RATIO_VARIANCE", "acceptance", "noise_test", "verdict", "VERDICTS"]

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

MIN_EXPLAINED = 1.0 / 3.0
"""Named effects whose final residual is not the noise must remove at least this fraction of the
baseline's held-out (leave-one-trial-out) mean square error above the noise variance. Measured
(bench_discover --confusion): the right cases whose residual is not the noise removed 51-85 %,
the one wrong name (a friction standing in for moment arms that change with the knee angle) 9 %."""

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


def acceptance(effects, consistent: bool, baseline_heldout_rms_deg: float, final_heldout_rms_deg: float,
               noise_deg: float, *, min_explained: float = MIN_EXPLAINED) -> dict:
    """Whether the named `effects` are accepted as a whole (see the module): `consistent`, the
    final model's noise test; the held-out RMS errors, deg, of the baseline and of the final
    model; `noise_deg`, the measurement noise's SD, deg."""
    noise_variance = noise_deg ** 2
    excess_before = max(baseline_heldout_rms_deg ** 2 - noise_variance, 0.0)
    excess_after = max(final_heldout_rms_deg ** 2 - noise_variance, 0.0)
    explained = 1.0 - excess_after / excess_before if excess_before > 0 else 0.0
    enough = bool(explained >= min_explained)
    accepted = bool(consistent or enough)
    figures = (f"{baseline_heldout_rms_deg:.2f} -> {final_heldout_rms_deg:.2f} deg held out, noise "
               f"{noise_deg:.2f} deg: {100 * explained:.0f} % of the misfit above the noise removed")
    if consistent:
        reason = "the final model's residual is consistent with the noise"
    elif enough:
        reason = f"{figures} (at least {100 * min_explained:.0f} % needed)"
    else:
        reason = (f"the final model's residual is not consistent with the noise and only {figures} "
                  f"(at least {100 * min_explained:.0f} % needed)")
    return {"rule": ("named effects kept only if the final model's residual is consistent with the noise or they "
                     f"remove at least {100 * min_explained:.0f} % of the refitted base model's held-out "
                     "(leave-one-trial-out) mean square error above the noise variance"),
            "effects": list(effects), "accepted": accepted, "reason": reason,
            "residual_consistent_with_noise": bool(consistent),
            "baseline_heldout_rms_deg": float(baseline_heldout_rms_deg),
            "final_heldout_rms_deg": float(final_heldout_rms_deg), "noise_deg": float(noise_deg),
            "ratio": float(final_heldout_rms_deg / baseline_heldout_rms_deg) if baseline_heldout_rms_deg > 0 else math.inf,
            "explained_above_noise": float(explained), "min_explained": min_explained}


def verdict(effects, consistent: bool, violations, *, partial: bool = False) -> str:
    """A catalogue effect's name, 'none' or 'unexplained' (see the module); `effects`: those
    accepted; `partial`: effects were named but not accepted (then never 'none')."""
    if effects:
        return effects[0]
    return "none" if consistent and not violations and not partial else "unexplained"
