"""A term from the data when no catalogue effect explains the residual: sparse regression on a
library of features (SINDy with control), then refitted by simulation.

1. The library (`library`), per joint, of features of that joint's measured state (angle and
   velocity, smoothed by a Savitzky-Golay filter), of its muscles' delayed stimulation levels
   and of their activations as the model simulates them from the stimulation (`FEATURES`).
   Each feature times a coefficient is a candidate torque at that joint.
2. The regression: of the residual torque, seen through the model's own dynamics. The torque
   itself, by inverse dynamics of the measured angles, is buried in the goniometer's noise
   twice differentiated (0.5 deg of noise leaves 7 N m RMS at the hip after a 0.15 s filter,
   against 2.5 N m of a hidden friction: measured on the hidden-leg trials); instead each
   feature's torque is put into the simulation and its effect on the angles (the sensitivity,
   a finite difference of simulations) is a column, and the residual angles, where the noise
   is white, are regressed on those columns: the output-error form of the same regression,
   whose coefficients are torques per feature unit.
3. Sequentially thresholded least squares (`sparse.sparse_fit`), threshold by leave-one-trial-out
   error: the few features that carry the residual; at most `MAX_TERMS` in all.
4. In the simulation loop (`TermSpace`): the term is an extra torque on the simulated leg and its
   coefficients are refitted with the model's (base parameters held to their prior) by
   simulation error, then tested as a candidate effect is (`workflow`): a likelihood-ratio
   test against the model without it and the leave-one-trial-out held-out gain.

In the regression and its first refit the features are evaluated along the measured (filtered)
trajectory and enter the simulation as a known torque input. A term that passes is then refitted
in its model form (`ModelTermSpace`): the subject file's ``[[terms]]`` (`fesloop.leg.terms`),
the features evaluated on the simulated state inside the integrator, and tested again the same
way; passing that too it is written into M2. Only the features the leg model evaluates can be
written (`WRITABLE`): the activation-time and delayed-level ones stay equations in the report.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from fesloop.analysis.discover.space import FreeParameter, ModelSpace
from fesloop.analysis.discover.sparse import sparse_fit
from fesloop.leg import terms as free_terms
from fesloop.leg.parameters import JOINTS, MUSCLES

__all__ = ["FEATURES", "WRITABLE", "MAX_TERMS", "Term", "TermSpace", "ModelTermSpace", "measured_motion",
           "library", "propose_terms", "equation"]

MAX_TERMS = 3
"""Features a proposed term may use, both joints together: an equation a reader can weigh."""

SMOOTHING_S = 0.21
"""Savitzky-Golay window (quadratic) for the measured angles and their velocity, s: 21 samples at
100 Hz leave 0.03 rad/s of 0.5 deg noise in the velocity; the legs' swings (1-3 Hz) pass."""

WRITABLE = free_terms.FEATURE_NAMES
"""Features a subject file's ``[[terms]]`` can hold (evaluated on the simulated state)."""

_SIGN_VELOCITY = free_terms.SIGN_VELOCITY  # rad/s: the smoothed sign's width, as the model's term uses
_PROBE_NM = 0.5  # N m: the torque, at one SD of a feature, whose effect on the angles is its column

# name, unit, symbol (with {j} for the joint): per joint, of its own state, muscles and stimulation;
# first the ones the leg model evaluates (`fesloop.leg.terms.FEATURES`, in its order), then the
# regression's own
FEATURES = free_terms.FEATURES + (
    ("flexor_activation_time", "s", "A_{j}_flexor t"),
    ("extensor_activation_time", "s", "A_{j}_extensor t"),
    ("flexor_level", "1", "u_{j}_flexor(t - d)"),
    ("extensor_level", "1", "u_{j}_extensor(t - d)"),
    ("flexor_level_squared", "1", "u_{j}_flexor(t - d)^2"),
    ("extensor_level_squared", "1", "u_{j}_extensor(t - d)^2"),
)


def measured_motion(time: np.ndarray, measured: np.ndarray):
    """(angles, velocities), each (n, 2), of measured angles (n, 2) rad, by a quadratic
    Savitzky-Golay filter `SMOOTHING_S` wide."""
    from scipy.signal import savgol_filter

    dt = float(np.median(np.diff(time)))
    window = max(5, int(round(SMOOTHING_S / dt)) | 1)
    if window > measured.shape[0]:
        window = measured.shape[0] if measured.shape[0] % 2 else measured.shape[0] - 1
    return tuple(savgol_filter(measured, window, 2, deriv=d, delta=dt, axis=0) for d in (0, 1))


