"""The compiled integrator: fixed-step RK4 for the mechanics and the effect states, the
activation dynamics (Eq. 2) solved exactly.

Why split: the delayed, zero-order-held stimulation switches at instants that need not fall on
a step boundary (t_k + d for every muscle's own delay d). A Runge-Kutta step across such a
switch is only first-order accurate in the activation; the exact solution of the linear,
critically damped filter under a held input is cheap, so the activation is propagated exactly
from switch to switch and sampled at the RK4 stage times. The mechanics only see the activation
through torque, which is continuous in time, so RK4 keeps its order there.

Inputs (shared grid): ``input_times`` (n_in, s, strictly increasing); stimulation levels
``input_levels`` (n_in, 4) held from input_times[k] until input_times[k+1] and reaching each
muscle after its delay; external torques ``input_torques`` (n_in, 2) (hip flexion, knee
extension, N m) held the same way without delay. Before input_times[0] (delayed) the level is 0
and the torque is 0. Steps never straddle an input time or an output time.

Cost (benchmarks/bench_leg.py): a step is four derivative evaluations, each 4 exp (Eq. 7) and
2 sincos (Eq. 5), plus the activation, which between switches is two multiplications by a
2x2 matrix computed once per segment.

Layouts of the state and parameter vectors: `fesloop.leg.layout`.
"""

from __future__ import annotations

import math

import numpy as np

from fesloop.leg import equations as eq
from fesloop.leg.compile_cache import numba
from fesloop.leg.effects import hooks
from fesloop.leg.layout import (MUS_COUNT, MUS_DELAY, MUS_NATURAL_FREQUENCY, N_MUSCLES, P_MUSCLES,
                                STATE_BASE, X_ACTIVATION, X_ACTIVATION_RATE, X_HIP_ANGLE, X_HIP_VELOCITY,
                                X_KNEE_ANGLE, X_KNEE_VELOCITY)

__all__ = ["integrate", "integrate_batch", "derivative", "net_torques"]

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# Helpers that take arrays are inlined into the kernel below, so that they too run without
# numba's runtime; called, each would reference-count its array arguments again.
_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")
# The stepping kernel runs without numba's runtime (NRT, `_nrt=False`). With it, every inlined
# helper that loops (the muscles, the effect hooks) still made numba increment and decrement an
# atomic reference count on each array it was handed: 20-40 atomic operations per derivative,
# 3x the cost of the arithmetic, and contended between the batch's threads, which share the
# arrays. Without NRT the kernel and its helpers must not allocate: the callers pass scratch.
_kernel = numba.njit(cache=True, nogil=True, error_model="numpy", _nrt=False)

# rows of the per-muscle scratch (N_MUSCLES columns)
_LEVEL = 0  # the delayed level the muscle sees now (after the effects' level hook)
_SWITCH = 1  # the instant, s, that level next changes (inf: never)
_MID, _MID_RATE = 2, 3  # activation and its rate at the step's midpoint
_END, _END_RATE = 4, 5  # ... and at its end
# the half step's transition matrix of the held filter, (A - u, A') -> (A - u, A')
_PHI_EE, _PHI_ER, _PHI_RE, _PHI_RR = 6, 7, 8, 9
_MUSCLE_ROWS = 10
# rows of the state-length scratch: the state, the RK4 stage state, the four slopes
_X, _STAGE, _K1, _K2, _K3, _K4 = range(6)
_WORK_ROWS = 6


