"""Fitting a `ModelSpace` to trials by simulation error, and its held-out error.

The residual is simulated minus measured hip and knee angle (rad) at every sample of every
trial, pooled: the quantity the gap is measured in. `fit_space` minimises it (with the base
parameters' prior as penalty rows, `prior_weight`) with
`scipy.optimize.least_squares` (trust-region reflective, within the parameters' bounds), with a
forward-difference Jacobian whose columns are simulated together on every core, at the coarser
JACOBIAN_MAX_STEP wherever that agrees with the fit's own step.

Held-out error (`heldout_residuals`): leave one trial out. Refitting the model once per trial
would cost a whole fit per trial and candidate; instead each fold takes one regularised
Gauss-Newton step from the full fit with that trial's rows removed, and the left-out trial is
then simulated in full at the fold's parameters. The step is regularised towards the nested
null (the candidate's switches off, the rest at the previous model): a parameter that only the
left-out trial determines goes back to where it was, so a trial cannot vouch for an effect fitted
to itself. `tests/test_discover.py` compares this with true refits.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from fesloop.analysis.discover.engine import Engine, PreparedTrial
from fesloop.analysis.discover.space import ModelSpace
from fesloop.analysis.discover.statistics import effective_samples, noise_level
from fesloop.analysis.identify.estimate import covariance_from_jacobian

__all__ = ["FIT_FTOL", "Fit", "fit_space", "fit_statistics", "prior_weight", "residuals_at", "heldout_residuals"]

JACOBIAN_MAX_STEP = 1e-2
"""RK4 step of a fit's finite differences, s: one step per 10 ms sample, half the cost. The
Jacobian only points the fit's steps (and its intervals); every residual a fit accepts or a test
compares is simulated at the engine's step (engine.FIT_MAX_STEP). Used only while it agrees with
that step within JACOBIAN_TOLERANCE at the point differenced."""

JACOBIAN_TOLERANCE = math.radians(0.005)
"""RMS angle difference, rad, between the two steps' residuals up to which the coarse Jacobian is
used: 1 % of the goniometer noise. Measured on the hidden-leg trials (10 ms against 5 ms):
fatigue 0.0007 deg, stretch reflex 0.0002, joint friction at 2.5 and 1.2 N m 0.004 (the
columns within 12 %); passive hysteresis at fraction 0.2 gives 0.008 and at 0.5 0.055 deg,
where RK4 at 10 ms is past its stability on the stiff smoothed sign near zero velocity and the
columns are wrong by 1000x."""

FIT_FTOL = 1e-6
"""A fit ends when a step lowers the sum of squares by less than this fraction of it. At the
hidden-leg fit set's 46,000 angle samples a fit that ends at the noise has SSE = N sigma^2, so
the step left is below N sigma^2 1e-6 = 0.05 sigma^2, a twentieth of one likelihood-ratio unit
(before the effective-sample correction makes it smaller still). Measured on fatigue, seed 1,
against 1e-8: every screen's and joint fit's SSE within 3e-4 rad^2 (round 1, SSE 137) and 2e-5
(round 2, SSE 3.6), the same decisions, a fifth fewer simulations; 1e-5 stopped a screen of
the recruitment curve at 137.5 instead of 134.5 (a step of little gain before a valley)."""

_DIVERGED = 1.0  # rad: the residual of a sample whose simulation went non-finite
_PRIOR_WEIGHT = 1e-4  # fold regularisation, relative to the full data's curvature per parameter; 1e-2
# pulled correlated pairs (fatigue rate and strength) far off: their joint curvature is far below the diagonal
_LINE_FRACTIONS = (1.0, 0.5, 0.25, 0.12)  # of a fold's Gauss-Newton step, tried in turn
_SUFFICIENT = 0.5  # of the decrease the Gauss-Newton model promises, for a fraction to be taken


def _residuals(simulated: list[np.ndarray], trials: list[PreparedTrial]) -> list[np.ndarray]:
    """Simulated minus measured angles (n, 2) rad; a diverged sample counts as `_DIVERGED`."""
    out = []
    for trial, angles in zip(trials, simulated):
        r = angles - trial.measured
        r[~np.isfinite(r)] = _DIVERGED
        out.append(r)
    return out


def residuals_at(engine: Engine, space: ModelSpace, values, trials: list[PreparedTrial],
                 max_step: float | None = None) -> list[np.ndarray]:
    """Simulated minus measured angles (n, 2) rad of each trial at `values` (max_step: s,
    default the engine's)."""
    return _residuals(engine.run(((space, values, trial) for trial in trials), max_step=max_step), trials)


def _flat(residuals: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([r.ravel() for r in residuals])


def _steps(space: ModelSpace, values: np.ndarray) -> np.ndarray:
    """Forward-difference steps, pointing inwards at an upper bound."""
    span = space.upper - space.lower
    h = 1e-6 * np.maximum(np.abs(values), 1e-2 * span)
    return np.where(values + h > space.upper, -h, h)


def jacobian(engine: Engine, space: ModelSpace, values, trials, base: np.ndarray,
             max_step: float | None = None) -> np.ndarray:
    """d(residual)/d(values) (N, p) by forward differences, all columns simulated at once.
    base: the flat residual at `values`, simulated at the same max_step (s, default the
    engine's): a difference across two step sizes would be their integration error."""
    values = np.asarray(values, dtype=float)
    steps = _steps(space, values)
    jobs = []
    for i in range(values.size):
        shifted = values.copy()
        shifted[i] += steps[i]
        jobs.extend((space, shifted, trial) for trial in trials)
    simulated = engine.run(jobs, max_step=max_step)
    columns = []
    for i in range(values.size):
        shifted = _flat(_residuals(simulated[i * len(trials):(i + 1) * len(trials)], trials))
        columns.append((shifted - base) / steps[i])
    return np.column_stack(columns) if columns else np.zeros((base.size, 0))


@dataclass
class Fit:
    """A fitted `ModelSpace`. residuals: per trial (n, 2) rad; jacobian (N, p) stacked in trial
    order; covariance (p, p) widened for autocorrelation (N / n_eff)."""

    space: ModelSpace
    values: np.ndarray
    residuals: list[np.ndarray]
    jacobian: np.ndarray
    effective_n: float
    covariance: np.ndarray
    seconds: float
    evaluations: int
    heldout: list[np.ndarray] | None = field(default=None)

    @property
    def sse(self) -> float:
        return float(sum(np.sum(r ** 2) for r in self.residuals))

    @property
    def samples(self) -> int:
        return int(sum(r.size for r in self.residuals))

    @property
    def rms_deg(self) -> float:
        return float(np.degrees(np.sqrt(self.sse / self.samples)))

    @property
    def heldout_sse(self) -> float:
        return float(sum(np.sum(r ** 2) for r in self.heldout))

    @property
    def heldout_rms_deg(self) -> float:
        return float(np.degrees(np.sqrt(self.heldout_sse / self.samples)))

    def as_dict(self) -> dict[str, float]:
        return dict(zip(self.space.names, (float(v) for v in self.values)))

    def stderr(self) -> np.ndarray:
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, np.inf))

    def intervals(self, z: float = 1.96) -> np.ndarray:
        """(p, 2) 95 % Wald intervals, clipped to the bounds."""
        half = z * self.stderr()
        return np.column_stack([np.maximum(self.values - half, self.space.lower),
                                np.minimum(self.values + half, self.space.upper)])


