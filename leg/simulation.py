"""Offline simulation of the leg: one trial, a batch, or step by step (for the plant node).

`simulate(subject, trial)` drives the subject with the trial's inputs from its first sample
(angles from the trial, velocities from it or 0, activations 0, effect states rested) and
returns a `SimulationResult` sampled at the trial's time stamps. `simulate_batch` does the
same for N subjects (parameter sets) and/or N trials on one time grid, in parallel.
`LegSimulator` advances one leg tick by tick under zero-order-hold stimulation.

Conventions: ``docs/MODEL.md`` (rad, rad/s, N m, s; flexion positive; M_S in extension direction).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fesloop.leg import layout
from fesloop.leg.effects import EffectArrays, effect_arrays
from fesloop.leg.integrator import integrate, integrate_batch
from fesloop.leg.numerics import DEFAULT_MAX_STEP
from fesloop.leg.parameters import Subject, max_delay, min_delay, parameter_vector
from fesloop.leg.state import LegState
from fesloop.leg.trial import Trial

__all__ = ["DEFAULT_MAX_STEP", "SimulationResult", "simulate", "simulate_batch", "initial_state",
           "state_names", "LegSimulator"]

_HISTORY_ROWS = 64  # inputs a LegSimulator's buffers hold before it moves them (a delay of 30 ms keeps 4)
LATE_MARGIN_S = 1e-9  # a level given late must still reach every muscle this long after now (see LegSimulator.hold)


def state_names(subject: Subject) -> tuple[str, ...]:
    names = ["hip_angle", "knee_angle", "hip_velocity", "knee_velocity"]
    names += [f"activation_{m}" for m in layout.MUSCLES]
    names += [f"activation_rate_{m}" for m in layout.MUSCLES]
    return tuple(names) + effect_arrays(subject).state_names


@dataclass(frozen=True)
class SimulationResult:
    """time (n,) s; states (n, nx) in `fesloop.leg.layout` order; state_names (nx,)."""

    time: np.ndarray
    states: np.ndarray
    state_names: tuple[str, ...]

    def __post_init__(self):
        if self.states.shape != (self.time.size, len(self.state_names)):
            raise ValueError(f"SimulationResult.states has shape {self.states.shape}, expected "
                             f"{(self.time.size, len(self.state_names))}")

    def __getitem__(self, name: str) -> np.ndarray:
        """A state's trace by name, e.g. result["knee_angle"] (rad)."""
        return self.states[:, self.state_names.index(name)]

    @property
    def hip_angle(self) -> np.ndarray:
        return self.states[:, layout.X_HIP_ANGLE]

    @property
    def knee_angle(self) -> np.ndarray:
        return self.states[:, layout.X_KNEE_ANGLE]

    @property
    def activation(self) -> np.ndarray:
        """(n, 4) activations in MUSCLES order."""
        return self.states[:, layout.X_ACTIVATION:layout.X_ACTIVATION + layout.N_MUSCLES]


def initial_state(subject: Subject, hip_angle: float = 0.0, knee_angle: float = 0.0,
                  hip_velocity: float = 0.0, knee_velocity: float = 0.0, time: float = 0.0) -> LegState:
    """A state at the given pose, activations 0 and every effect state at its rested value."""
    return LegState(time=time, hip_angle=hip_angle, knee_angle=knee_angle, hip_velocity=hip_velocity,
                    knee_velocity=knee_velocity, effect_states=effect_arrays(subject).rested_state.copy())


def _trial_start(subject: Subject, trial: Trial) -> np.ndarray:
    return initial_state(subject, float(trial.hip_angle[0]), float(trial.knee_angle[0]),
                         trial.hip_velocity0, trial.knee_velocity0, float(trial.time[0])).to_vector()


def simulate(subject: Subject, trial: Trial, *, max_step: float = DEFAULT_MAX_STEP,
             x0: np.ndarray | None = None) -> SimulationResult:
    """Simulate `trial`'s inputs on `subject` from the trial's first sample.

    x0 overrides the initial state vector (default: the trial's start, at rest).
    """
    arrays = effect_arrays(subject)
    x_start = _trial_start(subject, trial) if x0 is None else np.asarray(x0, dtype=float)
    time = np.ascontiguousarray(trial.time, dtype=float)
    states = integrate(parameter_vector(subject), arrays.codes, arrays.par_offsets, arrays.state_offsets,
                       arrays.params, x_start, float(time[0]), time, time,
                       np.ascontiguousarray(trial.levels, dtype=float),
                       np.ascontiguousarray(trial.torques, dtype=float), float(max_step))
    return SimulationResult(time=time, states=states, state_names=state_names(subject))