@_inline
def net_torques(p, codes, par_offsets, state_offsets, epar, x, activation, hip_torque_ext,
                knee_torque_ext):
    """Eq. 6: the net joint torques (M_T flexion, M_S extension), N m.

    Active torques of the muscles (Eq. 1, activation clipped at 0: a muscle only pulls, times
    the effects' gains), passive torques (Eq. 7), the effects' torques and the external ones.
    """
    hip_angle, knee_angle = x[X_HIP_ANGLE], x[X_KNEE_ANGLE]
    hip_velocity, knee_velocity = x[X_HIP_VELOCITY], x[X_KNEE_VELOCITY]
    # net active + effect torque in the flexion direction; scalars, not a scratch array: the
    # stores to an array cost this loop 5x
    hip_flexion = 0.0
    knee_flexion = 0.0
    for m in range(N_MUSCLES):
        on_hip = m < 2  # MUSCLE_JOINT: hip_flexor, hip_extensor, then the knee's
        angle = hip_angle if on_hip else knee_angle
        velocity = hip_velocity if on_hip else knee_velocity
        a = activation[m] if activation[m] > 0.0 else 0.0
        tau = eq.muscle_torque_of(p, m, a, angle, velocity)
        if codes.size:
            tau *= hooks.gain(codes, par_offsets, state_offsets, epar, x, m, a)
        if m % 2 == 1:  # MUSCLE_FLEXION_SIGN: flexors at even indices, extensors at odd
            tau = -tau
        if on_hip:
            hip_flexion += tau
        else:
            knee_flexion += tau
    if codes.size:
        hip_effect, knee_effect = hooks.torque(codes, par_offsets, state_offsets, epar, x, p)
        hip_flexion += hip_effect
        knee_flexion += knee_effect
    hip_passive = eq.joint_passive_torque(p, 0, hip_angle, hip_velocity)
    knee_passive = eq.joint_passive_torque(p, 1, knee_angle, knee_velocity)
    m_t = hip_flexion - hip_passive + hip_torque_ext
    m_s = -knee_flexion + knee_passive + knee_torque_ext
    return m_t, m_s


@_inline
def _rates(p, codes, par_offsets, state_offsets, epar, x, activation, hip_torque_ext,
           knee_torque_ext, dx):
    """Writes dx/dt of the mechanical and effect states into dx (not its activation entries,
    which the RK4 stages never read)."""
    m_t, m_s = net_torques(p, codes, par_offsets, state_offsets, epar, x, activation,
                           hip_torque_ext, knee_torque_ext)
    hip_acc, knee_acc = eq.accelerations(p, x[X_HIP_ANGLE], x[X_KNEE_ANGLE], x[X_HIP_VELOCITY],
                                         x[X_KNEE_VELOCITY], m_t, m_s)
    dx[X_HIP_ANGLE] = x[X_HIP_VELOCITY]
    dx[X_KNEE_ANGLE] = x[X_KNEE_VELOCITY]
    dx[X_HIP_VELOCITY] = hip_acc
    dx[X_KNEE_VELOCITY] = knee_acc
    if codes.size:
        for j in range(STATE_BASE, x.size):
            dx[j] = 0.0
        hooks.rate(codes, par_offsets, state_offsets, epar, x, activation, dx)


@_inline
def derivative(p, codes, par_offsets, state_offsets, epar, x, activation, hip_torque_ext,
               knee_torque_ext, dx):
    """dx/dt of the mechanical and effect states (the activation entries are left at 0)."""
    for j in range(x.size):
        dx[j] = 0.0
    _rates(p, codes, par_offsets, state_offsets, epar, x, activation, hip_torque_ext,
           knee_torque_ext, dx)


@_inline
def _clipped(input_levels, k, m):
    """Input k's stimulation level for muscle m in [0, 1] (0 before the first input)."""
    return min(max(input_levels[k, m], 0.0), 1.0) if k >= 0 else 0.0


@_inline
def _hold(p, codes, par_offsets, epar, m, k, input_times, input_levels, muscle, next_change):
    """Muscle m now sees input k: store its level, and which input next changes it, when.

    Inputs that repeat the held level are passed over: the filter's solution is the same
    whether or not its interval is split there, and most samples of a trial repeat the last.
    """
    u = _clipped(input_levels, k, m)
    muscle[_LEVEL, m] = hooks.level(codes, par_offsets, epar, m, u) if codes.size and k >= 0 else u
    j = k + 1
    while j < input_times.size and _clipped(input_levels, j, m) == u:
        j += 1
    next_change[m] = j
    if j < input_times.size:
        muscle[_SWITCH, m] = input_times[j] + p[P_MUSCLES + m * MUS_COUNT + MUS_DELAY]
    else:
        muscle[_SWITCH, m] = math.inf


