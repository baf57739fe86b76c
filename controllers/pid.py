"""PID per joint with antagonist allocation (calling convention: `fesloop.controllers.base`).

Each joint's PID (`JointPID`, simple-pid sized) gives a net activation u in
[-limit, limit], positive = flexor, from the angle error e = reference - measurement (rad):

    u = bias + kp e + I + D,    I += ki e dt,    D = -kd d/dt(measurement), filtered

- Derivative on measurement (a reference step gives no kick), through a first-order low-pass
  of time constant ``derivative_filter_s`` (backward Euler; 0 = unfiltered). The first update
  after a reset has D = 0. ``derivative_on = "error"`` exists only to compare against.
- Anti-windup by conditional integration (clamping): the integral grows only while the output
  is inside the limits, and only up to the value that puts the output on the limit; it is never
  pulled back by the saturation itself. I is also clamped so that bias + I stays within the
  limits. ``anti_windup = false`` integrates freely (for comparisons only). Clamping cannot
  stop the integral from carrying a saturation that P does not: with a small kp (the defaults)
  a long blocked error still leaves I near the limit (tests/test_controllers.py measures both).
- Bumpless hot swap: `seed_from(levels)` takes the net activation flexor - extensor of each
  joint; the next update sets I so that its output equals it (within the limits).
- Inputs that are not finite (or dt <= 0) give zero levels and leave the integral alone; the
  derivative restarts on the next valid sample.
- limit = output_limit - co_contraction, so that the flexor level u + floor never exceeds
  ``output_limit``; `allocate` turns (hip u, knee u) into the four levels.

Config ([controller], type = "pid"; every key optional, defaults below)::

    derivative_filter_s = 0.02   # s
    output_limit = 1.0           # max level of any muscle, (0, 1]
    co_contraction = 0.0         # level floor on both muscles of a joint, [0, output_limit)
    anti_windup = true
    derivative_on = "measurement"
    [controller.hip]   kp (1/rad), ki (1/(rad s)), kd (s/rad), bias (net activation, [-1, 1])
    [controller.knee]  likewise
A joint table that is absent gives the default gains below; one that is given replaces them
(its missing gains are 0).
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

from fesloop.controllers.base import (CoContraction, JointSample, OutputLimit, ReferenceSample, allocate,
                                      check_level_limits, is_finite_sample, is_valid_period, net_activation)
from fesloop.schema import Table, number, parse

__all__ = ["JointGains", "JointPID", "PIDController", "PIDConfig", "DEFAULT_HIP_GAINS", "DEFAULT_KNEE_GAINS",
           "CO_CONTRACTION_HIP_GAINS", "CO_CONTRACTION_KNEE_GAINS"]


class JointGains(Table, frozen=True):
    """[controller.<joint>]: kp 1/rad, ki 1/(rad s), kd s/rad (all >= 0); bias: constant net
    activation in [-1, 1]. A gain not given is 0."""

    kp: number(ge=0, unit="1/rad") = 0.0
    ki: number(ge=0, unit="1/(rad s)") = 0.0
    kd: number(ge=0, unit="s/rad") = 0.0
    bias: number(ge=-1, le=1, unit="net activation") = 0.0


# Found by simulation on subjects/default.toml at 100 Hz with co_contraction = 0 (Nelder-Mead on
# the ITAE of knee and hip steps, then rounded; tests/test_controllers.py checks them): a knee step
# 10 -> 40 deg with the hip held at 0 is within about 2 deg after 1.5 s. The leg is a lightly
# damped pendulum behind a 1.5 Hz activation lag and a 30 ms delay, so proportional gain adds
# stiffness where the phase is already gone: kp of 2-4 /rad oscillates without co-contraction.
# With co_contraction = 0.1 (the muscles' torque-velocity factor then damps the joint) the knee
# takes kp = 1.5, ki = 2.0, kd = 0.3 (CO_CONTRACTION_KNEE_GAINS) and settles in about 0.7 s.
DEFAULT_HIP_GAINS = JointGains(kp=0.1, ki=2.0, kd=0.2)
DEFAULT_KNEE_GAINS = JointGains(kp=0.2, ki=0.7, kd=0.09)
CO_CONTRACTION_HIP_GAINS = JointGains(kp=0.1, ki=2.0, kd=0.15)
CO_CONTRACTION_KNEE_GAINS = JointGains(kp=1.5, ki=2.0, kd=0.3)



class PIDConfig(Table, frozen=True):
    """[controller] of type "pid" (the module docstring)."""

    hip: JointGains = DEFAULT_HIP_GAINS
    knee: JointGains = DEFAULT_KNEE_GAINS
    derivative_filter_s: number(ge=0, le=10, unit="s") = 0.02
    output_limit: OutputLimit = 1.0
    co_contraction: CoContraction = 0.0
    anti_windup: bool = True
    derivative_on: Literal["measurement", "error"] = "measurement"

    def __post_init__(self):
        check_level_limits(self)


_TERM_NAMES = ("active", *(f"{joint}_{term}" for joint in ("hip", "knee") for term in ("error", "p", "i", "d", "u")))
"""The keys of `PIDController.terms`, in their order."""


class JointPID:
    """One joint: `pid(reference, measurement, dt)` -> net activation in [-limit, limit].

    NaN when the inputs make any term non-finite (e.g. 1e300 rad): the integral, the seed and
    the terms stay as they were, the derivative restarts.

    Terms of the last call: `error` rad, `p`, `i`, `d`, `output` (net activation).
    """

    def __init__(self, gains: JointGains, *, limit: float = 1.0, derivative_filter_s: float = 0.02,
                 anti_windup: bool = True, derivative_on: str = "measurement"):
        self.gains, self.limit, self.tau = gains, float(limit), float(derivative_filter_s)
        self.anti_windup, self.derivative_on = bool(anti_windup), derivative_on
        self.reset()

    def reset(self) -> None:
        self.error = self.p = self.i = self.d = self.output = 0.0
        self._last = None     # last differentiated signal (-measurement or error)
        self._rate = 0.0      # its filtered rate
        self._seed = None     # pending bumpless seed (net activation)

    def seed(self, net: float) -> None:
        """Make the next output equal `net` as far as the limits allow (bumpless transfer)."""
        self._seed = float(np.clip(net, -self.limit, self.limit))

    def __call__(self, reference: float, measurement: float, dt: float) -> float:
        g, limit = self.gains, self.limit
        e = reference - measurement
        p = g.kp * e
        x = e if self.derivative_on == "error" else -measurement
        rate = self._rate
        if self._last is not None:
            rate += dt / (self.tau + dt) * ((x - self._last) / dt - rate)
        d = g.kd * rate
        low, high = -limit - g.bias, limit - g.bias          # bounds on I: bias + I within limits
        if self._seed is not None:
            i = min(max(self._seed - g.bias - p - d, low), high)
        elif self.anti_windup:
            i = self.i + g.ki * e * dt
            free = g.bias + p + d
            if i > self.i and free + i > limit:                # integrate only up to the limit
                i = max(self.i, limit - free)
            elif i < self.i and free + i < -limit:
                i = min(self.i, -limit - free)
            i = min(max(i, low), high)
        else:
            i = self.i + g.ki * e * dt
        u = g.bias + p + i + d
        # absurd input: commit nothing, signal NaN. u sums p, i and d, and a sum with a term that is
        # not finite is not finite; e is in p = kp e (inf, or NaN when kp = 0, if e is not finite)
        if not math.isfinite(u):
            self._last, self._rate = None, 0.0
            return math.nan
        self._last, self._rate, self._seed = x, rate, None
        self.error, self.p, self.i, self.d = e, p, i, d
        self.output = min(max(u, -limit), limit)
        return self.output


class PIDController:
    """Hip and knee PIDs plus antagonist allocation; see the module docstring for the keys.

    >>> pid = PIDController(knee=JointGains(kp=0.2, ki=0.7, kd=0.09))
    >>> levels = pid.update(t, state, reference, dt=0.01)   # (4,) levels in [0, 1]
    """

    Config = PIDConfig

    def __init__(self, hip: JointGains | dict | None = None, knee: JointGains | dict | None = None, *,
                 derivative_filter_s: float = 0.02, output_limit: float = 1.0, co_contraction: float = 0.0,
                 anti_windup: bool = True, derivative_on: str = "measurement", name: str = "pid",
                 source: str = "<config>"):
        given = dict(hip=hip, knee=knee, derivative_filter_s=derivative_filter_s, output_limit=output_limit,
                     co_contraction=co_contraction, anti_windup=anti_windup, derivative_on=derivative_on)
        s = parse(PIDConfig, {k: v for k, v in given.items() if v is not None}, source=source, table="controller")
        self.name = name
        self.hip_gains, self.knee_gains = s.hip, s.knee
        self.derivative_filter_s, self.output_limit = s.derivative_filter_s, s.output_limit
        self.co_contraction, self.anti_windup, self.derivative_on = s.co_contraction, s.anti_windup, s.derivative_on
        options = dict(limit=self.output_limit - self.co_contraction, derivative_filter_s=self.derivative_filter_s,
                       anti_windup=self.anti_windup, derivative_on=self.derivative_on)
        self.hip, self.knee = JointPID(self.hip_gains, **options), JointPID(self.knee_gains, **options)
        self._terms = self._collect(active=False)

    @classmethod
    def from_config(cls, config: PIDConfig | dict, *, subject=None, source: str = "<config>") -> "PIDController":
        """Build from a parsed `PIDConfig` or a [controller] table (without its ``type``);
        `subject` is not needed."""
        if not isinstance(config, PIDConfig):
            config = parse(PIDConfig, config, source=source, table="controller")
        return cls(**msgspec.structs.asdict(config), source=source)

    def reset(self) -> None:
        self.hip.reset()
        self.knee.reset()
        self._terms = self._collect(active=False)

    def seed_from(self, levels: np.ndarray) -> None:
        hip_net, knee_net = net_activation(levels)
        self.hip.seed(hip_net)
        self.knee.seed(knee_net)

    def update(self, t: float, state: JointSample, reference: ReferenceSample, dt: float) -> np.ndarray:
        """Levels (4,) in [0, output_limit]; zeros (and no change of state) unless all inputs are finite."""
        if not (is_finite_sample(state) and is_finite_sample(reference) and is_valid_period(dt)):
            self._terms = self._collect(active=False)
            self.hip._last = self.knee._last = None     # no derivative across a gap
            return np.zeros(4)
        dt = float(dt)
        hip_u = self.hip(float(reference.hip_angle), float(state.hip_angle), dt)
        knee_u = self.knee(float(reference.knee_angle), float(state.knee_angle), dt)
        if not (math.isfinite(hip_u) and math.isfinite(knee_u)):
            self._terms = self._collect(active=False)
            return np.zeros(4)
        self._terms = self._collect(active=True)
        return allocate(hip_u, knee_u, self.co_contraction, self.output_limit)

    def terms(self) -> dict[str, float]:
        """hip_/knee_ error (rad), p, i, d, u (net activation); active 1.0 when a command was computed."""
        return dict(self._terms)

    def _collect(self, active: bool) -> dict[str, float]:
        if not active:
            return dict.fromkeys(_TERM_NAMES, 0.0)
        hip, knee = self.hip, self.knee   # every term a float already (`JointPID` computes in floats)
        return dict(zip(_TERM_NAMES, (1.0, hip.error, hip.p, hip.i, hip.d, hip.output,
                                      knee.error, knee.p, knee.i, knee.d, knee.output)))

    def __repr__(self) -> str:
        return (f"PIDController(hip={self.hip_gains}, knee={self.knee_gains}, derivative_filter_s="
                f"{self.derivative_filter_s}, output_limit={self.output_limit}, co_contraction={self.co_contraction}, "
                f"anti_windup={self.anti_windup}, derivative_on={self.derivative_on!r}, name={self.name!r})")