def simulate_batch(subjects: Subject | Sequence[Subject], trials: Trial | Sequence[Trial], *,
                   max_step: float = DEFAULT_MAX_STEP) -> np.ndarray:
    """Simulate N parameter sets and/or N trials at once, in parallel over the batch.

    Give one subject and N trials, N subjects and one trial, or N of each (paired). All
    subjects must list the same effects in the same order; all trials must share one time
    grid; as many free terms (each its own joint and feature). Returns states (N, n_samples,
    nx), each member as `simulate` would give it.
    """
    subjects = [subjects] if isinstance(subjects, Subject) else list(subjects)
    trials = [trials] if isinstance(trials, Trial) else list(trials)
    n = max(len(subjects), len(trials))
    if len(subjects) not in (1, n) or len(trials) not in (1, n):
        raise ValueError(f"simulate_batch: {len(subjects)} subjects and {len(trials)} trials; give 1 or N of each")
    effect_names = tuple(e.name for e in subjects[0].effects)
    for subject in subjects:
        if tuple(e.name for e in subject.effects) != effect_names:
            raise ValueError("simulate_batch: every subject must list the same effects in the same order")
        if len(subject.terms) != len(subjects[0].terms):  # a term's joint and feature are its parameters
            raise ValueError("simulate_batch: every subject must have as many free terms")
    time = np.ascontiguousarray(trials[0].time, dtype=float)
    for trial in trials:
        if trial.time.shape != time.shape or not np.array_equal(trial.time, time):
            raise ValueError(f"simulate_batch: trial {trial.name!r} has another time grid than {trials[0].name!r}")
    subjects = subjects * n if len(subjects) == 1 else subjects
    trials = trials * n if len(trials) == 1 else trials
    arrays = [effect_arrays(s) for s in subjects]
    p = np.stack([parameter_vector(s) for s in subjects])
    epar = np.stack([a.params for a in arrays]) if arrays[0].params.size else np.zeros((n, 0))
    x0 = np.stack([_trial_start(s, t) for s, t in zip(subjects, trials)])
    levels = np.ascontiguousarray(np.stack([t.levels for t in trials]), dtype=float)
    torques = np.ascontiguousarray(np.stack([t.torques for t in trials]), dtype=float)
    first = arrays[0]
    return integrate_batch(p, first.codes, first.par_offsets, first.state_offsets, epar, x0, float(time[0]),
                           time, time, levels, torques, float(max_step))