@_inline
def _propagate_activation(p, codes, par_offsets, epar, m, activation, rate, t_from, t_to,
                          input_times, input_levels, muscle, next_change):
    """Exact (A, A') of muscle m from t_from to t_to, through every change of its delayed
    level on the way."""
    omega = p[P_MUSCLES + m * MUS_COUNT + MUS_NATURAL_FREQUENCY]
    t = t_from
    while muscle[_SWITCH, m] <= t_to:
        switch = muscle[_SWITCH, m]
        if switch > t:
            activation, rate = eq.activation_after(activation, rate, muscle[_LEVEL, m], omega,
                                                   switch - t)
            t = switch
        _hold(p, codes, par_offsets, epar, m, next_change[m], input_times, input_levels, muscle,
              next_change)
    if t_to > t:
        activation, rate = eq.activation_after(activation, rate, muscle[_LEVEL, m], omega, t_to - t)
    return activation, rate


@_inline
def _half_step_transition(p, m, half_step, muscle):
    """Store the matrix that advances muscle m's (A - u, A') by half_step s under a held level
    u: Eq. 2's exact solution (`equations.activation_after`) is linear in (A - u, A'). One exp
    per muscle and segment instead of two per muscle and step."""
    w = p[P_MUSCLES + m * MUS_COUNT + MUS_NATURAL_FREQUENCY]
    decay = math.exp(-w * half_step)
    wt = w * half_step
    muscle[_PHI_EE, m] = (1.0 + wt) * decay
    muscle[_PHI_ER, m] = half_step * decay
    muscle[_PHI_RE, m] = -w * wt * decay
    muscle[_PHI_RR, m] = (1.0 - wt) * decay


@_inline
def _step_activation(p, codes, par_offsets, epar, m, activation, rate, t, t_mid, t_next,
                     input_times, input_levels, muscle, next_change):
    """Muscle m's exact (A, A') at the step's midpoint and end, into the muscle scratch."""
    if muscle[_SWITCH, m] > t_next:
        # no switch in this step (most steps): two half steps of the segment's transition
        u = muscle[_LEVEL, m]
        e0 = activation - u
        e1 = muscle[_PHI_EE, m] * e0 + muscle[_PHI_ER, m] * rate
        r1 = muscle[_PHI_RE, m] * e0 + muscle[_PHI_RR, m] * rate
        e2 = muscle[_PHI_EE, m] * e1 + muscle[_PHI_ER, m] * r1
        r2 = muscle[_PHI_RE, m] * e1 + muscle[_PHI_RR, m] * r1
        a1, a2 = u + e1, u + e2
    else:
        a1, r1 = _propagate_activation(p, codes, par_offsets, epar, m, activation, rate, t, t_mid,
                                       input_times, input_levels, muscle, next_change)
        a2, r2 = _propagate_activation(p, codes, par_offsets, epar, m, a1, r1, t_mid, t_next,
                                       input_times, input_levels, muscle, next_change)
    muscle[_MID, m], muscle[_MID_RATE, m] = a1, r1
    muscle[_END, m], muscle[_END_RATE, m] = a2, r2


@_inline
def _set_stage_activation(stage, muscle, row, rate_row):
    for m in range(N_MUSCLES):
        stage[X_ACTIVATION + m] = muscle[row, m]
        stage[X_ACTIVATION_RATE + m] = muscle[rate_row, m]


@_inline
def _advance_stage(x, slope, factor, stage):
    """stage = x + factor * slope on the entries RK4 integrates (mechanics and effects)."""
    for j in range(X_ACTIVATION):
        stage[j] = x[j] + factor * slope[j]
    for j in range(STATE_BASE, x.size):
        stage[j] = x[j] + factor * slope[j]


