"""Muscle fatigue: a fitness state per muscle that declines under activation and recovers
(after Riener, Quintern and Schmidt 1996), with the two choices authors make differently: how
the decline grows with activation, and whether the muscle recovers while it works.

dp/dt = (p_min - p) A^n fatigue_rate + (1 - p)(1 - g A) / recovery_time, active torque x p.
fatigue_rate in 1/s, recovery_time in s, p_min (floor), n (activation_exponent) and g
(recovery_gate) dimensionless. n = g = 1 is Riener's form (recovery only at rest); g = 0
recovers all the time (as Ding's and most fitness models do). Null: fatigue_rate = 0, so p
stays at its rested value 1.
"""

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.layout import MUSCLES, N_MUSCLES

CODE = 2
SPEC = EffectSpec(
    name="fatigue",
    code=CODE,
    doc="muscle force declines under activation and recovers at rest",
    parameters=(
        EffectParameter("fatigue_rate", 0.02, 0.0, 0.0, 1.0, "1/s",
                        "rate of decline at full activation (1 / fatigue time constant)"),
        EffectParameter("recovery_time", 30.0, 30.0, 1.0, 600.0, "s", "recovery time constant at rest"),
        EffectParameter("floor", 0.3, 0.3, 0.0, 0.95, "-", "fitness reached after long stimulation"),
        EffectParameter("activation_exponent", 1.0, 1.0, 0.5, 3.0, "-",
                        "power of the activation that drives the decline (1: in proportion)"),
        EffectParameter("recovery_gate", 1.0, 1.0, 0.0, 1.0, "-",
                        "how much activation holds recovery back (1: recovery only at rest, 0: always)"),
    ),
    state_names=tuple(f"fitness_{name}" for name in MUSCLES),
    rested_state=(1.0, 1.0, 1.0, 1.0),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def gain(epar, po, x, so, m, a):
    return x[so + m]


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def rate(epar, po, x, so, activation, dx):
    fatigue_rate, recovery_time, floor = epar[po], epar[po + 1], epar[po + 2]
    exponent, gate = epar[po + 3], epar[po + 4]
    for m in range(N_MUSCLES):
        p = x[so + m]
        a = min(max(activation[m], 0.0), 1.0)
        drive = a if exponent == 1.0 else a ** exponent  # 1: Riener's form, bit for bit
        dx[so + m] = (floor - p) * drive * fatigue_rate + (1.0 - p) * (1.0 - gate * a) / recovery_time
