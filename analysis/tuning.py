"""Linearise the leg at a session's operating point and propose PID gains (python-control).

Conventions: ``docs/MODEL.md`` (rad, rad/s, N m, s; flexion positive). Every transfer function here
has the joint's net activation u in (positive = flexor, as `fesloop.controllers.pid`) and
the joint's flexion angle in rad out.

The linear model (`linearise`, `joint_plant`)
---------------------------------------------
At the operating point -- the mean of each joint's reference angle over the session, at rest --
the two joints' mechanics are linearised in flexion coordinates q = (theta_H, theta_K)::

    Mq q'' + B q' + K q = G u_net

- Mq = [[M11, -M12], [-M12, M22]] (Eq. 5's mass matrix at the operating knee angle; the sign
  of M12 because Eq. 5's knee row is in the extension direction). The joint's own inertia is
  Mq[j, j].
- K = gravity (d/dq of Eq. 5's g1, g2) + passive elastic slope (d/dtheta of Eq. 7) + active
  torque-angle slope (A f'(theta) of Eq. 1/3 at the operating activations; reported apart, about
  -14 % of the knee's stiffness on the default subject). The gravity part couples the joints
  (K_HK = K_KH = -m_S g d_S cos(theta_H - theta_K)).
- B = passive viscosity K_i (Eq. 7) + the torque-velocity slope of the active muscles at the
  operating activations, A f(theta) |b1| per muscle (Eq. 4 at omega = 0), diagonal.
- The operating activations: each muscle's co-contraction floor, plus the net activation that
  holds the operating point statically, on the flexor if that net is > 0, else on the extensor.
- G: the muscle gain, N m per unit net activation: f(theta_op) g(0) of the muscle the
  reference mostly needs -- the one that holds the joint (static net of the right sign) at most
  of the reference's samples; at a tie, the mean of flexor and extensor. (Default subject,
  knee sine: the knee flexor holds the shank against gravity at every sample; the hip at 0 is
  held by its extensor.)

Each joint's activation dynamics (Eq. 2: w^2 / (s^2 + 2 w s + w^2), w and d of that muscle)
and a Pade approximation (`control.pade`, order 3) of its delay d plus half a control period
(the zero-order hold of the sampled command) sit in front of G.

`joint_plant` returns the SISO plant u_J -> theta_J with the OTHER joint regulated at its
reference by its PID (the session's configured gains): this is the loop that the nonlinear
session actually closes, and the other joint's integral action holds it at its reference in
the steady state (the DC gain equals the "other joint held" gain). With ``other_gains=None``
the other joint is locked (Mq[j, j], K[j, j], B[j, j] alone). The locked model misses the
thigh's recoil and is too pessimistic about the phase near the crossover (about 30 deg at
8 rad/s on the default subject): for the knee's co-contraction gains 1.5/2.0/0.3 it gives a
phase margin of 8 deg and 32 % overshoot, the coupled one 45 deg and 13 %, and the nonlinear leg
overshoots a 3 deg step by 13-16 %. The tuning uses the coupled model.

The PID (`pid_controller`) is the structure of `fesloop.controllers.pid.JointPID`:
u = kp e + ki/s e - kd s/(tau s + 1) y (derivative on measurement; ``derivative_on = "error"``
differentiates e), with tau = derivative_filter_s + T/2 -- the first-order equivalent of the
backward-Euler filter at control period T. Loop L = C(s) P(s) with C = kp + ki/s +
kd s/(tau s + 1); closed loop r -> theta: T = P (kp + ki/s) / (1 + P C) for derivative on
measurement. The linear model knows neither the output limit, nor the stimulator's rise limit,
nor the change of muscle gain and damping along the range.

The proposal (`propose_gains`)
------------------------------
(kp, ki, kd) minimising the ITAE (integral of t |1 - theta(t)| over `ITAE_HORIZON_S`) of the
linear closed loop's unit reference step, subject to a closed loop that is stable with a
phase margin >= `MIN_PHASE_MARGIN_DEG` and a gain margin >= `MIN_GAIN_MARGIN_DB` (penalties),
gains within `GAIN_BOUNDS`. Nelder-Mead on log-gains from the configured gains and from a
loop-shaping start (crossover at a third of the activation pole's frequency); deterministic.
The optimiser's margins come from a dense frequency response; the result, rounded to three
figures, is then checked with `control.stability_margins` and scaled down in 2 % steps until
both bounds hold.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = [
    "JOINTS",
    "PADE_ORDER",
    "MIN_PHASE_MARGIN_DEG",
    "MIN_GAIN_MARGIN_DB",
    "ITAE_HORIZON_S",
    "GAIN_BOUNDS",
    "METHOD",
    "PIDSettings",
    "LinearLeg",
    "JointMechanics",
    "LoopMetrics",
    "JointTuning",
    "TuneResult",
    "operating_point",
    "linearise",
    "joint_plant",
    "filter_time",
    "pid_controller",
    "loop_transfer",
    "closed_loop",
    "loop_metrics",
    "propose_gains",
    "tune_session",
    "pid_settings",
]

JOINTS = ("hip", "knee")
PADE_ORDER = 3
MIN_PHASE_MARGIN_DEG = 45.0
MIN_GAIN_MARGIN_DB = 6.0
ITAE_HORIZON_S = 5.0
GAIN_BOUNDS = {"kp": (1e-3, 10.0), "ki": (1e-3, 20.0), "kd": (1e-4, 1.0)}
METHOD = (f"ITAE of the linear closed loop's unit step over {ITAE_HORIZON_S:g} s, minimised over (kp, ki, kd) "
          f"(Nelder-Mead on log-gains) subject to stability, phase margin >= {MIN_PHASE_MARGIN_DEG:g} deg and "
          f"gain margin >= {MIN_GAIN_MARGIN_DB:g} dB; plant linearised at the reference's mean with the other "
          f"joint under its configured PID; activation (Eq. 2), delay + T/2 as a Pade({PADE_ORDER}) approximation")

_OTHER = {"hip": "knee", "knee": "hip"}
_INDEX = {"hip": 0, "knee": 1}


@dataclass(frozen=True)
class PIDSettings:
    """The parts of a PID config the loop depends on: gains per joint (`JointGains`),
    derivative_filter_s (s), co_contraction (level), output_limit (level), derivative_on."""

    hip: object
    knee: object
    derivative_filter_s: float = 0.02
    co_contraction: float = 0.0
    output_limit: float = 1.0
    derivative_on: str = "measurement"

    def gains(self, joint: str):
        return getattr(self, joint)


@dataclass(frozen=True)
class JointMechanics:
    """One joint's part of the linear model (other joint locked): SI units.

    inertia kg m^2 (Mq[j, j]); stiffness N m/rad (= gravity + passive + active); damping
    N m s/rad (= passive + active); gain N m per unit net activation of `muscle`;
    hold_net: the net activation that holds the operating point; natural_frequency rad/s and
    damping_ratio of the locked joint; activation_frequency rad/s (Eq. 2's w); delay s (the
    muscle's d) and the delay modelled (d + T/2).
    """

    joint: str
    angle: float
    inertia: float
    stiffness: float
    stiffness_gravity: float
    stiffness_passive: float
    stiffness_active: float
    damping: float
    damping_passive: float
    damping_active: float
    muscle: str
    gain: float
    hold_net: float
    activation_frequency: float
    delay: float
    modelled_delay: float

    @property
    def natural_frequency(self) -> float:
        return math.sqrt(self.stiffness / self.inertia) if self.stiffness > 0 else math.nan

    @property
    def damping_ratio(self) -> float:
        return self.damping / (2.0 * math.sqrt(self.stiffness * self.inertia)) if self.stiffness > 0 else math.nan

    def as_dict(self) -> dict:
        out = asdict(self)
        out["natural_frequency"] = self.natural_frequency
        out["damping_ratio"] = self.damping_ratio
        return out


@dataclass(frozen=True)
class LinearLeg:
    """The linearised two-joint leg (module docstring): mass, stiffness (2, 2), damping (2,),
    gain (2,) N m per unit net activation, in (hip, knee) order; `joints` the per-joint view;
    sample_period_s the control period T; pade_order of the delay's approximation."""

    hip_angle: float
    knee_angle: float
    co_contraction: float
    mass: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    gain: np.ndarray
    joints: dict
    sample_period_s: float
    pade_order: int = PADE_ORDER

    def joint(self, name: str) -> JointMechanics:
        return self.joints[name]


@dataclass(frozen=True)
class LoopMetrics:
    """Margins and step response of one loop. gain_margin_db inf when the phase never
    crosses -180 deg; crossover (gain crossover) and bandwidth (closed loop -3 dB) in rad/s,
    *_hz in Hz; rise_time_s (10-90 %), settling_time_s (2 %), overshoot_pct (%) from
    `control.step_info`, NaN when the closed loop is unstable."""

    stable: bool
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    phase_crossover_rad_s: float
    bandwidth_rad_s: float
    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    itae: float

    @property
    def crossover_hz(self) -> float:
        return self.crossover_rad_s / (2.0 * math.pi)

    @property
    def bandwidth_hz(self) -> float:
        return self.bandwidth_rad_s / (2.0 * math.pi)

    def as_dict(self) -> dict:
        out = asdict(self)
        out["crossover_hz"] = self.crossover_hz
        out["bandwidth_hz"] = self.bandwidth_hz
        return {k: _json_number(v) for k, v in out.items()}


@dataclass(frozen=True)
class JointTuning:
    """One joint's result: its mechanics; the plants (u -> rad, `control.StateSpace`) with the
    other joint under its configured gains (`plant`) and under its proposed ones
    (`proposed_plant`, the same unless both joints were tuned); proposed and configured gains
    (`JointGains`) and their `LoopMetrics` (each on its plant); tau the filter time (s)."""

    joint: str
    mechanics: JointMechanics
    plant: object
    proposed_plant: object
    proposed: object
    configured: object
    proposed_metrics: LoopMetrics
    configured_metrics: LoopMetrics
    tau: float
    derivative_on: str

    def as_dict(self) -> dict:
        gains = lambda g: {"kp": g.kp, "ki": g.ki, "kd": g.kd}  # noqa: E731
        return {"plant": {k: _json_number(v) for k, v in self.mechanics.as_dict().items()},
                "proposed": {"gains": gains(self.proposed), "metrics": self.proposed_metrics.as_dict()},
                "configured": {"gains": gains(self.configured), "metrics": self.configured_metrics.as_dict()}}


@dataclass(frozen=True)
class TuneResult:
    config: str
    subject: str
    rate_hz: float
    settings: PIDSettings
    leg: LinearLeg
    joints: dict = field(default_factory=dict)
    method: str = METHOD

    def as_dict(self) -> dict:
        return {"config": self.config, "subject": self.subject, "rate_hz": self.rate_hz, "method": self.method,
                "co_contraction": self.settings.co_contraction,
                "derivative_filter_s": self.settings.derivative_filter_s,
                "operating_point_deg": {"hip": math.degrees(self.leg.hip_angle),
                                        "knee": math.degrees(self.leg.knee_angle)},
                "joints": {name: tuning.as_dict() for name, tuning in self.joints.items()}}


def _json_number(value):
    if isinstance(value, (bool, str)) or value is None:
        return value
    value = float(value)
    return value if math.isfinite(value) else None


# --- the linear model ---------------------------------------------------------------------------

def operating_point(reference, duration_s: float, rate_hz: float) -> tuple[float, float, np.ndarray]:
    """(hip, knee) mean reference angles (rad) over [0, duration_s) sampled at rate_hz (the
    time average: whole periods of a sine give its mid-point), and the (n, 2) samples."""
    n = max(int(round(duration_s * rate_hz)), 1)
    samples = np.array([(s.hip_angle, s.knee_angle) for s in (reference.sample(k / rate_hz) for k in range(n))])
    return float(samples[:, 0].mean()), float(samples[:, 1].mean()), samples


def _torque_angle_slope(a, angle: float) -> float:
    a0, a1, a2 = a
    return (a1 + 2.0 * a2 * angle) if a0 + angle * (a1 + a2 * angle) > 0.0 else 0.0


def _velocity_slope(b) -> float:
    """dg/domega at omega = 0 (Eq. 4): b1 when g(0) = 1 lies strictly inside (0, b2), else 0."""
    b1, b2 = b
    return b1 if b2 > 1.0 else 0.0


def _g0(b) -> float:
    return min(1.0, b[1])


def _static_needs(subject, p, hip: float, knee: float) -> tuple[float, float]:
    """The active flexion torque (N m) that holds each joint at rest at (hip, knee) rad.

    At rest Eq. 5 leaves the gravity terms: M_T = g1 and M_S = g2 (`bias_terms`); Eq. 6 then
    needs tau_H,net = g1 + tau_H,p at the hip and tau_K,net = tau_K,p - g2 at the knee.
    """
    from fesloop.leg import equations as eq

    g1, g2 = eq.bias_terms(p, hip, knee, 0.0, 0.0)
    ph, pk = subject.passive.hip, subject.passive.knee
    tau_h = eq.passive_torque(*ph.stiffness, ph.viscosity, hip, 0.0)
    tau_k = eq.passive_torque(*pk.stiffness, pk.viscosity, knee, 0.0)
    return g1 + tau_h, tau_k - g2


def _hold(subject, joint: str, need: float, angle: float, floor: float) -> float:
    """Net activation u whose allocation (flexor u+ + floor, extensor u- + floor) gives `need` N m."""
    from fesloop.leg import equations as eq

    flexor, extensor = subject.muscles.muscle(f"{joint}_flexor"), subject.muscles.muscle(f"{joint}_extensor")
    f_f = eq.torque_angle(*flexor.torque_angle, angle) * _g0(flexor.torque_velocity)
    f_e = eq.torque_angle(*extensor.torque_angle, angle) * _g0(extensor.torque_velocity)
    rest = need - floor * (f_f - f_e)
    if rest >= 0.0:
        return rest / f_f if f_f > 0 else math.inf
    return rest / f_e if f_e > 0 else -math.inf


def linearise(subject, hip_angle: float, knee_angle: float, *, co_contraction: float = 0.0,
              sample_period_s: float = 0.01, reference_samples: np.ndarray | None = None,
              pade_order: int = PADE_ORDER) -> LinearLeg:
    """The linear model at (hip_angle, knee_angle) rad, at rest (module docstring).

    reference_samples (n, 2) rad: the reference's (hip, knee) samples that choose each joint's
    muscle gain (the muscle that holds the joint at most samples); default: the operating point.
    """
    from fesloop.leg import equations as eq
    from fesloop.leg.parameters import parameter_vector

    p = parameter_vector(subject)
    m11, m12, m22, _ = eq.mass_matrix(p, knee_angle)
    mass = np.array([[m11, -m12], [-m12, m22]])
    g, ms, ds = subject.gravity, subject.shank.mass, subject.shank.com
    mt, lt, dt = subject.thigh.mass, subject.thigh.length, subject.thigh.com
    shank_cos = math.cos(hip_angle - knee_angle)
    gravity = np.array([[mt * g * dt * math.cos(hip_angle) + ms * g * (lt * math.cos(hip_angle) + ds * shank_cos),
                         -ms * g * ds * shank_cos],
                        [-ms * g * ds * shank_cos, ms * g * ds * shank_cos]])
    samples = np.array([[hip_angle, knee_angle]]) if reference_samples is None else np.asarray(reference_samples)
    needs = _static_needs(subject, p, hip_angle, knee_angle)
    angles = (hip_angle, knee_angle)
    stiffness = gravity.copy()
    damping, gain = np.zeros(2), np.zeros(2)
    joints = {}
    for j, joint in enumerate(JOINTS):
        angle = angles[j]
        passive = subject.passive.joint(joint)
        c1, c2, c3, c4, _c5, c6 = passive.stiffness
        k_passive = c1 * c2 * math.exp(c2 * angle) - c3 * c4 * math.exp(c4 * angle) + c6
        hold = _hold(subject, joint, needs[j], angle, co_contraction)
        flexor, extensor = subject.muscles.muscle(f"{joint}_flexor"), subject.muscles.muscle(f"{joint}_extensor")
        a_f = co_contraction + max(hold, 0.0)
        a_e = co_contraction + max(-hold, 0.0)
        f_f = eq.torque_angle(*flexor.torque_angle, angle)
        f_e = eq.torque_angle(*extensor.torque_angle, angle)
        # active flexion torque a_f f_f g_f - a_e f_e g_e: its slopes give -K and -B
        k_active = -(a_f * _torque_angle_slope(flexor.torque_angle, angle) * _g0(flexor.torque_velocity)
                     - a_e * _torque_angle_slope(extensor.torque_angle, angle) * _g0(extensor.torque_velocity))
        b_active = -(a_f * f_f * _velocity_slope(flexor.torque_velocity)
                     - a_e * f_e * _velocity_slope(extensor.torque_velocity))
        stiffness[j, j] += k_passive + k_active
        damping[j] = passive.viscosity + b_active
        # the muscle the reference mostly needs
        holds = [_hold(subject, joint, _static_needs(subject, p, h, k)[j], (h, k)[j], co_contraction)
                 for h, k in samples]
        flexing = sum(1 for u in holds if u > 0.0)
        extending = sum(1 for u in holds if u < 0.0)
        gain_f = f_f * _g0(flexor.torque_velocity)
        gain_e = f_e * _g0(extensor.torque_velocity)
        if flexing > extending:
            muscle, gain[j], used = f"{joint}_flexor", gain_f, flexor
        elif extending > flexing:
            muscle, gain[j], used = f"{joint}_extensor", gain_e, extensor
        else:
            muscle, gain[j], used = f"{joint}_flexor+extensor (mean)", 0.5 * (gain_f + gain_e), flexor
        joints[joint] = JointMechanics(
            joint=joint, angle=angle, inertia=float(mass[j, j]), stiffness=float(stiffness[j, j]),
            stiffness_gravity=float(gravity[j, j]), stiffness_passive=k_passive, stiffness_active=k_active,
            damping=float(damping[j]), damping_passive=passive.viscosity, damping_active=b_active, muscle=muscle,
            gain=float(gain[j]), hold_net=hold, activation_frequency=used.natural_frequency, delay=used.delay,
            modelled_delay=used.delay + 0.5 * sample_period_s)
    return LinearLeg(hip_angle=hip_angle, knee_angle=knee_angle, co_contraction=co_contraction, mass=mass,
                     stiffness=stiffness, damping=damping, gain=gain, joints=joints,
                     sample_period_s=sample_period_s, pade_order=pade_order)


def _actuator(mech: JointMechanics, pade_order: int):
    """Eq. 2 and the Pade delay, net activation -> activation (state space)."""
    import control

    w = mech.activation_frequency
    num, den = control.pade(mech.modelled_delay, pade_order)
    return control.ss(control.tf([w * w], [1.0, 2.0 * w, w * w]) * control.tf(num, den))


def filter_time(derivative_filter_s: float, sample_period_s: float) -> float:
    """The continuous filter time (s) of `JointPID`'s backward-Euler derivative: tau + T/2."""
    return float(derivative_filter_s) + 0.5 * float(sample_period_s)


def _pid_matrices(gains, tau: float, derivative_on: str = "measurement"):
    """(A, B, C, D) of `pid_controller` as numpy arrays."""
    kp, ki, kd = gains.kp, gains.ki, gains.kd
    # the differentiated signal x = sx_r r + sx_y y: -y, or e = r - y
    sx_r, sx_y = (1.0, -1.0) if derivative_on == "error" else (0.0, -1.0)
    a = np.array([[0.0, 0.0], [0.0, -1.0 / tau]])
    b = np.array([[1.0, -1.0], [sx_r / tau, sx_y / tau]])
    c = np.array([[ki, -kd / tau]])
    d = np.array([[kp + kd * sx_r / tau, -kp + kd * sx_y / tau]])
    return a, b, c, d


def pid_controller(gains, tau: float, derivative_on: str = "measurement"):
    """The PID as a state space with inputs (r, y) rad and output u (net activation).

    States: z, the integral of e (rad s), and xf, the derivative filter's state (rad):
    u = kp e + ki z + kd (x - xf)/tau, xf' = (x - xf)/tau, x = -y (or e), tau in s.
    """
    import control

    return control.ss(*_pid_matrices(gains, tau, derivative_on))


def _feedback_gain(controller):
    """C(s) = -u/y at r = 0 (the loop's controller in negative-feedback convention)."""
    import control

    return control.ss(controller.A, controller.B[:, 1:2], -controller.C, -controller.D[:, 1:2])


def joint_plant(leg: LinearLeg, joint: str, *, other_gains=None, tau: float = 0.025,
                derivative_on: str = "measurement"):
    """SISO plant u_joint -> theta_joint (rad per unit net activation), `control.StateSpace`.

    other_gains (`JointGains`): the other joint is regulated at its reference by this PID
    (filter time tau s); None locks the other joint.
    """
    import control

    j = _INDEX[joint]
    if other_gains is None:
        mech = leg.joint(joint)
        body = control.ss([[0.0, 1.0], [-mech.stiffness / mech.inertia, -mech.damping / mech.inertia]],
                          [[0.0], [mech.gain / mech.inertia]], [[1.0, 0.0]], [[0.0]])
        return control.ss(body * _actuator(mech, leg.pade_order))
    minv = np.linalg.inv(leg.mass)
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [-minv @ leg.stiffness, -minv @ np.diag(leg.damping)]])
    b = np.vstack([np.zeros((2, 2)), minv @ np.diag(leg.gain)])
    mechanics = control.ss(a, b, np.hstack([np.eye(2), np.zeros((2, 2))]), np.zeros((2, 2)))
    actuators = control.append(_actuator(leg.joint("hip"), leg.pade_order),
                               _actuator(leg.joint("knee"), leg.pade_order))
    plant = control.ss(mechanics * actuators)   # (2 in: u_H, u_K) -> (2 out: theta_H, theta_K)
    o = 1 - j
    other = _feedback_gain(pid_controller(other_gains, tau, derivative_on))
    # feedback path: y (2) -> u (2), only the other joint's entry
    select_in = np.zeros((1, 2))
    select_in[0, o] = 1.0
    select_out = np.zeros((2, 1))
    select_out[o, 0] = 1.0
    path = control.ss(other.A, other.B @ select_in, select_out @ other.C, select_out @ other.D @ select_in)
    closed = control.feedback(plant, path, sign=-1)
    return control.ss(closed.A, closed.B[:, j:j + 1], closed.C[j:j + 1, :], closed.D[j:j + 1, j:j + 1])


