"""Model-based feedforward: the stimulation that makes the subject model follow the reference.

Calling convention: `fesloop.controllers.base`; the model and its signs: ``docs/MODEL.md``. From the
reference (angle rad, velocity rad/s, acceleration rad/s^2 of each joint) the controller inverts
the paper's model, Eq. 5 back to Eq. 2, with the subject's parameters (`parameter_vector`):

1. Inverse dynamics (Eq. 5): the net torques M_T (hip, flexion) and M_S (knee, EXTENSION), N m.
2. Eq. 6 with M_ext = 0, minus the passive torques tau_p (Eq. 7, at the reference angle and
   velocity), gives the active torque each joint needs in its flexion direction:
   T_H = tau_Hf - tau_He = M_T + tau_Hp,   T_K = tau_Kf - tau_Ke = -M_S + tau_Kp.
3. Antagonist split with the activation floor c = ``co_contraction`` on both muscles (as
   `allocate` does for the PID): the floor's own torques are c (k_f - k_e), k = f(theta) g(omega)
   (Eq. 3, 4; N m per unit activation at the reference angle and velocity); the rest,
   R = T - c (k_f - k_e), goes to the flexor (A_f = c + R / k_f) when R > 0, else to the extensor
   (A_e = c - R / k_e). A is clipped to [0, output_limit] (a muscle with k = 0 cannot help).
   Some floor is needed to follow a reference exactly where T changes sign: with c = 0 the
   muscle handing over must reach A = 0 with a nonzero slope, which Eq. 2 cannot do with u >= 0
   (measured, hip and knee sines after 6 s: 0.5 / 0.8 deg RMS with c = 0, 0.04 / 0.03 with 0.05). Too
   much floor costs strength: on the gait cycle c = 0.1 saturates the knee flexor in swing.
4. Inverse activation dynamics (Eq. 2): A'' = w^2 (u(t - d) - A) - 2 w A' gives
       u(t) = A(t + d) + (2 / w) A'(t + d) + (1 / w^2) A''(t + d)
   with A(.) the needed activation along the reference. The level is held over one control
   period [t, t + dt) (zero-order hold), so it is evaluated at the middle of that hold:
   look-ahead L = d + dt / 2 for each muscle (its own d and w). A' and A'' are central
   differences of A along the reference, at tau - h, tau, tau + h with h = ``derivative_step_s``,
   then u is clipped to [0, output_limit]. A finite h also smooths what cannot be followed: A has
   kinks where a joint's torque changes sign (the work moves to the other muscle; its impulse in
   A'' is spread over 2 h) and a cubic-spline reference (a "file" reference) has jumps of jerk at
   every knot, which reach A''. Measured on the default subject at 100 Hz, co_contraction 0.05,
   after 8 s: the gait cycle slowed to 4 s (knots every 80 ms) tracks to 1.3 / 1.0 deg RMS (hip /
   knee) with h = 10 ms, 0.14 / 0.24 with h = 50 ms, 0.07 / 0.12 with h = 80 ms; a smooth knee sine
   (5 -> 60 deg, 0.25 Hz) loses little (0.001 -> 0.011 deg RMS at the knee from 10 to 60 ms).

0. Prefilter (the feasible reference; two degrees of freedom with `PIDFeedforwardController`):
   a reference that jumps (a step, a ramp's kinks, a file that is not a closed cycle) cannot be
   inverted: the leg needs A (so the torque, so the acceleration) continuous with a continuous
   A', i.e. an angle with three continuous derivatives (two orders of the activation, two of the
   mechanics). Inverting a step anyway commands a muscle from 1 to 0 within a few ticks, which the
   stimulator's rise limit and the activation cannot follow. So the model is inverted along the
   feasible trajectory y = r + delta: r the raw reference, delta a transient of a critically
   damped filter of order n (``prefilter_order``, default 4 = that relative degree) with all n
   poles at -w, w = 2 pi ``prefilter_hz``: (d/dt + w)^n delta = 0 between jumps, and at a jump of
   r (or of its velocity) delta jumps by minus it, so that y and its first n - 1 derivatives are
   continuous. On a step this is the step response of w^n / (s + w)^n (no overshoot). Measured on
   the knee step 10 -> 50 deg: at 1.5 Hz (the activation's 9.4 rad/s) the flexor's level rises to
   the limit for 0.2 s at the start (the 4th derivative of y jumps there) and then falls smoothly;
   at 2 Hz the needed level is beyond the limit, the feedforward falls from 1 to 0.36 within a few
   ticks and the leg lags (overshoot 8 %). On a reference that is smooth where it is sampled (sines, a
   periodic file cycle) delta stays 0 and the prefilter changes nothing (the raw velocity and
   acceleration are the filter's own feedforward), unlike a plain low-pass that would lag.
   The jumps are found without knowing where they are: the filter's nodes are the raw reference
   sampled every control period dt along the look-ahead (one extra sample a tick); between nodes
   the part of the change of r that its own velocity and acceleration do not explain (corrected
   trapezoidal rule: zero to O(dt^5) in the angle, O(dt^3) in the velocity on a smooth reference)
   is the jump. Every point the feedforward needs (tau - h, tau, tau + h) and the PID's point at t
   are evaluated exactly from the last node before them (closed-form transient), so the look-ahead
   sees one consistent trajectory; the jump's timing is resolved to dt. The filter starts at rest
   (delta = 0, on the reference) at the first update, after `reset`, `set_trajectory`, a new dt
   or a jump of t (backwards, or forward beyond the nodes held). `feasible()` gives y at t.
   Without a trajectory there is no prefilter (the static inverse below).

The reference must be known ahead: the controller host and `fesloop.nodes.offline.run_offline`
hand the session's `Reference` to `set_trajectory` (see
`fesloop.controllers.reference.attach_trajectory`). Without one the controller falls back to the
reference sample at t: the static inverse u = A(t), no look-ahead and no derivative terms.

The measured state is not used (open loop), except that a non-finite one gives zero levels, as
the Controller contract says. The update calls compiled kernels (`leg.equations` inside them)
on buffers allocated once (the prefilter's nodes: at its first start, or a restart that needs more);
only the returned (4,) array is new.

Config ([controller], type = "feedforward"; every key optional)::

    co_contraction = 0.0      # activation floor on both muscles of a joint, [0, output_limit)
    output_limit = 1.0        # max level of any muscle, (0, 1]
    compensate_delay = true   # look ahead by d + dt/2; false: A at t (for comparisons)
    invert_activation = true  # add the (2/w) A' + A''/w^2 terms; false: u = A (for comparisons)
    derivative_step_s = 0.05  # h for A' and A'' (s); 0: the control period dt
    prefilter_hz = 1.5        # w / (2 pi) of the feasible-reference prefilter (step 0), Hz, [0, 50];
                              # 0: invert the raw reference. Default: the default subject's
                              # activation pole (9.4 rad/s). Measured, PID + feedforward on the
                              # knee step 10 -> 50 deg (bench_tracking, nominal; PID alone 6.62 deg
                              # steady RMS): 1.0 Hz 7.62 deg, 1.25 Hz 6.83, 1.5 Hz 6.36 (overshoot
                              # 0.9 %), 1.75 Hz 6.28 (4.6 %), none 7.05 (13.6 %)
    prefilter_order = 4       # n of the prefilter: 2, 3 or 4 (4: y has the 3 continuous derivatives
                              # the inversion needs; order 2 at 0.5-2 Hz still slams the flexor 1 -> 0)
"""

