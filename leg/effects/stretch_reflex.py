"""Stretch reflex (spasticity): a delayed torque in a knee muscle stretched faster than a
threshold, or beyond a length, as in the pendulum tests of spastic legs.

The quadriceps (knee extensor) are stretched when the knee flexes, the hamstrings (knee flexor)
when it extends. Each muscle's reflex drive, N m, is
    extensor: k max(0, v - v_t) + k_l max(0, theta - theta_e)
    flexor:   k r_f max(0, -v - v_t) + k_l max(0, theta_f - theta)
(v, theta: knee flexion velocity and angle; a velocity threshold, a length threshold, and the
hamstrings' gain r_f times the quadriceps'), passed through a cascade of n equal first-order
lags of total time `delay` (n = 1: one lag, the loop's conduction and excitation-contraction
time as a smooth stand-in for a delay; n = 4: close to a pure delay of `delay`, spread by
delay / 2); the last stage's torque acts as that muscle's torque. threshold rad/s, gain
N m s/rad, delay s, length_gain N m/rad, the length thresholds rad (knee flexion), the ratio
and stages dimensionless. Null: gain = 0 with length_gain = 0 (its default).
"""

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.layout import X_KNEE_ANGLE, X_KNEE_VELOCITY

CODE = 3
MAX_STAGES = 4
# a stage's time constant is kept above the integrator's step (2.5 ms) times two, where RK4 is
# stable and accurate; only a many-stage cascade of a short delay reaches it
_MIN_STAGE_TIME = 0.005
SPEC = EffectSpec(
    name="stretch_reflex",
    code=CODE,
    doc="delayed reflex torque in a knee muscle stretched faster than a threshold or beyond a length",
    parameters=(
        EffectParameter("threshold", 0.5, 0.5, 0.0, 5.0, "rad/s", "stretch velocity at which the reflex starts"),
        EffectParameter("gain", 2.0, 0.0, 0.0, 20.0, "N m s/rad", "reflex torque per rad/s above the threshold"),
        EffectParameter("delay", 0.06, 0.06, 0.01, 0.3, "s", "total time constant of the reflex loop"),
        EffectParameter("flexor_gain_ratio", 1.0, 1.0, 0.0, 5.0, "-",
                        "the hamstrings' velocity gain over the quadriceps'"),
        EffectParameter("length_gain", 0.0, 0.0, 0.0, 50.0, "N m/rad",
                        "reflex torque per rad of stretch beyond the length threshold"),
        EffectParameter("extensor_length_threshold", 1.2, 1.2, 0.0, 2.5, "rad",
                        "knee flexion beyond which the quadriceps' length reflex starts"),
        EffectParameter("flexor_length_threshold", 0.2, 0.2, -0.3, 1.5, "rad",
                        "knee flexion below which the hamstrings' length reflex starts"),
        EffectParameter("stages", 1.0, 1.0, 0.5, float(MAX_STAGES), "-",
                        "number of equal lags the delay is split into (rounded, at least 1; 1: a lag, 4: near a pure delay)"),
    ),
    state_names=("reflex_knee_extensor", "reflex_knee_flexor")
    + tuple(f"reflex_{muscle}_stage_{k}" for muscle in ("knee_extensor", "knee_flexor") for k in range(1, MAX_STAGES)),
    rested_state=(0.0,) * (2 + 2 * (MAX_STAGES - 1)),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def torque(epar, po, x, so):
    # the extensor's reflex extends the knee (negative flexion torque), the flexor's flexes it
    return 0.0, x[so + 1] - x[so]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def rate(epar, po, x, so, activation, dx):
    threshold, gain, delay = epar[po], epar[po + 1], epar[po + 2]
    flexor_ratio, length_gain = epar[po + 3], epar[po + 4]
    extensor_length, flexor_length = epar[po + 5], epar[po + 6]
    stages = min(max(int(epar[po + 7] + 0.5), 1), MAX_STAGES)
    stage_time = delay / stages
    if stage_time < _MIN_STAGE_TIME:
        stage_time = _MIN_STAGE_TIME
    velocity, angle = x[X_KNEE_VELOCITY], x[X_KNEE_ANGLE]
    for j in range(2):  # 0: the extensor, stretched by flexing; 1: the flexor
        if j == 0:
            drive = gain * max(0.0, velocity - threshold)
            if length_gain != 0.0:
                drive += length_gain * max(0.0, angle - extensor_length)
        else:
            drive = gain * flexor_ratio * max(0.0, -velocity - threshold)
            if length_gain != 0.0:
                drive += length_gain * max(0.0, flexor_length - angle)
        for k in range(stages - 1):  # the inner stages, then the output state
            i = so + 2 + (MAX_STAGES - 1) * j + k
            dx[i] = (drive - x[i]) / stage_time
            drive = x[i]
        dx[so + j] = (drive - x[so + j]) / stage_time