def fit_statistics(space, residuals, jac) -> tuple[float, np.ndarray]:
    stacked = np.vstack(residuals)
    effective_n = max(effective_samples(stacked), float(len(space.parameters) + 1))
    if jac.shape[1] == 0:
        return effective_n, np.zeros((0, 0))
    flat = _flat(residuals)
    covariance, _ = covariance_from_jacobian(jac, flat)
    covariance = covariance * (flat.size / effective_n)
    return effective_n, covariance


def prior_weight(residuals: list[np.ndarray]) -> float:
    """rad: the scale of a prior's rows beside the residual rows, the measurement noise sigma
    (from the residuals' first differences, `noise_level`, which a model error barely reaches):
    the penalised sum SSE + sum (sigma z)^2 is then sigma^2 times -2 log posterior with the
    noise as the error model. Scaled by the whole residual instead (SSE / n_eff, model error
    included), the prior outweighed the data where two effects are missing (fatigue with
    friction: a fatigue reserve and a hysteresis were named)."""
    return noise_level(np.vstack(residuals))


def fit_space(engine: Engine, space: ModelSpace, trials: list[PreparedTrial], start=None, *,
              max_iterations: int = 30) -> Fit:
    """Least squares of the simulation error over `trials` from `start` (default: space.start),
    the base parameters held to their prior (`prior`) by one penalty row each."""
    from scipy import optimize

    began = time.perf_counter()
    start = space.start if start is None else np.asarray(start, dtype=float)
    lower, upper = space.lower, space.upper
    span = upper - lower
    start = np.clip(start, lower + 1e-9 * span, upper - 1e-9 * span)
    evaluations = 0
    cache: dict[bytes, np.ndarray] = {}
    coarse = True  # differences at JACOBIAN_MAX_STEP, until that step disagrees with the fit's own
    prior_index, prior_sd = space.prior
    prior_mean = np.array([space.parameters[i].start for i in prior_index])
    weight = 0.0

    def data_residual(values):
        nonlocal evaluations
        if values.tobytes() in cache:  # the start, simulated for the prior's weight
            return cache[values.tobytes()]
        evaluations += 1
        flat = _flat(residuals_at(engine, space, values, trials))
        cache.clear()
        cache[values.tobytes()] = flat
        return flat

    def residual(values):
        flat = data_residual(values)
        return np.concatenate([flat, weight * (values[prior_index] - prior_mean) / prior_sd])

    def jac(values):
        nonlocal coarse
        base = cache.get(values.tobytes())
        if base is None:
            base = data_residual(values)
        rows = np.zeros((prior_index.size, values.size))
        rows[np.arange(prior_index.size), prior_index] = weight / prior_sd
        if coarse:
            coarse_base = _flat(residuals_at(engine, space, values, trials, max_step=JACOBIAN_MAX_STEP))
            if np.sqrt(np.mean((coarse_base - base) ** 2)) <= JACOBIAN_TOLERANCE:
                return np.vstack([jacobian(engine, space, values, trials, coarse_base, max_step=JACOBIAN_MAX_STEP),
                                  rows])
            coarse = False  # a stiff model here (e.g. strong hysteresis): so it stays
        return np.vstack([jacobian(engine, space, values, trials, base), rows])

    ends = np.cumsum([0] + [2 * t.samples for t in trials])
    if len(space.parameters):
        if prior_index.size:
            first = data_residual(start)
            weight = prior_weight([first[ends[k]:ends[k + 1]].reshape(-1, 2) for k in range(len(trials))])
        result = optimize.least_squares(residual, start, jac=jac, bounds=(lower, upper), x_scale="jac",
                                        method="trf", xtol=1e-8, ftol=FIT_FTOL, gtol=1e-8, max_nfev=max_iterations)
        # trf returns the residual and the Jacobian at result.x (it recomputes the Jacobian after
        # every accepted step, and a rejected one leaves x where both were taken): no third pass;
        # the prior's rows (the last ones) are not residuals of the data
        data_rows = ends[-1]
        values, flat, jac_final = result.x, result.fun[:data_rows], result.jac[:data_rows]
    else:
        values = start
        flat = _flat(residuals_at(engine, space, values, trials))
        jac_final = np.zeros((flat.size, 0))
    residuals = [flat[ends[k]:ends[k + 1]].reshape(-1, 2) for k in range(len(trials))]
    effective_n, covariance = fit_statistics(space, residuals, jac_final)
    return Fit(space=space, values=values, residuals=residuals, jacobian=jac_final, effective_n=effective_n,
               covariance=covariance, seconds=time.perf_counter() - began, evaluations=max(evaluations, 1))