from __future__ import annotations

import math
from typing import Literal

import msgspec
import numpy as np

from fesloop.controllers.base import (CoContraction, JointSample, OutputLimit, ReferenceSample, check_level_limits,
                                      is_valid_period)
from fesloop.leg.compile_cache import numba
from fesloop.leg.equations import joint_passive_torque, joint_torques, muscle_natural_frequency, muscle_torque_of
from fesloop.leg.layout import N_MUSCLES
from fesloop.leg.parameters import Subject, parameter_vector
from fesloop.schema import Table, number, parse

__all__ = ["FeedforwardController", "FeedforwardConfig", "FeedforwardOptions", "needed_activation",
           "inverse_levels", "finite_inputs", "prefilter_advance", "prefilter_shape", "DEFAULT_PREFILTER_HZ",
           "DEFAULT_PREFILTER_ORDER"]

DEFAULT_PREFILTER_HZ = 1.5        # Hz: w = 9.4 rad/s, the default subject's activation natural frequency
DEFAULT_PREFILTER_ORDER = 4


class FeedforwardOptions(Table, frozen=True):
    """The feedforward's own keys ([controller.feedforward] of "pid+feedforward"; module docstring)."""

    compensate_delay: bool = True
    invert_activation: bool = True
    derivative_step_s: number(ge=0, le=1, unit="s", doc="h for A' and A''; 0: the control period") = 0.05
    prefilter_hz: number(ge=0, le=50, unit="Hz", doc="0: no prefilter") = DEFAULT_PREFILTER_HZ
    prefilter_order: Literal[2, 3, 4] = DEFAULT_PREFILTER_ORDER