def loop_transfer(plant, gains, tau: float, derivative_on: str = "measurement"):
    """L(s) = C(s) P(s), the loop broken at the activation (state space)."""
    import control

    return control.ss(_feedback_gain(pid_controller(gains, tau, derivative_on)) * plant)


def _closed_matrices(plant_matrices, gains, tau: float, derivative_on: str = "measurement"):
    """(A, B, C) of `closed_loop` from the plant's (A, B, C) (strictly proper)."""
    pa, pb, pc = plant_matrices
    ca, cb, cc, cd = _pid_matrices(gains, tau, derivative_on)
    br, by, dr, dy = cb[:, 0:1], cb[:, 1:2], cd[0, 0], cd[0, 1]
    a = np.block([[pa + dy * pb @ pc, pb @ cc], [by @ pc, ca]])
    b = np.vstack([pb * dr, br])
    c = np.hstack([pc, np.zeros((1, ca.shape[0]))])
    return a, b, c


def _matrices(plant):
    return np.asarray(plant.A), np.asarray(plant.B), np.asarray(plant.C)


def closed_loop(plant, gains, tau: float, derivative_on: str = "measurement"):
    """T(s): reference (rad) -> angle (rad) of the PID loop around `plant` (state space)."""
    import control

    a, b, c = _closed_matrices(_matrices(plant), gains, tau, derivative_on)
    return control.ss(a, b, c, np.zeros((1, 1)))


