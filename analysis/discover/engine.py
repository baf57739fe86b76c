"""Many simulations at once: trials of different lengths and parameter sets, on every core.

The compiled integrator releases the GIL, so a thread pool runs one (parameter set, trial)
pair per core with no copying and no process start-up; `simulate_batch` would need one shared
time grid, which a set of measured trials does not have.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from fesloop.leg.integrator import integrate
from fesloop.leg.state import LegState, joint_angles
from fesloop.leg.trial import Trial

__all__ = ["PreparedTrial", "prepare", "Engine", "FIT_MAX_STEP"]

FIT_MAX_STEP = 5e-3
"""RK4 step used while fitting, s: 2 steps per 10 ms sample, within 6e-5 rad of the accurate
default (bench_leg), 150x below 0.5 deg of goniometer noise, and half the cost of 2.5 ms."""


@dataclass(frozen=True)
class PreparedTrial:
    """A trial as the integrator wants it. measured (n, 2) hip, knee angles, rad."""

    trial: Trial
    time: np.ndarray
    levels: np.ndarray
    torques: np.ndarray
    measured: np.ndarray
    start: np.ndarray  # hip angle, knee angle, hip velocity, knee velocity

    @property
    def name(self) -> str:
        return self.trial.name

    @property
    def samples(self) -> int:
        return self.time.size


def prepare(trial: Trial) -> PreparedTrial:
    return PreparedTrial(trial=trial, time=np.ascontiguousarray(trial.time, dtype=float),
                         levels=np.ascontiguousarray(trial.levels, dtype=float),
                         torques=np.ascontiguousarray(trial.torques, dtype=float),
                         measured=np.column_stack([trial.hip_angle, trial.knee_angle]).astype(float),
                         start=np.array([trial.hip_angle[0], trial.knee_angle[0], trial.hip_velocity0,
                                         trial.knee_velocity0], dtype=float))


class Engine:
    """Runs simulations of a `ModelSpace` on `PreparedTrial`s over a pool of threads.

    Use as a context manager, or call `close`. workers: threads (default: the machine's cores).
    """

    def __init__(self, workers: int | None = None, max_step: float = FIT_MAX_STEP):
        self.workers = workers or os.cpu_count() or 1
        self.max_step = float(max_step)
        self._pool = ThreadPoolExecutor(max_workers=self.workers) if self.workers > 1 else None
        self.simulations = 0
        self.simulated_seconds = 0.0

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def _one(self, space, values, trial: PreparedTrial, full: bool, max_step: float) -> np.ndarray:
        p, epar = space.vectors(values)
        x0 = LegState(0.0, *trial.start, effect_states=space.rested_state).to_vector()
        states = integrate(p, space.codes, space.par_offsets, space.state_offsets, epar, x0, float(trial.time[0]),
                           trial.time, trial.time, trial.levels, space.torques(values, trial), max_step)
        return states if full else joint_angles(states)

    def run(self, jobs, *, full: bool = False, max_step: float | None = None) -> list[np.ndarray]:
        """Simulate each (space, values, trial) in `jobs`; the angles (n, 2) rad of each, or
        with full=True every state (n, nx), in the order of `jobs`. max_step: s, default the
        engine's."""
        jobs = list(jobs)
        max_step = self.max_step if max_step is None else float(max_step)
        self.simulations += len(jobs)
        self.simulated_seconds += sum(float(t.time[-1] - t.time[0]) for _, _, t in jobs)
        if self._pool is None or len(jobs) == 1:
            return [self._one(space, values, trial, full, max_step) for space, values, trial in jobs]
        # longest first, so that no thread is left with a long trial at the end
        order = sorted(range(len(jobs)), key=lambda i: -jobs[i][2].samples)
        futures = {i: self._pool.submit(self._one, *jobs[i], full, max_step) for i in order}
        return [futures[i].result() for i in range(len(jobs))]
