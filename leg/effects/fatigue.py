"""Muscle fatigue: a fitness state per muscle that declines under activation and recovers at
rest (after Riener, Quintern and Schmidt 1996).

dp/dt = (p_min - p) A fatigue_rate + (1 - p)(1 - A) / recovery_time, active torque x p.
fatigue_rate in 1/s, recovery_time in s, p_min (floor) dimensionless. Null: fatigue_rate = 0,
so p stays at its rested value 1.
"""

import numba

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
    for m in range(N_MUSCLES):
        p = x[so + m]
        a = min(max(activation[m], 0.0), 1.0)
        dx[so + m] = (floor - p) * a * fatigue_rate + (1.0 - p) * (1.0 - a) / recovery_time
