"""PID + model-based feedforward (calling convention: `fesloop.controllers.base`).

Per joint, the net activation (positive = flexor) is

    u = clip(u_ff + bias + kp e + I + D, -limit, limit),   u_ff = feedforward flexor - extensor level

with u_ff from `FeedforwardController` (the model inverted along the reference, look-ahead
included) and the PID of `fesloop.controllers.pid.JointPID` on the remaining error.

Two degrees of freedom: the feedforward inverts the model along a FEASIBLE version y of the
reference r (its prefilter, ``[controller.feedforward] prefilter_hz``, on by default: y = r on a
smooth reference, a critically damped 4th-order transition where r jumps), and the PID's error is
e = y(t) - measured, not r(t) - measured. Without model error the leg follows y, so the PID has
nothing to do; its job is the model error. On the raw error the PID would see the part of a step
that no stimulation can follow (40 deg at the instant of a 10 -> 50 deg step): kp e saturates
the flexor and reinstates the slam the prefilter removes, the integral winds up over the rise
(overshoot), and D on the error (the default here) kicks at the jump. With the prefilter off
(prefilter_hz = 0) y = r and this is the PID on the reference error. The
feedforward net, clipped to [-limit, limit], is the PID's bias at every tick, so the PID's
anti-windup (conditional integration, and bias + I kept within the limits) sees the total
output: the integral does not wind up while feedforward + PID saturates. The PID's share
u - u_ff goes to the flexor when positive, else to the extensor, on top of the feedforward's
four levels, so that the feedforward's antagonist split (with the ``co_contraction`` floor it
inverts the model with) is kept as it is: without model error the PID has nothing to do and the
output is the feedforward's.

`seed_from(levels)` makes the next output's net activation per joint equal that of `levels`
(bumpless swap, as far as the limits allow): the PID's integral absorbs the difference from the
feedforward. A joint table's ``bias`` adds to the feedforward.

Config ([controller], type = "pid+feedforward")::

    co_contraction, output_limit, derivative_filter_s, anti_windup   # as "pid"
    derivative_on = "error"   # default here: D on the measurement would damp the motion the
                              # feedforward makes (kd * reference velocity against it)
    [controller.hip]   kp, ki, kd, bias     # as "pid"; absent: the defaults of "pid"
    [controller.knee]  likewise
    [controller.feedforward]                # optional: compensate_delay, invert_activation,
                                            # derivative_step_s, prefilter_hz, prefilter_order
                                            # (see controllers/feedforward.py)
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

from fesloop.controllers.base import JointSample, ReferenceSample, is_valid_period
from fesloop.controllers.feedforward import FeedforwardController, FeedforwardOptions, finite_inputs
from fesloop.controllers.pid import JointGains, PIDConfig, PIDController
from fesloop.leg.parameters import Subject
from fesloop.schema import parse

__all__ = ["PIDFeedforwardController", "PIDFeedforwardConfig"]


class PIDFeedforwardConfig(PIDConfig, frozen=True):
    """[controller] of type "pid+feedforward": the PID's keys and [controller.feedforward]."""

    derivative_on: Literal["measurement", "error"] = "error"
    feedforward: FeedforwardOptions = FeedforwardOptions()