def _step(closed, horizon: float = ITAE_HORIZON_S, points: int = 501) -> tuple[np.ndarray, np.ndarray]:
    """Unit step response (t, y) of a strictly proper SISO system -- a state space or its
    (A, B, C) -- on a uniform grid: the exact discretisation (one matrix exponential), stepped."""
    from scipy.linalg import expm

    a, b, c = closed if isinstance(closed, tuple) else _matrices(closed)
    n = a.shape[0]
    t = np.linspace(0.0, horizon, points)
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n], augmented[:n, n:] = a, b
    phi = expm(augmented * (t[1] - t[0]))
    transition, forcing = phi[:n, :n], phi[:n, n]
    x = np.zeros(n)
    states = np.empty((points, n))
    for k in range(points):
        states[k] = x
        x = transition @ x + forcing
    return t, states @ c[0]


def _itae(closed, horizon: float = ITAE_HORIZON_S, points: int = 501) -> float:
    t, y = _step(closed, horizon, points)
    return float(np.trapezoid(t * np.abs(1.0 - y), t))


def loop_metrics(plant, gains, tau: float, derivative_on: str = "measurement") -> LoopMetrics:
    """Margins (`control.stability_margins` of L), bandwidth (`control.bandwidth` of T) and the
    step response (`control.step_info` of T) of the PID loop around `plant`."""
    import control

    loop = loop_transfer(plant, gains, tau, derivative_on)
    closed = closed_loop(plant, gains, tau, derivative_on)
    stable = bool(np.all(np.linalg.eigvals(closed.A).real < 0.0))
    with np.errstate(over="ignore", invalid="ignore"):   # the polynomial method's far high-frequency roots
        gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(loop)
    gm_db = 20.0 * math.log10(gm) if gm is not None and np.isfinite(gm) and gm > 0 else math.inf
    nan = math.nan
    rise = settle = overshoot = itae = bandwidth = nan
    if stable:
        info = control.step_info(closed)
        rise, settle, overshoot = info["RiseTime"], info["SettlingTime"], info["Overshoot"]
        bandwidth = float(control.bandwidth(closed))
        itae = _itae(closed)
    return LoopMetrics(stable=stable, gain_margin_db=float(gm_db), phase_margin_deg=float(pm),
                       crossover_rad_s=float(wgc), phase_crossover_rad_s=float(wpc),
                       bandwidth_rad_s=bandwidth, rise_time_s=float(rise), settling_time_s=float(settle),
                       overshoot_pct=float(overshoot), itae=float(itae))