class FeedforwardConfig(FeedforwardOptions, frozen=True):
    """[controller] of type "feedforward": its options and the level limits."""

    co_contraction: CoContraction = 0.0
    output_limit: OutputLimit = 1.0

    def __post_init__(self):
        check_level_limits(self)
_jit = numba.njit(cache=True, nogil=True, error_model="numpy")


@_jit
def _factor(p, muscle: int, angle: float, velocity: float) -> float:
    """f(theta) g(omega) of one muscle (Eq. 3, 4): N m per unit activation."""
    return muscle_torque_of(p, muscle, 1.0, angle, velocity)


@_jit
def _split(torque: float, k_f: float, k_e: float, floor: float, limit: float):
    """(A_f, A_e) giving the active flexion torque `torque` (N m) above the floor (step 3)."""
    rest = torque - floor * (k_f - k_e)
    a_f, a_e = floor, floor
    if rest > 0.0:
        a_f = floor + rest / k_f if k_f > 1e-9 else limit
    elif rest < 0.0:
        a_e = floor - rest / k_e if k_e > 1e-9 else limit
    return min(max(a_f, 0.0), limit), min(max(a_e, 0.0), limit)


@_jit
def needed_activation(p, point, floor: float, limit: float, out) -> None:
    """Steps 1-3 at one reference point.

    point: (hip angle, knee angle, hip velocity, knee velocity, hip acceleration, knee
    acceleration), rad, rad/s, rad/s^2. Writes out[0:4] = A (MUSCLES order), out[4:6] = (T_H,
    T_K), the active flexion torques needed, N m.
    """
    hip, knee, hip_v, knee_v = point[0], point[1], point[2], point[3]
    m_t, m_s = joint_torques(p, hip, knee, hip_v, knee_v, point[4], point[5])
    t_h = m_t + joint_passive_torque(p, 0, hip, hip_v)
    t_k = -m_s + joint_passive_torque(p, 1, knee, knee_v)
    out[0], out[1] = _split(t_h, _factor(p, 0, hip, hip_v), _factor(p, 1, hip, hip_v), floor, limit)
    out[2], out[3] = _split(t_k, _factor(p, 2, knee, knee_v), _factor(p, 3, knee, knee_v), floor, limit)
    out[4], out[5] = t_h, t_k


