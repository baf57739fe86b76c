"""Naming the missing effect: each candidate fitted, tested and scored; the winner added; again.

One round (`run_round`), given the current model's fit:
1. screen every candidate: its own parameters fitted with the rest of the model held (cheap);
2. refit the promising ones jointly with the base parameters and the effects already added;
3. test each: a likelihood-ratio test against the current model that respects the switch's
   bound (`likelihood_ratio_test`, with effective sample counts), identifiability (the 95 %
   interval of a switch excludes its null), and a held-out gain (leave-one-trial-out error,
   `heldout_residuals`, lower by at least `MIN_HELDOUT_GAIN`);
4. the winner is the passing candidate with the lowest held-out error. If another passes too,
   the two are fitted together: if both survive they are separate effects (the other is found
   in the next round); if only one does, it is the one; if neither does, they explain the same
   thing and the data cannot tell which: the round reports them as confounded and adds nothing.
Greedy forward selection (`select`) repeats rounds until nothing passes. Whether the effects it
named are kept is judged afterwards, on them as a whole (`verdict.acceptance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fesloop.analysis.discover.engine import Engine, PreparedTrial
from fesloop.analysis.discover.fit import Fit, fit_space, fit_statistics, heldout_residuals
from fesloop.analysis.discover.space import FREE_EFFECT_PARAMETERS, ModelSpace
from fesloop.analysis.discover.statistics import likelihood_ratio_test
from fesloop.leg.parameters import Subject

__all__ = ["Candidate", "Round", "Selection", "select", "ALPHA", "MIN_HELDOUT_GAIN"]

ALPHA = 0.01
"""Family-wise level of the likelihood-ratio tests in one round (Bonferroni over candidates)."""

MIN_HELDOUT_GAIN = 0.05
"""Smallest fraction of the current model's held-out squared error an effect must remove: below
that, an effect is not worth a parameter even if it is significant."""

MAX_JOINT_FITS = 3
"""Candidates refitted jointly per round (the best screened ones): the rest cannot win."""


@dataclass
class Candidate:
    """One candidate in one round. fit: the joint fit (or the screen's, if not promoted)."""

    name: str
    fit: Fit
    screen_p_value: float
    joint: bool = False
    lr_statistic: float = 0.0
    p_value: float = 1.0
    identifiable: bool = False
    heldout_gain: float = math.nan
    """1 - held-out SSE / the current model's; NaN for a candidate screened out (never refitted
    jointly, never scored on held-out trials)."""
    bic: float = math.nan
    passes: bool = False
    reasons: list[str] = field(default_factory=list)

    @property
    def score(self) -> float:
        """Held-out RMS error, deg (lower is better)."""
        return self.fit.heldout_rms_deg if self.fit.heldout is not None else math.nan

    def effect_parameters(self) -> dict[str, dict]:
        """This candidate's own fitted parameters: value, 95 % interval, unit, null."""
        out = {}
        intervals = self.fit.intervals()
        for i, parameter in enumerate(self.fit.space.parameters):
            if parameter.effect == self.name:
                out[parameter.name.split(".", 1)[1]] = {
                    "value": float(self.fit.values[i]), "ci95": [float(intervals[i, 0]), float(intervals[i, 1])],
                    "unit": parameter.unit, "null": parameter.null}
        return out


@dataclass
class Round:
    index: int
    effects_before: tuple[str, ...]
    current: Fit
    candidates: list[Candidate]
    winner: str | None = None
    confounded: tuple[str, ...] = ()
    note: str = ""
    pair: Fit | None = None
    """The winner and the runner-up fitted together, when both held: the next round's joint fit
    of the runner-up is this same fit, so it starts there."""


@dataclass
class Selection:
    """The greedy selection: its rounds, the effects added in order, the final fit."""

    rounds: list[Round]
    effects: tuple[str, ...]
    baseline: Fit
    final: Fit

    def steps(self) -> list[tuple[str, Round, Fit, Fit]]:
        """Each effect added: (name, its round, the fit before it, the fit with it), in order."""
        out = []
        for k, name in enumerate(self.effects):
            after = self.rounds[k + 1].current if k + 1 < len(self.rounds) else self.final
            out.append((name, self.rounds[k], self.rounds[k].current, after))
        return out


def _bic(fit: Fit) -> float:
    n = fit.effective_n
    return n * math.log(fit.sse / fit.samples) + len(fit.space.parameters) * math.log(n)


def _prior(space: ModelSpace, current: dict[str, float], effect: str) -> np.ndarray:
    """Where a fold's parameter goes when only the left-out trial determines it: the current
    model's value, the new effect's switches off."""
    return space.null_values(effect, space.start_from(current))


def _screen(engine, subject: Subject, subject_now: Subject, current: Fit, effects, name: str, trials,
            refit_base: bool) -> Candidate:
    """Fit candidate `name`'s own parameters with the current model held, as if jointly fitted:
    the Jacobian has the current model's columns and the screen's own, so that a candidate not
    refitted jointly is scored (`_score`) with one step in all parameters."""
    space = ModelSpace(subject_now, (name,), refit_base=False)
    screen = fit_space(engine, space, trials, max_iterations=20)
    switches = len(space.switches(name))
    _, p_value = likelihood_ratio_test(current.sse, screen.sse, screen.effective_n, switches,
                                       len(FREE_EFFECT_PARAMETERS[name]) - switches)
    joint_space = ModelSpace(subject, effects + (name,), refit_base=refit_base)
    values = joint_space.start_from({**current.as_dict(), **screen.as_dict()})
    columns = []
    for parameter in joint_space.parameters:
        source = current if parameter.name in current.space.names else screen
        columns.append(source.jacobian[:, source.space.index(parameter.name)])
    jac = np.column_stack(columns)
    effective_n, covariance = fit_statistics(joint_space, screen.residuals, jac)
    fit = Fit(space=joint_space, values=values, residuals=screen.residuals, jacobian=jac, effective_n=effective_n,
              covariance=covariance, seconds=screen.seconds, evaluations=screen.evaluations)
    return Candidate(name=name, fit=fit, screen_p_value=p_value)


def _joint_fit(engine, subject: Subject, effects: tuple[str, ...], refit_base: bool, start: dict[str, float],
               trials) -> Fit:
    space = ModelSpace(subject, effects, refit_base=refit_base)
    return fit_space(engine, space, trials, space.start_from(start), max_iterations=30)


def _describe(candidate: Candidate) -> None:
    """Identifiability and BIC of the candidate's fit (what needs no further simulation)."""
    candidate.identifiable = _switched_on(candidate.fit, candidate.name)
    candidate.bic = _bic(candidate.fit)


def _score(engine, candidate: Candidate, current: Fit, trials) -> None:
    """Held-out error, its gain over the current model, identifiability and BIC."""
    fit = candidate.fit
    _describe(candidate)
    fit.heldout = heldout_residuals(engine, fit, trials, _prior(fit.space, current.as_dict(), candidate.name))
    candidate.heldout_gain = 1.0 - fit.heldout_sse / current.heldout_sse


def _test(engine, candidate: Candidate, current: Fit, trials, alpha: float) -> None:
    fit = candidate.fit
    name = candidate.name
    switches = fit.space.switches(name)
    candidate.lr_statistic, candidate.p_value = likelihood_ratio_test(
        current.sse, fit.sse, fit.effective_n, len(switches), len(FREE_EFFECT_PARAMETERS[name]) - len(switches))
    _score(engine, candidate, current, trials)
    reasons = []
    if not candidate.p_value < alpha:
        reasons.append(f"not significant (p = {candidate.p_value:.2g}, needed < {alpha:.2g})")
    if not candidate.identifiable:
        reasons.append("not identifiable (the 95 % interval of its switch includes the null)")
    if not candidate.heldout_gain >= MIN_HELDOUT_GAIN:
        reasons.append(f"held-out error down by {100 * candidate.heldout_gain:.1f} %, needed {100 * MIN_HELDOUT_GAIN:.0f} %")
    candidate.reasons = reasons
    candidate.passes = not reasons


def _switched_on(fit: Fit, name: str) -> bool:
    """Whether the 95 % interval of one of effect `name`'s switches excludes its null."""
    intervals = fit.intervals()
    return any(intervals[i, 0] > fit.space.parameters[i].null + 1e-12 * (1 + abs(fit.space.parameters[i].null))
               for i in fit.space.switches(name))


def run_round(engine: Engine, subject: Subject, current: Fit, effects: tuple[str, ...], pool: tuple[str, ...],
              trials: list[PreparedTrial], *, refit_base: bool, index: int, alpha: float = ALPHA,
              warm_starts: dict[str, dict[str, float]] | None = None,
              progress: Callable[[str], None] = lambda message: None) -> Round:
    """One round; `warm_starts`: candidate -> parameter values its joint fit starts from (over
    its screen's), where an earlier fit of the same model is known."""
    warm_starts = warm_starts or {}
    remaining = [name for name in pool if name not in effects]
    round_ = Round(index=index, effects_before=effects, current=current, candidates=[])
    if not remaining:
        return round_
    level = alpha / len(remaining)
    subject_now = current.space.subject_at(current.values)
    for k, name in enumerate(remaining):
        progress(f"round {index}: screening {name} ({k + 1}/{len(remaining)})")
        round_.candidates.append(_screen(engine, subject, subject_now, current, effects, name, trials, refit_base))
    promising = sorted((c for c in round_.candidates if c.screen_p_value < level), key=lambda c: c.fit.sse)
    refitted = {c.name for c in promising[:MAX_JOINT_FITS]}
    for candidate in round_.candidates:
        if candidate.name not in refitted:
            candidate.reasons = [f"screen not significant (p = {candidate.screen_p_value:.2g})"
                                 if candidate.screen_p_value >= level else "screened out by better candidates"]
            # no held-out score: it cannot make a screened-out candidate pass, and its leave-one-
            # trial-out line searches were a fifth of a run (of a fit that was never the candidate's)
            _describe(candidate)
    for k, candidate in enumerate(promising[:MAX_JOINT_FITS]):
        progress(f"round {index}: joint fit of {candidate.name} ({k + 1}/{min(len(promising), MAX_JOINT_FITS)})")
        start = {**candidate.fit.as_dict(), **warm_starts.get(candidate.name, {})}
        candidate.fit = _joint_fit(engine, subject, effects + (candidate.name,), refit_base, start, trials)
        candidate.joint = True
        _test(engine, candidate, current, trials, level)
    passing = sorted((c for c in round_.candidates if c.passes), key=lambda c: c.fit.heldout_sse)
    if not passing:
        round_.note = "no candidate passes"
        return round_
    winner = passing[0]
    if len(passing) > 1:
        runner_up = passing[1]
        progress(f"round {index}: {winner.name} against {runner_up.name}, fitted together")
        start = {**winner.fit.as_dict(), **runner_up.fit.as_dict()}
        pair = _joint_fit(engine, subject, effects + (winner.name, runner_up.name), refit_base, start, trials)
        winner_survives, runner_survives = _switched_on(pair, winner.name), _switched_on(pair, runner_up.name)
        if winner_survives and runner_survives:
            round_.note = f"{winner.name} and {runner_up.name} both hold when fitted together: separate effects"
            round_.pair = pair
        elif runner_survives and not winner_survives:
            winner = runner_up
            round_.note = f"fitted together, only {runner_up.name} holds"
        elif not winner_survives:
            round_.confounded = (winner.name, runner_up.name)
            round_.note = (f"{winner.name} and {runner_up.name} explain the same misfit: fitted together neither "
                           "holds, so these trials cannot tell them apart")
            return round_
        else:
            round_.note = f"fitted together, only {winner.name} holds"
    round_.winner = winner.name
    return round_


def select(engine: Engine, subject: Subject, trials: list[PreparedTrial], *, pool: tuple[str, ...],
           refit_base: bool = True, alpha: float = ALPHA, max_effects: int = 3,
           progress: Callable[[str], None] = lambda message: None) -> Selection:
    """Greedy forward selection from `subject` (effects it already has stay and are refitted)."""
    progress("baseline: refitting the base parameters" if refit_base else "baseline: simulating the model")
    space = ModelSpace(subject, (), refit_base=refit_base)
    current = fit_space(engine, space, trials)
    current.heldout = heldout_residuals(engine, current, trials, current.values)
    baseline = current
    effects: tuple[str, ...] = ()
    rounds = []
    warm_starts: dict[str, dict[str, float]] = {}
    while len(effects) < max_effects:
        round_ = run_round(engine, subject, current, effects, pool, trials, refit_base=refit_base,
                           index=len(rounds) + 1, alpha=alpha, warm_starts=warm_starts, progress=progress)
        rounds.append(round_)
        if round_.winner is None:
            break
        winner = next(c for c in round_.candidates if c.name == round_.winner)
        effects = effects + (winner.name,)
        current = winner.fit
        warm_starts = {name: round_.pair.as_dict() for name in round_.pair.space.effects
                       if name not in effects} if round_.pair is not None else {}
        # the next round's candidates keep this effect in their folds: so must the model they beat
        current.heldout = heldout_residuals(engine, current, trials, current.values)
        progress(f"round {round_.index}: added {winner.name} (held-out error {winner.score:.2f} deg)")
    return Selection(rounds=rounds, effects=effects, baseline=baseline, final=current)