@_kernel
def _integrate_into(p, codes, par_offsets, state_offsets, epar, x0, t0, output_times, input_times,
                    input_levels, input_torques, max_step, out, work, muscle, next_change):
    """`integrate` into out (n_out, nx), with the scratch of `_scratch`."""
    nx = x0.size
    n_in = input_times.size
    x, stage = work[_X], work[_STAGE]
    k1, k2, k3, k4 = work[_K1], work[_K2], work[_K3], work[_K4]
    x_activation = x[X_ACTIVATION:X_ACTIVATION + N_MUSCLES]
    stage_activation = stage[X_ACTIVATION:X_ACTIVATION + N_MUSCLES]
    for j in range(nx):
        x[j] = x0[j]
    for m in range(N_MUSCLES):
        delay = p[P_MUSCLES + m * MUS_COUNT + MUS_DELAY]
        k = -1
        while k + 1 < n_in and input_times[k + 1] + delay <= t0:
            k += 1
        _hold(p, codes, par_offsets, epar, m, k, input_times, input_levels, muscle, next_change)
    next_input = 0
    while next_input < n_in and input_times[next_input] <= t0:
        next_input += 1
    t = t0
    for i_out in range(output_times.size):
        target = output_times[i_out]
        while t < target:
            segment_end = target
            if next_input < n_in and input_times[next_input] < segment_end:
                segment_end = input_times[next_input]
            held = next_input - 1
            hip_ext = input_torques[held, 0] if held >= 0 else 0.0
            knee_ext = input_torques[held, 1] if held >= 0 else 0.0
            n_steps = max(1, int(math.ceil((segment_end - t) / max_step - 1e-9)))
            h = (segment_end - t) / n_steps
            for m in range(N_MUSCLES):
                _half_step_transition(p, m, 0.5 * h, muscle)
            t_start = t
            for step in range(n_steps):
                t = t_start + step * h
                t_next = segment_end if step == n_steps - 1 else t_start + (step + 1) * h
                h = t_next - t
                for m in range(N_MUSCLES):
                    _step_activation(p, codes, par_offsets, epar, m, x[X_ACTIVATION + m],
                                     x[X_ACTIVATION_RATE + m], t, t + 0.5 * h, t_next, input_times,
                                     input_levels, muscle, next_change)
                _rates(p, codes, par_offsets, state_offsets, epar, x, x_activation, hip_ext,
                       knee_ext, k1)
                _set_stage_activation(stage, muscle, _MID, _MID_RATE)
                _advance_stage(x, k1, 0.5 * h, stage)
                _rates(p, codes, par_offsets, state_offsets, epar, stage, stage_activation,
                       hip_ext, knee_ext, k2)
                _advance_stage(x, k2, 0.5 * h, stage)
                _rates(p, codes, par_offsets, state_offsets, epar, stage, stage_activation,
                       hip_ext, knee_ext, k3)
                _set_stage_activation(stage, muscle, _END, _END_RATE)
                _advance_stage(x, k3, h, stage)
                _rates(p, codes, par_offsets, state_offsets, epar, stage, stage_activation,
                       hip_ext, knee_ext, k4)
                for j in range(X_ACTIVATION):
                    x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                for j in range(STATE_BASE, nx):
                    x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
                _set_stage_activation(x, muscle, _END, _END_RATE)
            t = segment_end
            while next_input < n_in and input_times[next_input] <= t:
                next_input += 1
        for j in range(nx):
            out[i_out, j] = x[j]


@_inline
def _scratch(nx):
    """The kernel's scratch: state-length rows, per-muscle rows, per-muscle input indices."""
    return (np.empty((_WORK_ROWS, nx)), np.empty((_MUSCLE_ROWS, N_MUSCLES)),
            np.empty(N_MUSCLES, dtype=np.int64))


@_jit
def integrate(p, codes, par_offsets, state_offsets, epar, x0, t0, output_times, input_times,
              input_levels, input_torques, max_step):
    """Integrate one leg from state x0 at t0; returns the states at output_times (n_out, nx)."""
    out = np.empty((output_times.size, x0.size))
    work, muscle, next_change = _scratch(x0.size)
    _integrate_into(p, codes, par_offsets, state_offsets, epar, x0, t0, output_times, input_times,
                    input_levels, input_torques, max_step, out, work, muscle, next_change)
    return out


@numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def integrate_batch(p, codes, par_offsets, state_offsets, epar, x0, t0, output_times, input_times,
                    input_levels, input_torques, max_step):
    """N legs at once on a shared time grid, in parallel over the batch.

    p (N, P_COUNT), epar (N, n_effect_params), x0 (N, nx), input_levels (N, n_in, 4),
    input_torques (N, n_in, 2); returns (N, n_out, nx).
    """
    n = p.shape[0]
    out = np.empty((n, output_times.size, x0.shape[1]))
    for i in numba.prange(n):
        work, muscle, next_change = _scratch(x0.shape[1])
        _integrate_into(p[i], codes, par_offsets, state_offsets, epar[i], x0[i], t0, output_times,
                        input_times, input_levels[i], input_torques[i], max_step, out[i], work,
                        muscle, next_change)
    return out
