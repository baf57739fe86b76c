"""The plant's physics and sensor, without the bus: a leg and a goniometer.

`Plant` holds the "truth" leg (`fesloop.leg.LegSimulator`) and measures it as a goniometer
would: Gaussian noise (noise_deg, 1 sigma) and quantisation (quantisation_deg) on the angles,
from a seeded generator so that a session is reproducible. A goniometer measures angles only:
with noise or quantisation on, the velocity it reports is the backward difference of the
measured angles; with both off it reports the true velocity.
"""

from __future__ import annotations

import math

import numpy as np

from fesloop.controllers.base import JointSample
from fesloop.leg import LegSimulator, Subject, initial_state

__all__ = ["Plant"]


class Plant:
    def __init__(self, subject: Subject, *, hip_angle: float, knee_angle: float, period_s: float,
                 max_step_s: float, noise_deg: float = 0.0, quantisation_deg: float = 0.0, seed: int = 0):
        self.leg = LegSimulator(subject, initial_state(subject, hip_angle, knee_angle), max_step=max_step_s)
        # The first call of the compiled integrator in a process loads it from numba's cache,
        # which takes up to a second: pay that now, on a throwaway leg, not in the first tick.
        LegSimulator(subject, initial_state(subject, hip_angle, knee_angle), max_step=max_step_s).advance(
            np.zeros(4), period_s)
        self.period_s = float(period_s)
        self._noise = math.radians(noise_deg)
        self._quantum = math.radians(quantisation_deg)
        self._rng = np.random.default_rng(seed)
        self._previous: tuple[float, float] | None = None
        self._state = self.leg.state  # the truth now (what `advance` returns: not computed twice)

    @property
    def ideal_sensor(self) -> bool:
        return self._noise == 0.0 and self._quantum == 0.0

    def measure(self) -> JointSample:
        """The goniometer's reading of the current state (rad, rad/s)."""
        state = self._state
        if self.ideal_sensor:
            return JointSample(state.hip_angle, state.knee_angle, state.hip_velocity, state.knee_velocity)
        hip, knee = state.hip_angle, state.knee_angle
        if self._noise:
            hip, knee = hip + self._noise * self._rng.standard_normal(), knee + self._noise * self._rng.standard_normal()
        if self._quantum:
            hip, knee = self._quantum * round(hip / self._quantum), self._quantum * round(knee / self._quantum)
        if self._previous is None:
            hip_velocity = knee_velocity = 0.0
        else:
            hip_velocity = (hip - self._previous[0]) / self.period_s
            knee_velocity = (knee - self._previous[1]) / self.period_s
        self._previous = (hip, knee)
        return JointSample(hip, knee, hip_velocity, knee_velocity)

    @property
    def time_s(self) -> float:
        """The leg's time now, s (the start of the period `advance` would simulate next)."""
        return self.leg.time

    @property
    def min_delay_s(self) -> float:
        """The shortest activation delay of the leg's muscles, s."""
        return self.leg.min_delay

    def advance(self, levels) -> None:
        """Hold the stimulation levels (MUSCLES order, [0, 1]) for one period."""
        self._state = self.leg.advance(levels, self.period_s)

    def hold(self, at_time_s: float, levels) -> None:
        """The stimulation levels from `at_time_s` on, given late (`LegSimulator.hold`)."""
        self.leg.hold(at_time_s, levels)

    def advance_held(self) -> None:
        """One period on the levels given so far (`LegSimulator.advance_held`)."""
        self._state = self.leg.advance_held(self.period_s)