class PIDFeedforwardController:
    """Feedforward plus PID on the residual error, anti-windup on the total (module docstring).

    >>> ctrl = PIDFeedforwardController(subject, co_contraction=0.1)
    >>> ctrl.set_trajectory(reference)
    >>> levels = ctrl.update(t, state, reference.sample(t), dt=0.01)
    """

    def __init__(self, subject: Subject, *, hip: JointGains | dict | None = None, knee: JointGains | dict | None = None,
                 feedforward: dict | None = None, co_contraction: float = 0.0, output_limit: float = 1.0,
                 derivative_filter_s: float = 0.02, anti_windup: bool = True, derivative_on: str = "error",
                 name: str = "pid+feedforward", source: str = "<config>"):
        self.name = name
        self.pid = PIDController(hip=hip, knee=knee, derivative_filter_s=derivative_filter_s, output_limit=output_limit,
                                 co_contraction=co_contraction, anti_windup=anti_windup, derivative_on=derivative_on,
                                 name=name, source=source)
        options = parse(FeedforwardOptions, {} if feedforward is None else feedforward, source=source,
                        table="controller.feedforward")
        self.feedforward = FeedforwardController(subject, co_contraction=self.pid.co_contraction,
                                                 output_limit=self.pid.output_limit, source=source,
                                                 table="controller.feedforward", **msgspec.structs.asdict(options))
        self.limit = self.pid.output_limit - self.pid.co_contraction
        self._bias = (self.pid.hip_gains.bias, self.pid.knee_gains.bias)
        self._terms = self._collect(active=False)

    Config = PIDFeedforwardConfig

    @classmethod
    def from_config(cls, config: PIDFeedforwardConfig | dict, *, subject=None,
                    source: str = "<config>") -> "PIDFeedforwardController":
        """Build from a parsed `PIDFeedforwardConfig` or a [controller] table (without its
        ``type``); `subject` is required."""
        if not isinstance(config, PIDFeedforwardConfig):
            config = parse(PIDFeedforwardConfig, config, source=source, table="controller")
        if subject is None:
            raise ValueError(f"{source}: the pid+feedforward controller needs the subject model (subject=...)")
        return cls(subject, **msgspec.structs.asdict(config), source=source)

    def set_trajectory(self, reference) -> None:
        """The whole reference, for the feedforward's look-ahead (see `FeedforwardController`)."""
        self.feedforward.set_trajectory(reference)

    def reset(self) -> None:
        self.pid.reset()
        self.feedforward.reset()
        self._terms = self._collect(active=False)

    def seed_from(self, levels: np.ndarray) -> None:
        self.pid.seed_from(levels)

    def update(self, t: float, state: JointSample, reference: ReferenceSample, dt: float) -> np.ndarray:
        """Levels (4,) in [0, output_limit]; zeros (and no change of state) unless all inputs are finite."""
        if not (finite_inputs(t, state, reference) and is_valid_period(dt)):
            self._terms = self._collect(active=False)
            self.pid.hip._last = self.pid.knee._last = None      # no derivative across a gap
            return np.zeros(4)
        dt, limit = float(dt), self.limit
        ff = self.feedforward.update(t, state, reference, dt)
        levels = ff.copy()
        feasible = self.feedforward.feasible()                 # the PID's reference (module docstring)
        hip_ref, knee_ref = feasible if feasible is not None else (reference.hip_angle, reference.knee_angle)
        for index, pid, bias, ref, meas in ((0, self.pid.hip, self._bias[0], hip_ref, state.hip_angle),
                                            (2, self.pid.knee, self._bias[1], knee_ref, state.knee_angle)):
            u_ff = min(max(float(ff[index] - ff[index + 1]), -limit), limit)
            g = pid.gains
            pid.gains = JointGains(g.kp, g.ki, g.kd, min(max(bias + u_ff, -limit), limit))
            u = pid(float(ref), float(meas), dt)
            if not math.isfinite(u):
                self._terms = self._collect(active=False)
                return np.zeros(4)
            correction = u - u_ff                    # the PID's share (with the table's bias) of the total
            if correction > 0.0:
                levels[index] += correction
            else:
                levels[index + 1] -= correction
        self._terms = self._collect(active=True)
        return np.clip(levels, 0.0, self.pid.output_limit, out=levels)

    def terms(self) -> dict[str, float]:
        """The PID's terms (hip_/knee_ error rad = feasible reference - measured, p, i, d, u = total
        net activation) and the feedforward's (hip_/knee_ ff net activation, torque N m,
        look_ahead_s, trajectory)."""
        return dict(self._terms)

    def _collect(self, active: bool) -> dict[str, float]:
        out = self.pid._collect(active=active)
        out.update({k: v for k, v in self.feedforward.terms().items() if k != "active"} if active else
                   {k: 0.0 for k in ("trajectory", "look_ahead_s", "hip_torque", "knee_torque", "hip_ff", "knee_ff")})
        return out

    def __repr__(self) -> str:
        return (f"PIDFeedforwardController(pid={self.pid!r}, feedforward={self.feedforward!r}, name={self.name!r})")