def _margins_fast(loop_response: np.ndarray, omega: np.ndarray) -> tuple[float, float]:
    """(gain margin dB, phase margin deg) from a dense frequency response, the crossings
    interpolated linearly in log magnitude and unwrapped phase (the optimiser's margins)."""
    log_magnitude = np.log(np.abs(loop_response))
    phase = np.unwrap(np.angle(loop_response))
    pm = math.inf
    for k in np.nonzero(np.diff(np.sign(log_magnitude)))[0]:
        w = log_magnitude[k] / (log_magnitude[k] - log_magnitude[k + 1])
        margin = (math.degrees(phase[k] + w * (phase[k + 1] - phase[k])) + 180.0) % 360.0
        pm = min(pm, margin - 360.0 if margin > 180.0 else margin)
    gm = math.inf
    turns = (phase + math.pi) / (2.0 * math.pi)    # integer where the phase is -180 deg (mod 360)
    for k in np.nonzero(np.diff(np.floor(turns)))[0]:
        level = max(math.floor(turns[k]), math.floor(turns[k + 1]))
        w = (level - turns[k]) / (turns[k + 1] - turns[k])
        gm = min(gm, -20.0 / math.log(10.0) * (log_magnitude[k] + w * (log_magnitude[k + 1] - log_magnitude[k])))
    return gm, pm


