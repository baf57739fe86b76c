"""`discover`: from a model and measured trials to the model with the effects it was missing.

1. Baseline: the model as given, and refitted in its base parameters (`space`), on every trial.
2. Where: residual segments above the noise and residual signatures (`signatures`).
3. Name and 4. add: greedy forward selection over the candidate effects (`selection`).
5. Show: the gap, RMS angle error in deg (hip and knee pooled), per trial and over all, of the
   model as given and of the result, with bootstrap intervals; held-out trials (given with
   `holdout`) are simulated but never fitted. The result model equals the given one when
   nothing is found.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from fesloop.analysis.discover.engine import Engine, PreparedTrial, prepare
from fesloop.analysis.discover.selection import ALPHA, Selection, select
from fesloop.analysis.discover.signatures import (misfit_segments, pooled_noise, residual_signatures,
                                                  signature_signals)
from fesloop.analysis.discover.space import CANDIDATES, ModelSpace
from fesloop.leg.parameters import Subject
from fesloop.leg.simulation import DEFAULT_MAX_STEP
from fesloop.leg.state import joint_angles
from fesloop.leg.trial import Trial

__all__ = ["Discovery", "TrialGap", "discover"]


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

    @property
    def effects(self) -> tuple[str, ...]:
        return self.selection.effects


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
    with Engine(workers) as engine:
        selection = select(engine, model, fit_trials, pool=tuple(candidates), refit_base=refit_base, alpha=alpha,
                           max_effects=max_effects, progress=progress)
        final = selection.final
        result = final.space.subject_at(final.values) if selection.effects else model
        progress("gaps: simulating the given and the resulting model on every trial")
        everything = fit_trials + held_trials
        with Engine(workers, max_step=DEFAULT_MAX_STEP) as accurate:
            before = _accurate_angles(accurate, model, everything)
            after = _accurate_angles(accurate, result, everything)
            baseline = selection.baseline
            refit_subject = baseline.space.subject_at(baseline.values)
            # the signatures are read off the refitted base model's own states
            states = accurate.run(((ModelSpace(refit_subject, (), refit_base=False), np.zeros(0), t)
                                   for t in everything), full=True)
            refit = [joint_angles(s) for s in states]
            simulations = engine.simulations + accurate.simulations
            simulated_seconds = engine.simulated_seconds + accurate.simulated_seconds
    gaps = []
    loto = final.heldout if selection.effects else selection.baseline.heldout
    for k, trial in enumerate(everything):
        is_held = k >= len(fit_trials)
        gaps.append(TrialGap(trial=trial.trial, heldout=is_held, before=before[k] - trial.measured,
                             after=after[k] - trial.measured, refit=refit[k] - trial.measured,
                             loto=None if is_held else loto[k], simulated_before=before[k], simulated_after=after[k]))
    noise = pooled_noise([g.after for g in gaps])
    signals = [[signature_signals(s, t.time, t.levels, joint) for joint in (0, 1)] for s, t in zip(states[:len(fit_trials)], fit_trials)]
    signatures = residual_signatures([g.refit for g in gaps[:len(fit_trials)]], signals)
    segments = {g.trial.name: misfit_segments(g.trial.time, g.refit, noise) for g in gaps}
    return Discovery(model=model, result=result, selection=selection, gaps=gaps, noise_deg=float(np.degrees(noise)),
                     signatures=signatures, segments=segments, seconds=time.perf_counter() - began,
                     simulations=simulations, simulated_seconds=simulated_seconds)
