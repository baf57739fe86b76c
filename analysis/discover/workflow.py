"""`discover`: from a model and measured trials to the model with the effects it was missing.

1. Baseline: the model as given, and refitted in its base parameters (`space`), on every trial.
2. Where: residual segments above the noise and residual signatures (`signatures`).
3. Name and 4. add: greedy forward selection over the candidate effects (`selection`).
5. Show: the gap, RMS angle error in deg (hip and knee pooled), per trial and over all, of the
   model as given and of the result, with bootstrap intervals; held-out trials (given with
   `holdout`) are simulated but never fitted. The result model equals the given one when
   nothing is found.
6. Accept (`verdict.acceptance`): the effects named are kept, as a whole, only if the result's
   residual is consistent with the noise or they remove at least a third of the refitted base
   model's held-out (leave-one-trial-out) mean square error above the noise; otherwise they only partly explain the misfit (a wrong
   catalogue effect standing in for physics in no catalogue): they are reported as `partial`,
   and the result is the model as given.
7. Judge (`verdict`): is the result's residual the measurement noise, did a base parameter
   leave its prior (`prior`)? When nothing was added and the residual is not the noise or a
   parameter left its prior, or when the named effects were not accepted, the residual is
   described (where, against which signals, how far above the noise) and a term is proposed from
   the data (`term`), both from the baseline (never from a rejected effect). The verdict: the
   effect named, `none` or `unexplained`.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fesloop.analysis.discover import prior
from fesloop.analysis.discover.engine import Engine, PreparedTrial, prepare
from fesloop.analysis.discover.fit import Fit, fit_space, heldout_residuals
from fesloop.analysis.discover.selection import ALPHA, MIN_HELDOUT_GAIN, Selection, select
from fesloop.analysis.discover.statistics import likelihood_ratio_test
from fesloop.analysis.discover.term import WRITABLE, ModelTermSpace, TermSpace, equation, propose_terms
from fesloop.analysis.discover.verdict import acceptance, noise_test, verdict
from fesloop.analysis.discover.signatures import (misfit_segments, pooled_noise, residual_signatures,
                                                  signature_signals)
from fesloop.analysis.discover.space import CANDIDATES, ModelSpace
from fesloop.leg.parameters import Subject
from fesloop.leg.simulation import DEFAULT_MAX_STEP
from fesloop.leg.state import joint_angles
from fesloop.leg.trial import Trial

__all__ = ["Discovery", "TrialGap", "discover", "TERM_ROUNDS"]

TERM_ROUNDS = 2
"""Sparse regressions for a proposed term: the second on what the first term leaves (a friction
at the hip hides a smaller one at the knee until the hip's is in the model)."""


@dataclass
class TrialGap:
    """One trial's gap. residuals (n, 2) rad of the given model and of the result; loto (n, 2)
    the result's leave-one-trial-out residuals (None for held-out trials)."""

    trial: Trial
    heldout: bool
    before: np.ndarray
    after: np.ndarray
    refit: np.ndarray
    loto: np.ndarray | None
    simulated_before: np.ndarray
    simulated_after: np.ndarray


@dataclass
class Discovery:
    model: Subject
    result: Subject
    selection: Selection
    gaps: list[TrialGap]
    noise_deg: float
    signatures: list[dict]
    segments: dict[str, list]
    seconds: float
    simulations: int
    simulated_seconds: float
    verdict: str = "none"
    noise_check: dict | None = None
    violations: list[dict] | None = None
    residual: dict | None = None
    """Where the result's residual is above the noise (`verdict` unexplained): per trial and
    joint, its segments, its correlations with the signature signals."""
    term: dict | None = None
    fit: Fit | None = None
    """The result's fit: the selection's final one, or its baseline when nothing was added or the
    named effects were not accepted."""
    effects: tuple[str, ...] = ()
    """The effects added to the result (accepted), in order."""
    acceptance: dict | None = None
    """`verdict.acceptance` of the named effects (None when none was named)."""
    partial: list[dict] = dataclasses.field(default_factory=list)
    """The named effects that were not accepted (`_partial`): each explains part of the misfit."""
    terms_added: tuple[str, ...] = ()
    """The proposed terms written into `result` ('term:<joint>:<feature>'), when they passed."""


def _accurate_angles(engine: Engine, subject: Subject, trials: list[PreparedTrial]) -> list[np.ndarray]:
    space = ModelSpace(subject, (), refit_base=False)
    return engine.run((space, np.zeros(0), trial) for trial in trials)


def discover(model: Subject, trials: Sequence[Trial], *, holdout: Sequence[Trial] = (),
             candidates: Sequence[str] = CANDIDATES, refit_base: bool = True, alpha: float = ALPHA,
             max_effects: int = 3, workers: int | None = None,
             progress: Callable[[str], None] = lambda message: None) -> Discovery:
    """Find the effects `model` lacks to explain `trials` (at least two; see the module)."""
    if len(trials) < 2:
        raise ValueError("discover needs at least two trials: effects are scored on trials they were not fitted to")
    began = time.perf_counter()
    fit_trials = [prepare(t) for t in trials]
    held_trials = [prepare(t) for t in holdout]
    everything = fit_trials + held_trials
    with Engine(workers) as engine:
        selection = select(engine, model, fit_trials, pool=tuple(candidates), refit_base=refit_base, alpha=alpha,
                           max_effects=max_effects, progress=progress)
        named = selection.final.space.subject_at(selection.final.values) if selection.effects else None
        progress("gaps: simulating the given and the resulting model on every trial")
        with Engine(workers, max_step=DEFAULT_MAX_STEP) as accurate:
            before = _accurate_angles(accurate, model, everything)
            with_named = _accurate_angles(accurate, named, everything) if named is not None else before
            baseline = selection.baseline
            refit_subject = baseline.space.subject_at(baseline.values)
            # the signatures are read off the refitted base model's own states
            states = accurate.run(((ModelSpace(refit_subject, (), refit_base=False), np.zeros(0), t)
                                   for t in everything), full=True)
            refit = [joint_angles(s) for s in states]
            simulations = engine.simulations + accurate.simulations
            simulated_seconds = engine.simulated_seconds + accurate.simulated_seconds
    names = [t.name for t in fit_trials]
    residuals_before = [b - t.measured for b, t in zip(before, everything)]
    residuals_named = [a - t.measured for a, t in zip(with_named, everything)]
    residual = term = accepted = None
    partial: list[dict] = []
    added: tuple[str, ...] = ()
    with Engine(workers) as engine:  # sensitivities and the term's fit: the fit's step is plenty

        def judge(subject: Subject, residuals: list[np.ndarray]):
            noise = pooled_noise(residuals)
            space = ModelSpace(subject, (), refit_base=False)
            judged = start_corrected(engine, space, np.zeros(0), fit_trials, residuals[:len(fit_trials)])
            return noise, space, noise_test(names, judged, noise)

        final, after, simulated = selection.final, residuals_named, with_named
        result = model if named is None else named
        noise, result_space, check = judge(result, after)
        effects = selection.effects
        if effects:
            accepted = acceptance(effects, check["consistent"], selection.baseline.heldout_rms_deg,
                                  final.heldout_rms_deg, float(np.degrees(noise)))
            if not accepted["accepted"]:
                progress(f"not accepted: {', '.join(effects)} ({accepted['reason']}); back to the model as given")
                partial = _partial(selection, check["consistent"])
                effects, final, result, after, simulated = (), selection.baseline, model, residuals_before, before
                noise, result_space, check = judge(result, after)
        violations = prior.violations(final.space, final.values)
        answer = verdict(effects, check["consistent"], violations, partial=bool(partial))
        gaps = []
        for k, trial in enumerate(everything):
            is_held = k >= len(fit_trials)
            gaps.append(TrialGap(trial=trial.trial, heldout=is_held, before=residuals_before[k], after=after[k],
                                 refit=refit[k] - trial.measured, loto=None if is_held else final.heldout[k],
                                 simulated_before=before[k], simulated_after=simulated[k]))
        fitted_gaps = gaps[:len(fit_trials)]
        if answer == "unexplained":
            progress("unexplained: describing the residual and proposing a term from the data")
            after_states = engine.run(((result_space, np.zeros(0), t) for t in fit_trials), full=True)
            residual = _describe_residual(fitted_gaps, after_states, fit_trials, noise, check)
            term, with_term = _propose(engine, model, final, fit_trials, violations, alpha, progress)
            if with_term is not None:
                result, gaps, added = _with_term(with_term, gaps, everything, workers)
        simulations += engine.simulations
        simulated_seconds += engine.simulated_seconds
    signals = [[signature_signals(s, t.time, t.levels, joint) for joint in (0, 1)]
               for s, t in zip(states[:len(fit_trials)], fit_trials)]
    signatures = residual_signatures([g.refit for g in fitted_gaps], signals)
    segments = {g.trial.name: misfit_segments(g.trial.time, g.refit, noise) for g in gaps}
    return Discovery(model=model, result=result, selection=selection, fit=final, effects=effects, gaps=gaps,
                     noise_deg=float(np.degrees(noise)), signatures=signatures, segments=segments,
                     seconds=time.perf_counter() - began, simulations=simulations,
                     simulated_seconds=simulated_seconds, verdict=answer, noise_check=check,
                     violations=violations, residual=residual, term=term, acceptance=accepted, partial=partial,
                     terms_added=added)


def _partial(selection: Selection, consistent: bool) -> list[dict]:
    """The effects named but not accepted, each with the held-out error it took the model from and
    to; whether the residual is the noise is known of the model with all of them (the last)."""
    steps = selection.steps()
    out = []
    for k, (name, round_, before, after) in enumerate(steps):
        out.append({"effect": name, "round": round_.index, "heldout_rms_deg_before": before.heldout_rms_deg,
                    "heldout_rms_deg_after": after.heldout_rms_deg,
                    "ratio": after.heldout_rms_deg / before.heldout_rms_deg,
                    "residual_consistent_with_noise": consistent if k == len(steps) - 1 else None})
    return out


def _with_term(fit: Fit, gaps: list[TrialGap], trials: list[PreparedTrial], workers) -> tuple:
    """The result with the proposed terms (`fit`, model form) written in, the gaps with its
    simulation (at the gaps' accurate step) and its leave-one-trial-out residuals, and the
    terms' names for R.json's `effects`."""
    result = fit.space.subject_at(fit.values)
    with Engine(workers, max_step=DEFAULT_MAX_STEP) as accurate:
        after = _accurate_angles(accurate, result, trials)
    out = [dataclasses.replace(g, after=a - t.measured, simulated_after=a, loto=None if g.heldout else fit.heldout[k])
           for k, (g, a, t) in enumerate(zip(gaps, after, trials))]
    return result, out, tuple(f"term:{t.joint}:{t.feature}" for t in fit.space.terms)


START_PROBE = (1e-3, 1e-3, 1e-2, 1e-2)  # rad, rad, rad/s, rad/s: the start state's finite differences


def start_corrected(engine: Engine, space, values, trials: list[PreparedTrial], residuals) -> list[np.ndarray]:
    """The residuals (per trial (n, 2) rad) less their part a different start state would explain:
    a trial starts from its first measured sample, noise and all (0.5 deg of it, a slow decaying
    error through a whole drop), so the start (angles and velocities) is a nuisance of each trial,
    removed by one linear least-squares step on the simulated sensitivities (4 per trial)."""
    jobs = []
    for trial in trials:
        for k, step in enumerate(START_PROBE):
            start = trial.start.copy()
            start[k] += step
            jobs.append((space, values, dataclasses.replace(trial, start=start)))
    moved = engine.run(jobs)
    base = engine.run((space, values, t) for t in trials)
    out = []
    for i, (trial, r) in enumerate(zip(trials, residuals)):
        columns = np.column_stack([((moved[4 * i + k] - base[i]) / step).ravel() for k, step in enumerate(START_PROBE)])
        flat = r.ravel()
        ok = np.all(np.isfinite(columns), axis=1)
        c = np.linalg.lstsq(columns[ok], -flat[ok], rcond=None)[0]
        out.append((flat + np.where(ok[:, None], columns, 0.0) @ c).reshape(r.shape))
    return out


def _describe_residual(gaps, states, trials, noise: float, check: dict) -> dict:
    """Where the result's residual is: trials and joints above the noise, its segments, and the
    signals it correlates with (from the result's own simulation)."""
    signals = [[signature_signals(s, t.time, t.levels, joint) for joint in (0, 1)] for s, t in zip(states, trials)]
    correlations = residual_signatures([g.after for g in gaps], signals)
    above = [e for e in check["per_trial"] if e["whiteness_p"] < check["level"] / 2 or e["ratio_to_noise"] > 1.1]
    return {"trials_and_joints_above_noise": sorted(above, key=lambda e: -e["excess_rms_deg"]),
            "segments": {g.trial.name: [vars(s) for s in misfit_segments(g.trial.time, g.after, noise)] for g in gaps},
            "correlations": sorted((c for c in correlations if c["signature"]), key=lambda c: -abs(c["correlation"])),
            "excess_rms_deg": check["excess_rms_deg"], "ratio_to_noise": float(np.sqrt(check["variance_ratio"]))}


def _propose(engine: Engine, model: Subject, final: Fit, trials, violations, alpha: float,
             progress) -> tuple[dict, Fit | None]:
    """A term from the data (`term`), refitted by simulation and tested as a candidate effect is;
    passing, refitted and tested in its model form (`_model_form`). Up to `TERM_ROUNDS`
    regressions: a second one on the residual the first term leaves. (The report's entry, the
    model-form fit whose `subject_at` is M2 when the term passed in both forms, else None.)"""
    space = final.space
    values = np.array(final.values, dtype=float)
    reset = [v["parameter"] for v in violations]
    out = {"reset_to_prior": reset, "terms": [], "passes": False, "reasons": [], "regression": []}
    terms: list = []
    fit = term_space = None
    for round_ in range(TERM_ROUNDS):
        for name in reset:  # a parameter that absorbed the effect goes back to its prior
            values[space.index(name)] = space.parameters[space.index(name)].start
        at = np.concatenate([values, [t.coefficient for t in terms]])
        simulate_in = TermSpace(model, space.effects, terms, found["features"], refit_base=space.has_base) \
            if terms else space
        states = engine.run(((simulate_in, at, t) for t in trials), full=True)
        new, found = propose_terms(engine, model, space, values, trials, states, terms)
        out["regression"].append(found["regression"])
        if not new:
            break
        terms = terms + new
        out["equation_regression"] = equation(terms)
        progress(f"term: {', '.join(t.parameter for t in terms)}, refitted by simulation")
        term_space = TermSpace(model, space.effects, terms, found["features"], refit_base=space.has_base)
        fit = fit_space(engine, term_space, trials, term_space.start_from(dict(zip(space.names, values))))
        judged = start_corrected(engine, term_space, fit.values, trials, fit.residuals)
        if noise_test([t.name for t in trials], judged, pooled_noise(fit.residuals))["consistent"]:
            break
        fitted = fit.as_dict()
        values = np.array([fitted[n] for n in space.names])
        terms = [dataclasses.replace(t, coefficient=fitted[t.parameter]) for t in terms]
        reset = [v["parameter"] for v in prior.violations(term_space, fit.values)]
    if fit is None:
        out["reasons"] = ["the sparse regression keeps no feature (none predicts the residual of a trial "
                          "from the others better than zero)"]
        return out, None
    out.update(_term_test(engine, final, fit, term_space, terms, trials, alpha))
    out["note"] = ("features evaluated along the measured (filtered) trajectory, entering the simulation as a "
                   "torque input; a term that passes is refitted and tested in its model form (model_form: the "
                   "subject file's [[terms]], features of the simulated state) and written into M2 if it passes there")
    model_fit = None
    if out["passes"]:
        out["model_form"], model_fit = _model_form(engine, model, final, trials, terms, fit.as_dict(), alpha, progress)
    return out, model_fit


def _term_test(engine: Engine, final: Fit, fit: Fit, term_space, terms, trials, alpha: float) -> dict:
    """The held-out test of a candidate effect, of `terms` fitted in `term_space` (`fit`)
    against the model without them (`final`): significance, identifiability, held-out gain."""
    statistic, p_value = likelihood_ratio_test(final.sse, fit.sse, fit.effective_n, 0, len(terms))
    fit.heldout = heldout_residuals(engine, fit, trials, term_space.without_terms(term_space.start_from(final.as_dict())))
    gain = 1.0 - fit.heldout_sse / final.heldout_sse
    intervals = fit.intervals()
    fitted = fit.as_dict()
    first = len(term_space.parameters) - len(terms)
    found = []
    for k, term in enumerate(terms):
        low, high = intervals[first + k]
        found.append({"joint": term.joint, "feature": term.feature, "unit": term.unit,
                      "coefficient": fitted[term.parameter], "ci95": [float(low), float(high)]})
    identifiable = all(not (t["ci95"][0] <= 0.0 <= t["ci95"][1]) for t in found)
    reasons = []
    if not p_value < alpha:
        reasons.append(f"not significant (p = {p_value:.2g}, needed < {alpha:.2g})")
    if not identifiable:
        reasons.append("not identifiable (a coefficient's 95 % interval includes 0)")
    if not gain >= MIN_HELDOUT_GAIN:
        reasons.append(f"held-out error down by {100 * gain:.1f} %, needed {100 * MIN_HELDOUT_GAIN:.0f} %")
    check = noise_test([t.name for t in trials], start_corrected(engine, term_space, fit.values, trials, fit.residuals),
                       pooled_noise(fit.residuals))
    return {"terms": found, "equation": equation(terms, fitted), "lr_statistic": statistic, "p_value": p_value,
            "heldout_gain": gain, "heldout_rms_deg": fit.heldout_rms_deg, "fit_rms_deg": fit.rms_deg,
            "identifiable": identifiable, "passes": not reasons, "reasons": reasons,
            "violations_with_term": prior.violations(term_space, fit.values),
            "residual_consistent_with_noise": check["consistent"], "excess_rms_deg": check["excess_rms_deg"],
            "base_with_term": {n: v for n, v in fitted.items() if n.startswith("base.")}}


def _model_form(engine: Engine, model: Subject, final: Fit, trials, terms, fitted: dict, alpha: float,
                progress) -> tuple[dict, Fit | None]:
    """A term that passed with its features along the measured trajectory, refitted in its model
    form (`ModelTermSpace`: the features of the simulated state, as M2 will simulate it) from
    that fit and tested again (`_term_test`): (its test, with "written", and the fit whose
    `subject_at` is M2 when it passes; else None)."""
    unwritable = sorted({t.feature for t in terms if t.feature not in WRITABLE})
    if unwritable:
        return {"written": False, "reasons": [f"{', '.join(unwritable)}: no model form (a subject file's [[terms]] "
                                              f"takes {', '.join(WRITABLE)})"]}, None
    progress(f"term: {', '.join(t.parameter for t in terms)} refitted in model form (features of the simulated state)")
    terms = [dataclasses.replace(t, coefficient=fitted[t.parameter]) for t in terms]
    space = ModelTermSpace(model, final.space.effects, terms, refit_base=final.space.has_base)
    fit = fit_space(engine, space, trials, space.start_from(fitted))
    test = _term_test(engine, final, fit, space, terms, trials, alpha)
    return {**test, "written": test["passes"]}, fit if test["passes"] else None