def _delayed(time: np.ndarray, level: np.ndarray, delay: float) -> np.ndarray:
    """The level in force at t - delay (zero-order held; 0 before the first sample)."""
    index = np.searchsorted(time, time - delay + 1e-9, side="right") - 1
    return np.where(index >= 0, level[np.clip(index, 0, None)], 0.0)


def library(subject, trial, states: np.ndarray, motion) -> dict[str, np.ndarray]:
    """Joint -> its features (n, len(FEATURES)) along `trial` (see `FEATURES`)."""
    angles, velocities = motion
    t = trial.time - trial.time[0]
    out = {}
    for j, joint in enumerate(JOINTS):
        flexor, extensor = MUSCLES.index(f"{joint}_flexor"), MUSCLES.index(f"{joint}_extensor")
        activation = np.clip(states[:, 4:8], 0.0, None)
        levels = [_delayed(trial.time, trial.levels[:, m], subject.muscles.muscle(MUSCLES[m]).delay)
                  for m in (flexor, extensor)]
        v = velocities[:, j]
        out[joint] = np.column_stack([
            np.ones_like(t), angles[:, j], v, np.tanh(v / _SIGN_VELOCITY), v * np.abs(v),
            activation[:, flexor], activation[:, extensor], activation[:, flexor] * t, activation[:, extensor] * t,
            levels[0], levels[1], levels[0] ** 2, levels[1] ** 2])
    return out


@dataclass(frozen=True)
class Term:
    """One feature of a proposed term: joint, feature (a `FEATURES` name), its coefficient
    (N m per feature unit)."""

    joint: str
    feature: str
    coefficient: float

    @property
    def parameter(self) -> str:
        return f"term.{self.joint}.{self.feature}"

    @property
    def unit(self) -> str:
        return coefficient_unit(self.feature)


def coefficient_unit(feature: str) -> str:
    return free_terms.coefficient_unit(next(u for name, u, _ in FEATURES if name == feature))


def _symbol(joint: str, feature: str) -> str:
    return next(s for name, _, s in FEATURES if name == feature).format(j=joint)


def equation(terms, values: dict[str, float] | None = None) -> dict[str, str]:
    """Joint -> 'tau_knee = -1.19 N m * tanh(omega_knee / 0.05 rad/s) + ...' (flexion
    direction), with the coefficients of `values` (by parameter name) where given."""
    out = {}
    for joint in JOINTS:
        parts = []
        for term in (t for t in terms if t.joint == joint):
            c = term.coefficient if values is None else values[term.parameter]
            symbol = _symbol(joint, term.feature)
            parts.append(f"{c:+.3g} {term.unit}" + ("" if symbol == "1" else f" * {symbol}"))
        if parts:
            out[joint] = f"tau_{joint} = " + " ".join(parts).lstrip("+") + " (flexion direction)"
    return out


class TermSpace(ModelSpace):
    """A `ModelSpace` with a proposed term's coefficients as free parameters after its own: the
    term's torque, its features (`library`, per trial name) times the coefficients, is added to
    each simulated trial's external torques."""

    def __init__(self, subject, effects, terms, features: dict[str, dict[str, np.ndarray]], *,
                 refit_base: bool = True):
        super().__init__(subject, effects, refit_base=refit_base)
        self.terms = tuple(terms)
        self._first = len(self.parameters)
        for term in self.terms:
            bound = 20.0 * abs(term.coefficient) + 1e-3
            self.parameters.append(FreeParameter(term.parameter, term.unit, term.coefficient, -bound, bound))
        columns = [next(i for i, (name, _, _) in enumerate(FEATURES) if name == t.feature) for t in self.terms]
        # per trial: (n, terms) features, each signed into the (hip flexion, knee extension) columns
        self._features = {name: np.column_stack([by_joint[t.joint][:, c] for t, c in zip(self.terms, columns)])
                          for name, by_joint in features.items()}
        self._hip = np.array([t.joint == "hip" for t in self.terms])

    def torques(self, values, trial) -> np.ndarray:
        coefficients = np.asarray(values, dtype=float)[self._first:]
        extra = self._features[trial.name] * coefficients
        out = np.array(trial.torques, dtype=float)
        out[:, 0] += extra[:, self._hip].sum(axis=1)
        out[:, 1] -= extra[:, ~self._hip].sum(axis=1)
        return out

    def without_terms(self, values) -> np.ndarray:
        """`values` with every term coefficient at 0 (the model without the term)."""
        out = np.array(values, dtype=float)
        out[self._first:] = 0.0
        return out