def propose_gains(plant, start=(), *, tau: float = 0.025, derivative_on: str = "measurement",
                  activation_frequency: float = 9.4):
    """Gains minimising the ITAE of the step subject to the margins (module docstring).

    start: `JointGains` to start from (e.g. the configured ones), besides the loop-shaping start.
    Returns a `JointGains` (bias 0).
    """
    import control
    from scipy.optimize import minimize

    from fesloop.controllers.pid import JointGains

    matrices = _matrices(plant)
    omega = np.logspace(-2, 3, 1500)
    plant_response = np.squeeze(control.frequency_response(plant, omega).complex)
    s = 1j * omega
    low = np.log([GAIN_BOUNDS[k][0] for k in ("kp", "ki", "kd")])
    high = np.log([GAIN_BOUNDS[k][1] for k in ("kp", "ki", "kd")])

    def gains_of(z):
        kp, ki, kd = np.exp(np.clip(z, low, high))
        return JointGains(kp=float(kp), ki=float(ki), kd=float(kd))

    def cost(z):
        g = gains_of(z)
        penalty = 1e3 * float(np.sum(np.maximum(z - high, 0.0) ** 2 + np.maximum(low - z, 0.0) ** 2))
        closed = _closed_matrices(matrices, g, tau, derivative_on)
        if not np.all(np.linalg.eigvals(closed[0]).real < -1e-6):
            return 1e6 + penalty
        controller = g.kp + g.ki / s + g.kd * s / (tau * s + 1.0)
        gm, pm = _margins_fast(controller * plant_response, omega)
        penalty += 10.0 * max(MIN_PHASE_MARGIN_DEG - pm, 0.0) ** 2 + 10.0 * max(MIN_GAIN_MARGIN_DB - gm, 0.0) ** 2
        return _itae(closed) + penalty

    # loop-shaping start: crossover at a third of the activation pole, integral corner a decade below
    wc = activation_frequency / 3.0
    magnitude = abs(complex(np.squeeze(control.frequency_response(plant, [wc]).complex)))
    kp0 = 0.5 / magnitude
    starts = [JointGains(kp=kp0, ki=kp0 * wc / 10.0, kd=kp0 / (2.0 * wc))] + list(start)
    best = None
    for g in starts:
        z0 = np.log(np.clip([max(g.kp, 1e-3), max(g.ki, 1e-3), max(g.kd, 1e-4)],
                            np.exp(low), np.exp(high)))
        result = minimize(cost, z0, method="Nelder-Mead",
                          options={"xatol": 1e-3, "fatol": 1e-5, "maxiter": 600, "maxfev": 900})
        if best is None or result.fun < best.fun:
            best = result
    g = gains_of(best.x)
    # round to 3 figures; the fast margins are estimates, so check the exact ones
    # (`control.stability_margins`) and scale the gains down until both bounds hold
    for _ in range(40):
        g = JointGains(kp=float(f"{g.kp:.3g}"), ki=float(f"{g.ki:.3g}"), kd=float(f"{g.kd:.3g}"))
        if _meets_margins(plant, g, tau, derivative_on):
            break
        g = JointGains(kp=0.98 * g.kp, ki=0.98 * g.ki, kd=0.98 * g.kd)
    return g