class LegSimulator:
    """One leg advanced step by step, for the plant node and the lockstep reference.

    >>> leg = LegSimulator(subject, initial_state(subject, knee_angle=0.5))
    >>> leg.advance(levels=[0, 0, 0, 0.3], duration=0.01)   # hold 30 % quadriceps for 10 ms

    Each call holds `levels` (stimulation in [0, 1], MUSCLES order) and the external torques
    (hip flexion, knee extension, N m) from the current time for `duration` s; each muscle
    sees the level after its own delay, exactly as `simulate` does with the same samples.

    A level may also be given late (`hold`, then `advance_held`): a muscle sees a level only
    after its delay, so the leg can be advanced over [t, t + duration) before the levels from
    t_j on are known, provided t_j + (the shortest delay) > t + duration. The result is the
    same, bit for bit, as if they had been given in time: the integrator reads no input before
    a muscle sees it. A lockstep plant steps ahead of its answers this way (fesloop.nodes.steps).
    """

    def __init__(self, subject: Subject, state: LegState | None = None, *, max_step: float = DEFAULT_MAX_STEP):
        self.subject = subject
        self._p = parameter_vector(subject)
        self._effects: EffectArrays = effect_arrays(subject)
        self._max_step = float(max_step)
        self._max_delay = max_delay(subject)
        self.min_delay = min_delay(subject)  # s: how late a level may be given (`hold`)
        state = state if state is not None else initial_state(subject)
        self._x = state.to_vector()
        if self._x.size != layout.STATE_BASE + self._effects.n_states:
            raise ValueError(f"LegSimulator: state has {self._x.size} entries, the subject needs "
                             f"{layout.STATE_BASE + self._effects.n_states}")
        self.time = float(state.time)
        # The inputs still held (the integrator's input_times, input_levels, input_torques) are
        # rows first..end of these buffers, written in place: views of them go to `integrate`,
        # where building three arrays from lists a tick cost more than the integration.
        self._history_times = np.empty(_HISTORY_ROWS)
        self._history_levels = np.empty((_HISTORY_ROWS, layout.N_MUSCLES))
        self._history_torques = np.empty((_HISTORY_ROWS, 2))
        self._first = self._end = 0
        self._output_time = np.empty(1)

    @property
    def state(self) -> LegState:
        return LegState.from_vector(self._x, self.time)

    @property
    def state_vector(self) -> np.ndarray:
        return self._x.copy()

    def advance(self, levels, duration: float, torques=(0.0, 0.0)) -> LegState:
        """Hold `levels` and `torques` from now for `duration` s; returns the new state."""
        if not duration > 0.0:
            raise ValueError(f"LegSimulator.advance: duration must be > 0 s, got {duration!r}")
        self._push(self.time, levels, torques)
        return self.advance_held(duration)

    def hold(self, at_time: float, levels) -> None:
        """Hold `levels` from `at_time` (s) on, given late: `at_time` may lie before now as long
        as no muscle has seen it yet (at_time + min_delay > now), and after the last level given.
        The external torques held go on (they reach the leg without delay)."""
        at_time = float(at_time)
        if self._end > self._first and not at_time > self._history_times[self._end - 1]:
            raise ValueError(f"LegSimulator.hold: at_time {at_time!r} s is not after the last input "
                             f"({float(self._history_times[self._end - 1])!r} s)")
        if not at_time + self.min_delay > self.time + LATE_MARGIN_S:
            raise ValueError(f"LegSimulator.hold: levels from {at_time!r} s come too late: a muscle "
                             f"{self.min_delay!r} s behind has seen {self.time!r} s already")
        torques = self._history_torques[self._end - 1] if self._end > self._first else (0.0, 0.0)
        self._push(at_time, levels, np.array(torques))

    def advance_held(self, duration: float) -> LegState:
        """Advance `duration` s on the inputs given so far (`advance`, `hold`); the caller
        answers for every level that muscles would see before now + duration having been given.
        Returns the new state."""
        if not duration > 0.0:
            raise ValueError(f"LegSimulator.advance_held: duration must be > 0 s, got {duration!r}")
        self._forget_old_inputs()
        end = self.time + float(duration)
        self._output_time[0] = end
        held = slice(self._first, self._end)
        out = integrate(self._p, self._effects.codes, self._effects.par_offsets, self._effects.state_offsets,
                        self._effects.params, self._x, self.time, self._output_time, self._history_times[held],
                        self._history_levels[held], self._history_torques[held], self._max_step)
        self._x = out[0]
        self.time = end
        return self.state

    def _push(self, at_time: float, levels, torques) -> None:
        levels = np.asarray(levels, dtype=float).reshape(layout.N_MUSCLES)
        torques = np.asarray(torques, dtype=float).reshape(2)
        if self._end == self._history_times.size:
            self._make_room()
        row = self._end
        self._history_times[row] = at_time
        self._history_levels[row] = levels
        self._history_torques[row] = torques
        self._end = row + 1

    def _forget_old_inputs(self) -> None:
        # Keep the newest input that started before (now - longest delay): it is still the one
        # a delayed muscle sees; everything older can no longer reach any muscle.
        horizon = self.time - self._max_delay
        times = self._history_times
        for index in range(self._end - 1, self._first, -1):
            if times[index] <= horizon:
                self._first = index
                break

    def _make_room(self) -> None:
        """Move the inputs still held to the front of the buffers (new ones twice as large if
        they fill more than half)."""
        first, end = self._first, self._end
        rows = self._history_times.size
        if 2 * (end - first) > rows:
            rows *= 2
        for name in ("_history_times", "_history_levels", "_history_torques"):
            old = getattr(self, name)
            buffer = np.empty((rows, *old.shape[1:]))
            buffer[:end - first] = old[first:end]
            setattr(self, name, buffer)
        self._first, self._end = 0, end - first
