"""The discovery's report (R.json): what was found, the evidence, and the gap before and after."""

from __future__ import annotations

import math

import numpy as np

from fesloop.analysis.discover.statistics import bootstrap_pooled_rms, bootstrap_rms
from fesloop.analysis.discover.workflow import Discovery

__all__ = ["report_dict"]


def _deg(rad: float) -> float:
    return float(np.degrees(rad))


def _rms_deg(residuals: np.ndarray) -> float:
    return _deg(np.sqrt(np.mean(residuals ** 2)))


def _number(value):
    return float(value) if value is not None and math.isfinite(value) else None


def _candidate(candidate, round_index: int) -> dict:
    fit = candidate.fit
    return {
        "name": candidate.name, "round": round_index, "params": candidate.effect_parameters(),
        "score": _number(candidate.score), "score_is": "held-out RMS error, deg (leave one trial out)",
        "fit_rms_deg": _number(fit.rms_deg), "heldout_gain": _number(candidate.heldout_gain),
        "p_value": _number(candidate.p_value if candidate.joint else candidate.screen_p_value),
        "lr_statistic": _number(candidate.lr_statistic) if candidate.joint else None,
        "bic": _number(candidate.bic), "identifiable": bool(candidate.identifiable), "joint_fit": candidate.joint,
        "effective_samples": _number(fit.effective_n), "passes": bool(candidate.passes),
        "reasons": list(candidate.reasons),
    }


def _gap_summary(gaps, attribute: str, rng) -> tuple[float, list[float]]:
    sums = np.array([np.sum(getattr(g, attribute) ** 2) for g in gaps])
    counts = np.array([getattr(g, attribute).size for g in gaps], dtype=float)
    low, high = bootstrap_pooled_rms(sums, counts, rng)
    return _deg(np.sqrt(sums.sum() / counts.sum())), [_deg(low), _deg(high)]


def _base_priors(fit) -> dict:
    """Each base parameter of the final fit: its start (the prior's mean), prior SD and value."""
    out = {}
    for parameter, value in zip(fit.space.parameters, fit.values):
        if parameter.prior_sd is not None:
            out[parameter.name] = {"start": parameter.start, "prior_sd": parameter.prior_sd, "value": float(value),
                                   "z": (float(value) - parameter.start) / parameter.prior_sd, "unit": parameter.unit}
    return out


def report_dict(discovery: Discovery, *, model_path: str, out_path: str | None, trial_paths: dict[str, str],
                seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    selection = discovery.selection
    fitted = [g for g in discovery.gaps if not g.heldout]
    held = [g for g in discovery.gaps if g.heldout]
    gap_before, ci_before = _gap_summary(fitted, "before", rng)
    gap_after, ci_after = _gap_summary(fitted, "after", rng)
    gap_refit, ci_refit = _gap_summary(fitted, "refit", rng)
    confounded = [list(r.confounded) for r in selection.rounds if r.confounded]
    trials = []
    for gap in discovery.gaps:
        entry = {
            "name": gap.trial.name, "path": trial_paths.get(gap.trial.name), "heldout": gap.heldout,
            "samples": int(gap.trial.time.size), "duration_s": gap.trial.duration,
            "gap_before_deg": _rms_deg(gap.before), "gap_before_ci95": [_deg(v) for v in bootstrap_rms(gap.before, rng)],
            "gap_after_deg": _rms_deg(gap.after), "gap_after_ci95": [_deg(v) for v in bootstrap_rms(gap.after, rng)],
            "gap_refit_deg": _rms_deg(gap.refit),
            "gap_after_leave_one_out_deg": None if gap.loto is None else _rms_deg(gap.loto),
            "joints_before_deg": {"hip": _rms_deg(gap.before[:, 0]), "knee": _rms_deg(gap.before[:, 1])},
            "joints_after_deg": {"hip": _rms_deg(gap.after[:, 0]), "knee": _rms_deg(gap.after[:, 1])},
            "misfit_segments": [vars(s) for s in discovery.segments.get(gap.trial.name, [])],
        }
        trials.append(entry)
    final = discovery.fit
    out = {
        "effect": discovery.verdict,
        "effect_is": "the first catalogue effect added; 'none' when the result's residual is consistent with the "
                     "noise and every base parameter within its prior; 'unexplained' otherwise (also when a "
                     "term proposed from the data was added: 'term:<joint>:<feature>' in effects; and when effects "
                     "were named but not accepted: see 'partial')",
        "effects": list(discovery.effects) + list(discovery.terms_added),
        "acceptance": discovery.acceptance,
        "partial": discovery.partial,
        "partial_is": "effects the selection named that were not added: with them the residual is not the noise and "
                      "they remove less than a third of the refitted base model's held-out (leave one trial out) "
                      "mean square error above the noise variance; each with the held-out RMS error (deg) of the "
                      "model before and after it (residual_consistent_with_noise: of the model with all of "
                      "them, so given on the last)",
        "noise_test": discovery.noise_check,
        "prior_violations": discovery.violations or [],
        "base_priors": _base_priors(final),
        "unexplained": discovery.residual,
        "proposed_term": discovery.term,
        "confounded": confounded,
        "gap_before_deg": gap_before, "gap_before_ci95": ci_before,
        "gap_after_deg": gap_after, "gap_after_ci95": ci_after,
        "gap_refit_deg": gap_refit, "gap_refit_ci95": ci_refit,
        "gap_is": "RMS angle error, deg, hip and knee pooled, over the trials discover was given",
        "noise_deg": discovery.noise_deg,
        "model": model_path, "out": out_path,
        "candidates": [_candidate(c, r.index) for r in selection.rounds for c in r.candidates],
        "rounds": [{"index": r.index, "effects_before": list(r.effects_before), "winner": r.winner,
                    "confounded": list(r.confounded), "note": r.note,
                    "current_heldout_rms_deg": _number(r.current.heldout_rms_deg),
                    "current_fit_rms_deg": _number(r.current.rms_deg)} for r in selection.rounds],
        "parameters": {name: float(v) for name, v in zip(final.space.names, final.values)},
        "signatures": discovery.signatures,
        "trials": trials,
        "timing": {"seconds": discovery.seconds, "simulations": discovery.simulations,
                   "simulated_s": discovery.simulated_seconds},
    }
    if held:
        out["heldout_gap_before_deg"], out["heldout_gap_before_ci95"] = _gap_summary(held, "before", rng)
        out["heldout_gap_after_deg"], out["heldout_gap_after_ci95"] = _gap_summary(held, "after", rng)
    return out