def _meets_margins(plant, gains, tau: float, derivative_on: str) -> bool:
    import control

    closed = _closed_matrices(_matrices(plant), gains, tau, derivative_on)
    if not np.all(np.linalg.eigvals(closed[0]).real < 0.0):
        return False
    with np.errstate(over="ignore", invalid="ignore"):
        gm, pm, *_ = control.stability_margins(loop_transfer(plant, gains, tau, derivative_on))
    gm_db = 20.0 * math.log10(gm) if np.isfinite(gm) and gm > 0 else math.inf
    return gm_db >= MIN_GAIN_MARGIN_DB - 1e-9 and pm >= MIN_PHASE_MARGIN_DEG - 1e-9


# --- a session -------------------------------------------------------------------------------------

def pid_settings(config) -> PIDSettings:
    """The PID part of a session's [controller] table ("pid" or "pid+feedforward")."""
    from fesloop.controllers.pid import PIDController
    from fesloop.errors import UserError

    table = dict(config.controller)
    kind = table.pop("type", None)
    if kind not in ("pid", "pid+feedforward", "fesloop.controllers.pid:PIDController"):
        raise UserError(f"{config.path}: controller.type: expected a PID loop ('pid' or 'pid+feedforward') for "
                        f"tune, got {kind!r}")
    table.pop("feedforward", None)
    pid = PIDController.from_config(table, source=str(config.path))
    return PIDSettings(hip=pid.hip_gains, knee=pid.knee_gains, derivative_filter_s=pid.derivative_filter_s,
                       co_contraction=pid.co_contraction, output_limit=pid.output_limit,
                       derivative_on=pid.derivative_on)


