"""A recruitment curve between the stimulation level and the activation input (the paper's
suggested extra block): a sigmoid (motor units are recruited slowly near threshold, then fast)
over a window from a threshold level, below which nothing is recruited, to a saturation level,
above which every unit is.

u_in = (1 - weight) u + weight R(v), v = clip((u - threshold) / (saturation - threshold), 0, 1),
R(v) = (S(slope (v - midpoint)) - S(-slope midpoint)) / (S(slope (1 - midpoint)) - S(-slope midpoint)),
S the logistic function; R(0) = 0, R(1) = 1, and R(v) = v at slope = 0 (its limit): weight 1,
slope 0 is a piecewise-linear threshold-saturation curve. All dimensionless. threshold = 0,
saturation = 1 (the defaults) is the plain sigmoid. Null: weight = 0.
"""

import math

from fesloop.leg.compile_cache import numba
from fesloop.leg.effects.spec import EffectParameter, EffectSpec

CODE = 5
# below this slope the logistic's normalised curve is the straight line to 1e-8: use the line
_LINEAR_SLOPE = 1e-4
SPEC = EffectSpec(
    name="recruitment_nonlinearity",
    code=CODE,
    doc="recruitment curve from stimulation level to activation input: a sigmoid between a threshold and a saturation",
    parameters=(
        EffectParameter("weight", 1.0, 0.0, 0.0, 1.0, "-", "how much of the curve replaces the linear map"),
        EffectParameter("midpoint", 0.5, 0.5, 0.1, 0.9, "-", "level of steepest recruitment, within the window"),
        EffectParameter("slope", 10.0, 10.0, 0.0, 40.0, "-", "steepness of the sigmoid (0: a straight line)"),
        EffectParameter("threshold", 0.0, 0.0, 0.0, 0.5, "-", "level below which no motor unit is recruited"),
        EffectParameter("saturation", 1.0, 1.0, 0.5, 1.0, "-", "level above which every motor unit is"),
    ),
)


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _logistic(z):
    return 1.0 / (1.0 + math.exp(-z))


@numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
def level(epar, po, m, u):
    weight, midpoint, slope = epar[po], epar[po + 1], epar[po + 2]
    threshold, saturation = epar[po + 3], epar[po + 4]
    v = u
    if threshold != 0.0 or saturation != 1.0:  # the defaults: the plain sigmoid, bit for bit
        v = min(max((u - threshold) / (saturation - threshold), 0.0), 1.0)
    if slope < _LINEAR_SLOPE:
        curve = v
    else:
        low = _logistic(-slope * midpoint)
        high = _logistic(slope * (1.0 - midpoint))
        curve = (_logistic(slope * (v - midpoint)) - low) / (high - low)
    return (1.0 - weight) * u + weight * curve