def _bounded_step(curvature, gradient, values, lower, upper) -> np.ndarray:
    """The Gauss-Newton step of min 1/2 s'Hs + g's within the bounds: parameters the step would
    push through a bound are held there and the rest solved again (an active set). Clipping an
    unconstrained step instead moves the others as if the held one had moved: at a bound
    (a recruitment weight of 1) that threw folds far off."""
    p = values.size
    step = np.zeros(p)
    free = np.ones(p, dtype=bool)
    for _ in range(p):
        h = curvature[np.ix_(free, free)]
        g = gradient[free] + curvature[np.ix_(free, ~free)] @ step[~free]
        try:
            step_free = -np.linalg.solve(h, g)
        except np.linalg.LinAlgError:
            step_free = -np.linalg.lstsq(h, g, rcond=None)[0]
        trial_step = step.copy()
        trial_step[free] = step_free
        new = values + trial_step
        outside = free & ((new < lower) | (new > upper))
        if not outside.any():
            return trial_step
        step[outside] = np.clip(new[outside], lower[outside], upper[outside]) - values[outside]
        free &= ~outside
        if not free.any():
            return step
    return step


def heldout_residuals(engine: Engine, fit: Fit, trials: list[PreparedTrial], prior: np.ndarray) -> list[np.ndarray]:
    """Leave-one-trial-out residuals (n, 2) of each trial (see the module's docstring).

    prior (p,): where a parameter goes when only the left-out trial determines it. Each fold's
    Gauss-Newton step is searched along its line by backtracking: the other trials are
    simulated at the full step, then at half of it and less, until a fraction fits them (with the
    pull towards the prior) at least half as much better than the full fit as the Gauss-Newton
    model promised. A full step overshoots in a curved valley (fatigue rate against floor); a
    step that fits the other trials worse than the full fit is never taken.
    """
    values = fit.values
    if values.size == 0 or len(trials) < 2:
        return [r.copy() for r in fit.residuals]
    jac = fit.jacobian
    flat = _flat(fit.residuals)
    bounds = np.cumsum([0] + [r.size for r in fit.residuals])
    curvature = jac.T @ jac
    gradient = jac.T @ flat
    scale = np.diag(np.maximum(np.diag(curvature), 1e-12 * max(float(np.max(np.diag(curvature))), 1e-300)))
    sse = np.array([float(np.sum(r ** 2)) for r in fit.residuals])

    def penalty(point):
        offset = point - prior
        return float(_PRIOR_WEIGHT * offset @ scale @ offset)

    n = len(trials)
    steps, predicted = [], []
    for k in range(n):
        rows = slice(bounds[k], bounds[k + 1])
        jac_k, r_k = jac[rows], flat[rows]
        curvature_rest = curvature - jac_k.T @ jac_k + _PRIOR_WEIGHT * scale
        gradient_rest = gradient - jac_k.T @ r_k + _PRIOR_WEIGHT * scale @ (values - prior)
        step = _bounded_step(curvature_rest, gradient_rest, values, fit.space.lower, fit.space.upper)
        steps.append(step)
        predicted.append((float(gradient_rest @ step), float(step @ curvature_rest @ step)))

    def promised(k: int, fraction: float) -> float:
        """The decrease of fold k's objective (the other trials) that the Gauss-Newton model
        promises at `fraction` of its step: -(2 f g's + f^2 s'Hs)."""
        g_s, s_h_s = predicted[k]
        return -(2.0 * fraction * g_s + fraction ** 2 * s_h_s)

    # backtracking along each fold's line, all folds' next fraction simulated at once: the other
    # trials first; the left-out trial only at the fraction chosen (its residual is what the fold
    # reports, never what chooses). A fraction is taken when it gives at least _SUFFICIENT of the
    # decrease promised; most folds take the full step, so a fold costs about n - 1 simulations.
    chosen: list[float | None] = [None] * n
    at_fit = [sse.sum() - sse[k] + penalty(values) for k in range(n)]  # each fold's objective at the full fit
    best = [(objective, None) for objective in at_fit]
    # a fold whose step promises nothing (every parameter held at a bound) stays at the full fit
    open_folds = [k for k in range(n) if promised(k, 1.0) > 0.0]
    for fraction in _LINE_FRACTIONS:
        if not open_folds:
            break
        jobs = [(fit.space, values + fraction * steps[k], trial)
                for k in open_folds for j, trial in enumerate(trials) if j != k]
        simulated = engine.run(jobs)
        still_open = []
        for i, k in enumerate(open_folds):
            others = trials[:k] + trials[k + 1:]
            residuals = _residuals(simulated[i * (n - 1):(i + 1) * (n - 1)], others)
            objective = sum(float(np.sum(r ** 2)) for r in residuals) + penalty(values + fraction * steps[k])
            if objective < best[k][0]:
                best[k] = (objective, fraction)
            if at_fit[k] - objective >= _SUFFICIENT * promised(k, fraction):
                chosen[k] = fraction
            else:
                still_open.append(k)
        open_folds = still_open
    for k in open_folds:  # no fraction gave enough: the best one tried, if it beats the full fit
        chosen[k] = best[k][1]
    moved = [k for k in range(n) if chosen[k] is not None]
    left_out = engine.run((fit.space, values + chosen[k] * steps[k], trials[k]) for k in moved)
    out = [r.copy() for r in fit.residuals]
    for k, angles in zip(moved, left_out):
        out[k] = _residuals([angles], [trials[k]])[0]
    return out