def tune_session(config, joints=("knee",), *, pade_order: int = PADE_ORDER) -> TuneResult:
    """Linearise `config`'s controller subject at its reference's mean and propose gains.

    joints: those to tune, in order. Each joint's plant closes the other joint with its current
    gains: a later joint sees the earlier one's proposed gains, and an earlier one whose margins
    the later one's gains broke is tuned again (at most three passes). Proposed metrics are on
    the plant with the other joint at its proposed gains, configured ones at its configured.
    """
    from fesloop.controllers.pid import JointGains
    from fesloop.errors import UserError

    settings = pid_settings(config)
    subject = config.controller_subject()
    dt = config.period_s
    hip, knee, samples = operating_point(config.reference(), config.duration_s, config.rate_hz)
    leg = linearise(subject, hip, knee, co_contraction=settings.co_contraction, sample_period_s=dt,
                    reference_samples=samples, pade_order=pade_order)
    for name in joints:
        if not leg.joint(name).gain > 0.0:
            raise UserError(f"{config.path}: [reference.{name}]: the {leg.joint(name).muscle} has no torque at the "
                            f"operating point ({math.degrees(leg.joint(name).angle):.1f} deg, Eq. 3's f = 0): "
                            f"nothing to tune")
    tau = filter_time(settings.derivative_filter_s, dt)
    on = settings.derivative_on
    proposed = {name: settings.gains(name) for name in JOINTS}
    tuned = set()
    for _pass in range(3):   # a joint is tuned again when the other's new gains broke its margins
        for name in joints:
            plant = joint_plant(leg, name, other_gains=proposed[_OTHER[name]], tau=tau, derivative_on=on)
            if name in tuned and _meets_margins(plant, proposed[name], tau, on):
                continue
            starts = (proposed[name], settings.gains(name)) if name in tuned else (settings.gains(name),)
            proposed[name] = propose_gains(plant, starts, tau=tau, derivative_on=on,
                                           activation_frequency=leg.joint(name).activation_frequency)
            tuned.add(name)
    out = {}
    for name in joints:
        configured = settings.gains(name)
        configured_plant = joint_plant(leg, name, other_gains=settings.gains(_OTHER[name]), tau=tau, derivative_on=on)
        proposed_plant = joint_plant(leg, name, other_gains=proposed[_OTHER[name]], tau=tau, derivative_on=on)
        gains = JointGains(kp=proposed[name].kp, ki=proposed[name].ki, kd=proposed[name].kd, bias=configured.bias)
        out[name] = JointTuning(joint=name, mechanics=leg.joint(name), plant=configured_plant,
                                proposed_plant=proposed_plant, proposed=gains,
                                configured=configured,
                                proposed_metrics=loop_metrics(proposed_plant, gains, tau, on),
                                configured_metrics=loop_metrics(configured_plant, configured, tau, on),
                                tau=tau, derivative_on=on)
    return TuneResult(config=str(config.path), subject=subject.name, rate_hz=config.rate_hz, settings=settings,
                      leg=leg, joints=out)
