"""Muscle fatigue with a reserve: full force until the rested motor units run out, then the
force falls to what the reserve can still give (the fast-recruitment limit of the
three-compartment model of Xia and Frey Law 2008).

The reserve r is the fraction of motor units not fatigued. The muscle gives the force of
activation min(A, r), smoothed: an activation the reserve covers loses nothing, which Riener's
fitness (`fatigue`) cannot do, since there every active second costs force.

dr/dt = -fatigue_rate min(A, r) + (1 - r)(1 - g A) / recovery_time, active torque x min(A, r) / A.
fatigue_rate in 1/s, recovery_time in s, g (recovery_gate) dimensionless: 0 (Xia and Frey
Law's form) recovers all the time, 1 only at rest. Null: fatigue_rate = 0, so r stays at its
rested value 1 and min(A, 1) = A.
"""

import math

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec
from fesloop.leg.layout import MUSCLES, N_MUSCLES

CODE = 6
SPEC = EffectSpec(
    name="fatigue_reserve",
    code=CODE,
    doc="muscle force holds while a reserve of rested motor units lasts, then declines; recovers at rest",
    parameters=(
        EffectParameter("fatigue_rate", 0.1, 0.0, 0.0, 1.0, "1/s",
                        "rate at which active motor units fatigue (1 / fatigue time constant)"),
        EffectParameter("recovery_time", 30.0, 30.0, 1.0, 600.0, "s", "recovery time constant of fatigued units"),
        EffectParameter("recovery_gate", 0.0, 0.0, 0.0, 1.0, "-",
                        "how much activation holds recovery back (0: recovery always, 1: only at rest)"),
    ),
    state_names=tuple(f"reserve_{name}" for name in MUSCLES),
    rested_state=(1.0, 1.0, 1.0, 1.0),
)

# Width of the smoothed min, in activation units: a hard min puts a kink in the torque that the
# integrator's fixed step resolves badly. The width shrinks to 0 as the reserve fills, so a rested
# muscle (r = 1, and always at the null) gives exactly its activation: the base model bit for bit.
SMOOTHING = 0.01


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _covered(a, r):
    """min(a, r), smoothed over min(SMOOTHING, 1 - r) (exact for a rested muscle, r = 1)."""
    width = min(SMOOTHING, 1.0 - r)
    if width <= 0.0:
        return min(a, r)
    gap = a - r
    return 0.5 * (a + r - math.sqrt(gap * gap + width * width))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def gain(epar, po, x, so, m, a):
    r = x[so + m]
    if a <= 0.0 or r >= 1.0:
        return 1.0  # no active torque to scale, or a rested muscle: exactly the base model
    return _covered(a, r) / a


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def rate(epar, po, x, so, activation, dx):
    fatigue_rate, recovery_time, gate = epar[po], epar[po + 1], epar[po + 2]
    for m in range(N_MUSCLES):
        r = x[so + m]
        a = min(max(activation[m], 0.0), 1.0)
        dx[so + m] = -fatigue_rate * _covered(a, r) + (1.0 - r) * (1.0 - gate * a) / recovery_time
