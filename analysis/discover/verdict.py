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
- they at least halve the gap: the final model's leave-one-trial-out RMS angle error (hip and
  knee pooled) is at most `MAX_HELDOUT_RATIO` = 0.5 of the refitted base model's (the
  selection's baseline, the model every first-round candidate was scored against on the same
  folds; the model as given when the base is not refitted).
The baseline is the refitted base model, not the model as given, because the base parameters
are refitted with or without an effect: what the effects must show is what they add to that
refit (with a viscosity off by two, the refit alone halves the given model's gap and would lend
any effect a pass). Otherwise nothing is added: the result is the model as given, the verdict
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

__all__ = ["ALPHA", "LAGS", "MAX_HELDOUT_RATIO", "RATIO_VARIANCE", "acceptance", "noise_test", "verdict", "VERDICTS"]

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

MAX_HELDOUT_RATIO = 0.5
"""Named effects whose final residual is not the noise must bring the held-out (leave-one-trial-
out) RMS angle error to at most this fraction of the baseline's: the issue's floor, "held-out gap
at least halved"."""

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
               *, max_ratio: float = MAX_HELDOUT_RATIO) -> dict:
    """Whether the named `effects` are accepted as a whole (see the module): `consistent`, the
    final model's noise test; the held-out RMS errors, deg, of the baseline and of the final model."""
    ratio = final_heldout_rms_deg / baseline_heldout_rms_deg if baseline_heldout_rms_deg > 0 else math.inf
    halved = bool(ratio <= max_ratio)
    accepted = bool(consistent or halved)
    if consistent:
        reason = "the final model's residual is consistent with the noise"
    elif halved:
        reason = f"the held-out error is down to {ratio:.2f}x the baseline's (at most {max_ratio:g}x needed)"
    else:
        reason = (f"the final model's residual is not consistent with the noise and the held-out error is only "
                  f"down to {ratio:.2f}x the baseline's ({baseline_heldout_rms_deg:.2f} -> "
                  f"{final_heldout_rms_deg:.2f} deg; at most {max_ratio:g}x needed)")
    return {"rule": (f"named effects kept only if the final model's residual is consistent with the noise or its "
                     f"held-out (leave-one-trial-out) RMS error is at most {max_ratio:g}x the refitted base model's"),
            "effects": list(effects), "accepted": accepted, "reason": reason,
            "residual_consistent_with_noise": bool(consistent),
            "baseline_heldout_rms_deg": float(baseline_heldout_rms_deg),
            "final_heldout_rms_deg": float(final_heldout_rms_deg), "ratio": float(ratio), "max_ratio": max_ratio}


def verdict(effects, consistent: bool, violations, *, partial: bool = False) -> str:
    """A catalogue effect's name, 'none' or 'unexplained' (see the module); `effects`: those
    accepted; `partial`: effects were named but not accepted (then never 'none')."""
    if effects:
        return effects[0]
    return "none" if consistent and not violations and not partial else "unexplained"