@_jit
def inverse_levels(p, points, group, floor: float, limit: float, step: float, invert: bool, work, out) -> bool:
    """Step 4: levels out[0:4] from reference points (3 per look-ahead group: tau - h, tau, tau + h).

    group[i]: muscle i's look-ahead group; work: (len(points), 6) scratch (A and T per point).
    Returns False when a level is not finite (absurd reference values).
    """
    finite = True
    for row in range(points.shape[0]):
        needed_activation(p, points[row], floor, limit, work[row])
    for i in range(N_MUSCLES):
        row = 3 * group[i]
        a = work[row + 1, i]
        if invert:
            w = muscle_natural_frequency(p, i)
            rate = (work[row + 2, i] - work[row, i]) / (2.0 * step)
            curvature = (work[row + 2, i] - 2.0 * a + work[row, i]) / (step * step)
            a = a + 2.0 * rate / w + curvature / (w * w)
        finite = finite and math.isfinite(a)
        out[i] = min(max(a, 0.0), limit)
    return finite


@_jit
def _binomial(k: int, j: int) -> float:
    """C(k, j) for 0 <= j <= k <= 3."""
    return 3.0 if k == 3 and 0 < j < 3 else (2.0 if k == 2 and j == 1 else 1.0)


@_jit
def _transient(state, order: int, w: float, tau: float, scratch, out) -> None:
    """The prefilter's transient delta = exp(-w tau) p(tau), deg p < order (the solution of
    (d/dt + w)^order delta = 0), `tau` s after `state` (delta and its derivatives 0 .. order-1):
    out[0:4] = delta and its first three derivatives at tau. scratch: (8,)."""
    for j in range(4):                                    # p^(j)(0), p = exp(w tau) delta
        acc = 0.0
        if j < order:
            for i in range(j + 1):
                acc += _binomial(j, i) * w ** (j - i) * state[i]
        scratch[j] = acc
    for j in range(4):                                    # p^(j)(tau)
        acc, power, factorial = 0.0, 1.0, 1.0
        for m in range(j, order):
            acc += scratch[m] * power / factorial
            power *= tau
            factorial *= m - j + 1
        scratch[4 + j] = acc
    decay = math.exp(-w * tau)
    for k in range(4):                                    # Leibniz: delta^(k) = sum C(k,j) (-w)^(k-j) p^(j)
        acc = 0.0
        for j in range(k + 1):
            acc += _binomial(k, j) * (-w) ** (k - j) * scratch[4 + j]
        out[k] = decay * acc


@_jit
def _defect(state, order: int, w: float, tau: float, before, after, joint: int, scratch, out) -> None:
    """delta at `after` (a raw reference row, tau s after the node `before` whose transient is
    `state`): the node's transient carried over tau, minus the part of the raw reference's change
    that its own velocity and acceleration do not explain (a jump of angle or velocity; zero to
    O(tau^3) on a smooth reference: corrected trapezoidal rule), so that y = r + delta stays
    continuous with a continuous velocity across any jump of r. out[0:4] as `_transient`."""
    _transient(state, order, w, tau, scratch, out)
    a0, a1, a2 = before[joint], before[2 + joint], before[4 + joint]
    b0, b1, b2 = after[joint], after[2 + joint], after[4 + joint]
    out[0] -= b0 - a0 - 0.5 * tau * (a1 + b1) + tau * tau / 12.0 * (b2 - a2)
    if order > 1:
        out[1] -= b1 - a1 - 0.5 * tau * (a2 + b2)


@_jit
def prefilter_advance(node_raw, node_state, first: int, last: int, step: float, order: int, w: float,
                      scratch) -> None:
    """Carry the prefilter's nodes first .. last (ring buffers node_raw (cap, 6) raw reference
    rows, node_state (cap, 2, 4) transient per joint; node k at k % cap, `step` s apart): each
    node's transient from the one before it. node_raw of the new nodes must be filled in."""
    cap = node_raw.shape[0]
    for k in range(first, last + 1):
        before, now = (k - 1) % cap, k % cap
        for joint in range(2):
            _defect(node_state[before, joint], order, w, step, node_raw[before], node_raw[now], joint, scratch,
                    scratch[8:12])
            for i in range(4):
                node_state[now, joint, i] = scratch[8 + i] if i < order else 0.0


