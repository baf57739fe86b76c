"""The compiled dispatch from the integrator to the enabled effects.

The core equations never mention an effect: the integrator calls these four hooks, which loop
over the subject's enabled effects (``codes``) and call each one's functions. A new effect is
a module with a SPEC and its hooks, plus one line per hook here.

The hooks and the effects' functions run inside the integrator's kernel, which is compiled
without numba's runtime (`fesloop.leg.integrator`): they must not allocate (no np.empty, no
array copies or slice assignments); scalars and writes into the arrays they get are fine.
"""


from fesloop.leg import terms
from fesloop.leg.compile_cache import numba
from fesloop.leg.effects import (fatigue, fatigue_reserve, joint_friction, passive_hysteresis,
                                  recruitment_nonlinearity, stretch_reflex)

# inline="always": a called (not inlined) hook would reference-count its array arguments, which
# cost the integrator 5x
_jit = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def level(codes, par_offsets, epar, m, u):
    """The level fed to muscle m's activation dynamics, from the stimulation level u.

    A function of (m, u) alone: the integrator passes over inputs that repeat a level.
    """
    for i in range(codes.size):
        if codes[i] == recruitment_nonlinearity.CODE:
            u = recruitment_nonlinearity.level(epar, par_offsets[i], m, u)
    return u


@_jit
def gain(codes, par_offsets, state_offsets, epar, x, m, a):
    """The product of the effects' factors on muscle m's active torque at activation a."""
    factor = 1.0
    for i in range(codes.size):
        if codes[i] == fatigue.CODE:
            factor *= fatigue.gain(epar, par_offsets[i], x, state_offsets[i], m, a)
        elif codes[i] == fatigue_reserve.CODE:
            factor *= fatigue_reserve.gain(epar, par_offsets[i], x, state_offsets[i], m, a)
    return factor


@_jit
def torque(codes, par_offsets, state_offsets, epar, x, p):
    """The effects' and the free terms' (`fesloop.leg.terms`) summed torques (hip, knee),
    flexion direction, N m; p: the base parameters."""
    hip, knee = 0.0, 0.0
    for i in range(codes.size):
        if codes[i] == joint_friction.CODE:
            h, k = joint_friction.torque(epar, par_offsets[i], x, state_offsets[i])
        elif codes[i] == stretch_reflex.CODE:
            h, k = stretch_reflex.torque(epar, par_offsets[i], x, state_offsets[i])
        elif codes[i] == passive_hysteresis.CODE:
            h, k = passive_hysteresis.torque(epar, par_offsets[i], x, state_offsets[i], p)
        elif codes[i] == terms.CODE:
            h, k = terms.torque(epar, par_offsets[i], x)
        else:
            continue
        hip += h
        knee += k
    return hip, knee


@_jit
def rate(codes, par_offsets, state_offsets, epar, x, activation, dx):
    """Writes the derivatives of every effect state into dx."""
    for i in range(codes.size):
        if codes[i] == fatigue.CODE:
            fatigue.rate(epar, par_offsets[i], x, state_offsets[i], activation, dx)
        elif codes[i] == fatigue_reserve.CODE:
            fatigue_reserve.rate(epar, par_offsets[i], x, state_offsets[i], activation, dx)
        elif codes[i] == stretch_reflex.CODE:
            stretch_reflex.rate(epar, par_offsets[i], x, state_offsets[i], activation, dx)
        elif codes[i] == passive_hysteresis.CODE:
            passive_hysteresis.rate(epar, par_offsets[i], x, state_offsets[i], activation, dx)