class ModelTermSpace(ModelSpace):
    """A `ModelSpace` whose subject carries `terms` in model form (``[[terms]]``, evaluated on the
    simulated state by the integrator), their coefficients free after the space's own parameters:
    what a term that passed is refitted and tested in before it is written into M2. Its
    `subject_at` is that subject file, the terms at their fitted coefficients. `terms` must be
    `WRITABLE`."""

    def __init__(self, subject, effects, terms, *, refit_base: bool = True):
        self.terms = tuple(terms)
        model_terms = tuple(free_terms.FreeTerm(t.joint, t.feature, t.coefficient) for t in self.terms)
        super().__init__(dataclasses.replace(subject, terms=tuple(subject.terms) + model_terms), effects,
                         refit_base=refit_base)
        self._first = len(self.parameters)
        for term in self.terms:
            bound = 20.0 * abs(term.coefficient) + 1e-3
            self.parameters.append(FreeParameter(term.parameter, term.unit, term.coefficient, -bound, bound))
        # each coefficient's place in the effect-parameter vector: the last entries of the arrays
        # are the terms (joint, feature, coefficient each), in order
        offsets = self._pack.arrays.par_offsets[len(self.par_offsets) - len(self.terms):]
        self._coefficient_at = np.asarray(offsets, dtype=np.int64) + 2
        self._existing = len(subject.terms)

    def vectors(self, values):
        values = np.asarray(values, dtype=float)
        p, epar = super().vectors(values)
        epar[self._coefficient_at] = values[self._first:]
        return p, epar

    def subject_at(self, values):
        subject = super().subject_at(values)
        fitted = tuple(dataclasses.replace(t, coefficient=float(c))
                       for t, c in zip(subject.terms[self._existing:], np.asarray(values, dtype=float)[self._first:]))
        return dataclasses.replace(subject, terms=subject.terms[:self._existing] + fitted)

    def without_terms(self, values) -> np.ndarray:
        """`values` with every term coefficient at 0 (the model without the terms)."""
        out = np.array(values, dtype=float)
        out[self._first:] = 0.0
        return out


def propose_terms(engine, subject, space: ModelSpace, values, trials, states, terms=()) -> tuple[list[Term], dict]:
    """The sparse regression (steps 1-3 of the module) of the residual of the model `space` at
    `values` with `terms` (Terms at their coefficients) added, whose simulation of each of
    `trials` (PreparedTrial) gave `states`: the new terms and what they explain (RMS of the
    residual, deg, and of its leave-one-trial-out prediction with and without them), with every
    trial's features (for `TermSpace`)."""
    from fesloop.analysis.discover.fit import residuals_at

    features = {t.name: library(subject, t, s, measured_motion(t.time, t.measured)) for t, s in zip(trials, states)}
    have = {t.parameter for t in terms}
    probes, scales = [], []
    for joint in JOINTS:
        stacked = np.vstack([features[t.name][joint] for t in trials])
        for i, (name, _, _) in enumerate(FEATURES):
            if np.std(stacked[:, i]) > 0.0 and f"term.{joint}.{name}" not in have:
                probes.append(Term(joint, name, 1.0))
                scales.append(float(np.std(stacked[:, i])))
    if not probes:
        return [], {"regression": {"library": []}, "features": features}
    full = TermSpace(space.subject, space.effects, tuple(terms) + tuple(probes), features, refit_base=space.has_base)
    values = np.concatenate([np.asarray(values, dtype=float), [t.coefficient for t in terms]])
    at = np.concatenate([values, np.zeros(len(probes))])
    base = np.concatenate([r.ravel() for r in residuals_at(engine, full, at, trials)])
    steps = _PROBE_NM / np.array(scales)
    jobs = []
    for k in range(len(probes)):
        shifted = at.copy()
        shifted[values.size + k] += steps[k]
        jobs.extend((full, shifted, t) for t in trials)
    simulated = engine.run(jobs)
    columns = []
    for k in range(len(probes)):
        runs = simulated[k * len(trials):(k + 1) * len(trials)]
        moved = np.concatenate([(s - t.measured).ravel() for s, t in zip(runs, trials)])
        columns.append((moved - base) / steps[k])
    groups = np.concatenate([np.full(2 * t.samples, k) for k, t in enumerate(trials)])
    fit = sparse_fit(np.column_stack(columns), -base, groups, max_terms=MAX_TERMS - len(terms))
    terms = [Term(probes[i].joint, probes[i].feature, float(fit.coefficients[i])) for i in fit.support]
    summary = {"residual_rms_deg": math.degrees(float(np.sqrt(np.mean(base ** 2)))),
               "heldout_rms_deg": math.degrees(fit.cv_rms), "heldout_rms_without_deg": math.degrees(fit.null_cv_rms),
               "library": [f"{p.joint}: {_symbol(p.joint, p.feature)}" for p in probes]}
    return terms, {"regression": summary, "features": features}