@_jit
def prefilter_shape(points, times, node_raw, node_state, origin: float, step: float, newest: int, order: int,
                    w: float, scratch) -> bool:
    """Turn raw reference rows points[r] (sampled at times[r]) into the feasible trajectory's
    (angle, velocity, acceleration of both joints): y = r + delta, delta from the last node at or
    before times[r] (node k at origin + k step; nodes newest - cap + 1 .. newest held). False if
    a time is outside the nodes held."""
    cap = node_raw.shape[0]
    for r in range(points.shape[0]):
        k = int(math.floor((times[r] - origin) / step + 1e-9))
        k = min(k, newest)
        if k < max(newest - cap + 1, 0):
            return False
        tau = times[r] - (origin + k * step)
        for joint in range(2):
            _defect(node_state[k % cap, joint], order, w, tau, node_raw[k % cap], points[r], joint, scratch,
                    scratch[8:12])
            points[r, joint] += scratch[8]
            points[r, 2 + joint] += scratch[9]
            points[r, 4 + joint] += scratch[10]
    return True


def finite_inputs(t, state, reference) -> bool:
    """`is_finite_sample` of both samples and t, in a few us (it runs every tick)."""
    try:
        return (math.isfinite(t) and math.isfinite(state.hip_angle) and math.isfinite(state.knee_angle)
                and math.isfinite(state.hip_velocity) and math.isfinite(state.knee_velocity)
                and math.isfinite(reference.hip_angle) and math.isfinite(reference.knee_angle)
                and math.isfinite(reference.hip_velocity) and math.isfinite(reference.knee_velocity)
                and math.isfinite(reference.hip_acceleration) and math.isfinite(reference.knee_acceleration))
    except (TypeError, AttributeError):
        return False


class FeedforwardController:
    """Model-based feedforward (module docstring); `subject` is the controller's model of the leg.

    >>> ff = FeedforwardController(subject, co_contraction=0.05)
    >>> ff.set_trajectory(reference)           # the session's Reference (look-ahead)
    >>> levels = ff.update(t, state, reference.sample(t), dt=0.01)
    >>> ff.feasible()                          # (hip, knee) rad: the feasible reference at t
    """

    def __init__(self, subject: Subject, *, co_contraction: float = 0.0, output_limit: float = 1.0,
                 compensate_delay: bool = True, invert_activation: bool = True, derivative_step_s: float = 0.05,
                 prefilter_hz: float = DEFAULT_PREFILTER_HZ, prefilter_order: int = DEFAULT_PREFILTER_ORDER,
                 name: str = "feedforward", source: str = "<config>", table: str = "controller"):
        if not isinstance(subject, Subject):
            raise TypeError(f"{source}: the feedforward controller needs the subject model, got {subject!r}")
        c = parse(FeedforwardConfig, dict(co_contraction=co_contraction, output_limit=output_limit,
                                          compensate_delay=compensate_delay, invert_activation=invert_activation,
                                          derivative_step_s=derivative_step_s, prefilter_hz=prefilter_hz,
                                          prefilter_order=prefilter_order), source=source, table=table)
        self.output_limit, self.co_contraction = c.output_limit, c.co_contraction
        self.compensate_delay, self.invert_activation = c.compensate_delay, c.invert_activation
        self.derivative_step_s, self.prefilter_hz, self.prefilter_order = (c.derivative_step_s, c.prefilter_hz,
                                                                           c.prefilter_order)
        self.name, self.subject = name, subject
        self._p = parameter_vector(subject)
        delays = [m.delay for m in subject.muscles]
        self._delays = tuple(sorted(set(delays)))                      # one look-ahead group per delay
        self._group = np.array([self._delays.index(d) for d in delays], dtype=np.int64)
        rows = 3 * len(self._delays)
        self._rows = np.zeros((rows + 1, 6))                           # the look-ahead points, then t
        self._times = np.zeros(rows + 1)
        self._points, self._now = self._rows[:rows], self._rows[rows]
        self._work = np.zeros((rows, 6))
        self._out = np.zeros(N_MUSCLES)
        self._w = 2.0 * math.pi * self.prefilter_hz                    # rad/s; 0: no prefilter
        self._scratch = np.zeros(12)
        self._node_raw = np.zeros((0, 6))                              # the prefilter's nodes (ring buffers)
        self._node_state = np.zeros((0, 2, 4))
        self._newest, self._origin, self._node_step = -1, 0.0, 0.0
        self._feasible = None
        self._trajectory = None
        self._terms = self._collect(active=False)

    Config = FeedforwardConfig

    @classmethod
    def from_config(cls, config: FeedforwardConfig | dict, *, subject=None,
                    source: str = "<config>") -> "FeedforwardController":
        """Build from a parsed `FeedforwardConfig` or a [controller] table (without its ``type``);
        `subject` is required."""
        if not isinstance(config, FeedforwardConfig):
            config = parse(FeedforwardConfig, config, source=source, table="controller")
        if subject is None:
            raise ValueError(f"{source}: the feedforward controller needs the subject model (subject=...)")
        return cls(subject, **msgspec.structs.asdict(config), source=source)

    def set_trajectory(self, reference) -> None:
        """The whole reference: an object with ``sample(t) -> ReferenceSample`` (None: forget it)."""
        self._trajectory = reference
        self._newest = -1                                              # the prefilter restarts

    def reset(self) -> None:
        self._newest, self._feasible = -1, None
        self._terms = self._collect(active=False)

    def seed_from(self, levels: np.ndarray) -> None:
        """Open loop: nothing to seed (the output depends on the reference only)."""

    def feasible(self) -> tuple[float, float] | None:
        """(hip, knee) angle (rad) of the feasible reference at the last update's t: the prefiltered
        trajectory the feedforward inverted (the reference itself without a prefilter or without a
        trajectory); None before a valid update."""
        return self._feasible

    def update(self, t: float, state: JointSample, reference: ReferenceSample, dt: float) -> np.ndarray:
        """Levels (4,) in [0, output_limit]; zeros unless state, reference, t and dt are finite."""
        self._feasible = None
        if not (finite_inputs(t, state, reference) and is_valid_period(dt)):
            self._terms = self._collect(active=False)
            return np.zeros(N_MUSCLES)
        dt = float(dt)
        trajectory, points, times = self._trajectory, self._rows, self._times
        if trajectory is None:                                           # static inverse at t
            row = (reference.hip_angle, reference.knee_angle, reference.hip_velocity, reference.knee_velocity,
                   reference.hip_acceleration, reference.knee_acceleration)
            for r in range(points.shape[0]):
                points[r] = row
            invert, step, look_ahead = False, 1.0, 0.0
            feasible = (float(reference.hip_angle), float(reference.knee_angle))
        else:
            step = self.derivative_step_s or dt
            invert = self.invert_activation
            r = 0
            for delay in self._delays:
                centre = t + (delay + 0.5 * dt if self.compensate_delay else 0.0)
                for offset in (-step, 0.0, step):
                    times[r] = centre + offset
                    r += 1
            times[r] = t
            for r in range(points.shape[0]):
                s = trajectory.sample(times[r])
                points[r] = (s.hip_angle, s.knee_angle, s.hip_velocity, s.knee_velocity, s.hip_acceleration,
                             s.knee_acceleration)
            if self._w > 0.0 and not self._shape(trajectory, min(t, times[0]), times[-2], dt):
                self._terms = self._collect(active=False)
                return np.zeros(N_MUSCLES)
            look_ahead = self._delays[0] + 0.5 * dt if self.compensate_delay else 0.0
            feasible = (float(self._now[0]), float(self._now[1]))
        if not inverse_levels(self._p, self._points, self._group, self.co_contraction, self.output_limit, step,
                              invert, self._work, self._out):
            self._terms = self._collect(active=False)
            return np.zeros(N_MUSCLES)
        out = self._out.copy()
        self._feasible = feasible
        self._terms = self._collect(active=True, look_ahead=look_ahead)
        return out

    def _shape(self, trajectory, low: float, high: float, dt: float) -> bool:
        """Replace the raw reference rows by the prefiltered (feasible) trajectory (module docstring).

        The prefilter's nodes are the raw reference sampled every dt from just before the earliest
        point needed to just after the latest; each tick adds the node(s) the look-ahead moved into
        (one, in steady state: one extra reference sample). A first call, a jump of t backwards or
        forward by more than the nodes held, or a new dt restarts the prefilter at rest (delta = 0:
        the feasible trajectory starts on the reference)."""
        times = self._times                                              # within [low, high] (s)
        cap = self._node_raw.shape[0]
        need_first = math.floor((low - self._origin) / dt + 1e-9) if self._node_step == dt else 0
        need_last = math.ceil((high - self._origin) / dt - 1e-9) if self._node_step == dt else 0
        if (self._newest < 0 or self._node_step != dt or need_first < max(self._newest - cap + 1, 0)
                or need_last - need_first + 1 > cap or need_last - self._newest > cap):
            cap = math.ceil((high - low) / dt) + 4
            if self._node_raw.shape[0] < cap:                            # allocation on a restart only
                self._node_raw, self._node_state = np.zeros((cap, 6)), np.zeros((cap, 2, 4))
            cap = self._node_raw.shape[0]
            self._origin, self._node_step, self._newest = low, dt, 0
            s = trajectory.sample(low)
            self._node_raw[0] = (s.hip_angle, s.knee_angle, s.hip_velocity, s.knee_velocity, s.hip_acceleration,
                                 s.knee_acceleration)
            self._node_state[0] = 0.0
            need_last = math.ceil((high - low) / dt - 1e-9)
        first = self._newest + 1
        for k in range(first, need_last + 1):
            s = trajectory.sample(self._origin + k * dt)
            self._node_raw[k % cap] = (s.hip_angle, s.knee_angle, s.hip_velocity, s.knee_velocity,
                                       s.hip_acceleration, s.knee_acceleration)
        if need_last >= first:
            prefilter_advance(self._node_raw, self._node_state, first, need_last, dt, self.prefilter_order, self._w,
                              self._scratch)
            self._newest = need_last
        return prefilter_shape(self._rows, times, self._node_raw, self._node_state, self._origin, dt, self._newest,
                               self.prefilter_order, self._w, self._scratch)

    def terms(self) -> dict[str, float]:
        """hip_/knee_ torque (active flexion torque needed, N m) and ff (net level flexor -
        extensor); look_ahead_s (s); trajectory 1.0 when looking ahead; active 1.0 when computed."""
        return dict(self._terms)

    def _collect(self, active: bool, look_ahead: float = 0.0) -> dict[str, float]:
        if not active:
            return {"active": 0.0, "trajectory": 0.0, "look_ahead_s": 0.0, "hip_torque": 0.0, "knee_torque": 0.0,
                    "hip_ff": 0.0, "knee_ff": 0.0}
        centre, out = self._work[1], self._out
        return {"active": 1.0, "trajectory": 0.0 if self._trajectory is None else 1.0, "look_ahead_s": look_ahead,
                "hip_torque": float(centre[4]), "knee_torque": float(centre[5]),
                "hip_ff": float(out[0] - out[1]), "knee_ff": float(out[2] - out[3])}

    def __repr__(self) -> str:
        return (f"FeedforwardController(subject={self.subject.name!r}, co_contraction={self.co_contraction}, "
                f"output_limit={self.output_limit}, compensate_delay={self.compensate_delay}, "
                f"invert_activation={self.invert_activation}, derivative_step_s={self.derivative_step_s}, "
                f"prefilter_hz={self.prefilter_hz}, prefilter_order={self.prefilter_order}, name={self.name!r})")
