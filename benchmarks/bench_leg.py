"""The leg model's compiled integrator on this machine: one long trial, a batch, where the time goes.

    python benchmarks/bench_leg.py [--quick] [--repeat N] [--no-cold-compile]

1. One 60 s stimulated trial (100 Hz samples, all four muscles switching) of the default
   subject at DEFAULT_MAX_STEP: wall time, x real time, us per RK4 step; the max angle error
   against DOP853 at rtol 1e-10 (tests/reference.py, about 10 s per 60 s trial here) on it and
   on a harder 60 s trial (the knee driven into its steep extension stiffness by 0.8-1.0
   quadriceps stimulation); the ratio to the same model step in plain Python (timed over 1 s,
   extrapolated) and to the DOP853 reference.
2. Batch: 1,000 parameter sets x 10 s at 100 Hz through simulate_batch (numba prange, all
   cores): wall time, simulations per second, ratio to 1,000 sequential simulate() calls
   (timed on a subset, extrapolated).
3. Where a single trial's time goes: derivative evaluations, activation propagation, and the
   rest (RK4 stage arithmetic, segment bookkeeping, output), each timed alone in a compiled
   harness over the same steps.

Other processes share this machine's cores: every timing is the best of several runs (the
median is printed too). Compile time is excluded from the figures (everything is warmed up
first) and printed once: the first call in this process (compile or load from numba's cache)
and, unless --no-cold-compile, a compile from an empty cache in a subprocess.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))  # tests/reference.py: the DOP853 reference

from fesloop.leg import DEFAULT_MAX_STEP, Trial, load_subject, parameter_vector, simulate, simulate_batch  # noqa: E402
from fesloop.leg import integrator as I  # noqa: E402
from fesloop.leg.compile_cache import numba  # noqa: E402
from fesloop.leg.effects import effect_arrays  # noqa: E402
from fesloop.leg.layout import (MUS_COUNT, MUS_DELAY, N_MUSCLES, P_MUSCLES, STATE_BASE,  # noqa: E402
                                X_ACTIVATION, X_ACTIVATION_RATE)
from fesloop.leg.simulation import _trial_start  # noqa: E402

RATE = 100.0  # Hz, the trials' sample rate
SUBJECT = REPO / "subjects" / "default.toml"


# --- trials ----------------------------------------------------------------------------------

def bursts_trial(duration: float, seed: int = 1) -> Trial:
    """All four muscles in bursts of random length (0.3-1.2 s) and level (0.2-0.7), the
    antagonists offset, so the hip and the knee swing over their range."""
    rng = np.random.default_rng(seed)
    n = int(round(duration * RATE)) + 1
    time_ = np.arange(n) / RATE
    levels = np.zeros((n, N_MUSCLES))
    for m in range(N_MUSCLES):
        t = rng.uniform(0.0, 1.0) + (0.7 if m % 2 else 0.0)
        while t < duration:
            on = rng.uniform(0.3, 1.2)
            levels[int(t * RATE):int(min(t + on, duration) * RATE), m] = rng.uniform(0.2, 0.7)
            t += on + rng.uniform(0.4, 1.5)
    zero = np.zeros(n)
    return Trial(time=time_, hip_angle=zero.copy(), knee_angle=zero + 0.3, levels=levels,
                 torques=np.zeros((n, 2)), name="bursts")


def quadriceps_trial(duration: float, seed: int = 2) -> Trial:
    """The harder case: from a flexed knee (1 rad), 0.8-1.0 quadriceps bursts drive the knee
    into its steep passive stiffness near extension (c4 = -15 /rad), with some hip flexor."""
    rng = np.random.default_rng(seed)
    n = int(round(duration * RATE)) + 1
    time_ = np.arange(n) / RATE
    levels = np.zeros((n, N_MUSCLES))
    t = 0.2
    while t < duration:
        on = rng.uniform(1.0, 2.5)
        i0, i1 = int(t * RATE), int(min(t + on, duration) * RATE)
        levels[i0:i1, 3] = rng.uniform(0.8, 1.0)
        levels[i0:i1, 0] = rng.uniform(0.0, 0.3)
        t += on + rng.uniform(0.5, 1.5)
    zero = np.zeros(n)
    return Trial(time=time_, hip_angle=zero + 0.5, knee_angle=zero + 1.0, levels=levels,
                 torques=np.zeros((n, 2)), name="quadriceps")


def head(trial: Trial, duration: float) -> Trial:
    keep = trial.time <= trial.time[0] + duration + 1e-9
    return dataclasses.replace(trial, time=trial.time[keep], hip_angle=trial.hip_angle[keep],
                               knee_angle=trial.knee_angle[keep], levels=trial.levels[keep],
                               torques=trial.torques[keep])


def rk4_steps(time_: np.ndarray, max_step: float) -> int:
    """The integrator's step count on this grid (it lands on every sample)."""
    return int(np.maximum(1, np.ceil(np.diff(time_) / max_step - 1e-9)).sum())


def parameter_sets(subject, n: int, seed: int = 7):
    """n subjects around `subject`: segment masses +-10 %, passive viscosities 0.5-2x, muscle
    strength 0.7-1.3x, delays 20-50 ms (rarely a multiple of the step), omega_p 6-19 rad/s."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        thigh = dataclasses.replace(subject.thigh, mass=subject.thigh.mass * rng.uniform(0.9, 1.1))
        shank = dataclasses.replace(subject.shank, mass=subject.shank.mass * rng.uniform(0.9, 1.1))
        passive = dataclasses.replace(
            subject.passive,
            hip=dataclasses.replace(subject.passive.hip, viscosity=subject.passive.hip.viscosity * rng.uniform(0.5, 2)),
            knee=dataclasses.replace(subject.passive.knee, viscosity=subject.passive.knee.viscosity * rng.uniform(0.5, 2)))
        muscles = {}
        for name in ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor"):
            muscle = getattr(subject.muscles, name)
            scale = rng.uniform(0.7, 1.3)
            muscles[name] = dataclasses.replace(muscle, delay=rng.uniform(0.02, 0.05),
                                                natural_frequency=rng.uniform(6.0, 19.0),
                                                torque_angle=tuple(scale * a for a in muscle.torque_angle))
        out.append(dataclasses.replace(subject, thigh=thigh, shank=shank, passive=passive,
                                       muscles=dataclasses.replace(subject.muscles, **muscles)))
    return out


# --- timing ----------------------------------------------------------------------------------

def best_of(function, repeat: int) -> tuple[float, float]:
    """(best, median) wall time of `repeat` calls, s."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times), statistics.median(times)


# --- the baseline: the same model step in plain Python -----------------------------------------

def python_rk4(subject, trial: Trial, max_step: float, duration: float) -> np.ndarray:
    """The integrator's step written in plain Python floats (math, no numpy in the loop):
    RK4 on the mechanics, the activation exact between the switches of its delayed level,
    Eq. 1-7 typed again. Returns the states at the samples up to `duration`."""
    muscles = list(subject.muscles)
    hip_passive, knee_passive = subject.passive.hip, subject.passive.knee
    times = [float(t) for t in trial.time if t <= trial.time[0] + duration + 1e-9]
    levels = [[min(max(float(u), 0.0), 1.0) for u in row] for row in trial.levels[:len(times)]]
    torques = [tuple(map(float, row)) for row in trial.torques[:len(times)]]
    th, sh, g = subject.thigh, subject.shank, subject.gravity

    held = [-1] * N_MUSCLES  # the input each muscle sees now (delayed)
    for m, muscle in enumerate(muscles):
        while held[m] + 1 < len(times) and times[held[m] + 1] + muscle.delay <= times[0]:
            held[m] += 1

    def exact(a, r, u, w, dt):  # Eq. 2 under a held level, `equations.activation_after`
        e, c2 = a - u, r + w * (a - u)
        decay = math.exp(-w * dt)
        return u + (e + c2 * dt) * decay, (r - w * c2 * dt) * decay

    def propagate(m, a, r, t_from, t_to):
        w, delay, t = muscles[m].natural_frequency, muscles[m].delay, t_from
        while held[m] + 1 < len(times) and times[held[m] + 1] + delay <= t_to:
            switch = times[held[m] + 1] + delay
            if switch > t:
                a, r = exact(a, r, levels[held[m]][m] if held[m] >= 0 else 0.0, w, switch - t)
                t = switch
            held[m] += 1
        if t_to > t:
            a, r = exact(a, r, levels[held[m]][m] if held[m] >= 0 else 0.0, w, t_to - t)
        return a, r

    # constants hoisted out of the loop, as one would in Python
    muscle_factors = [(m < 2, 1.0 if m % 2 == 0 else -1.0, *muscle.torque_angle, *muscle.torque_velocity)
                      for m, muscle in enumerate(muscles)]
    hip_c, hip_k = hip_passive.stiffness, hip_passive.viscosity
    knee_c, knee_k = knee_passive.stiffness, knee_passive.viscosity
    m11_0 = th.mass * th.com ** 2 + th.inertia + sh.mass * (th.length ** 2 + sh.com ** 2) + sh.inertia
    m11_1 = 2 * sh.mass * th.length * sh.com
    m12_0, m12_1 = sh.mass * sh.com ** 2 + sh.inertia, sh.mass * th.length * sh.com
    m22 = sh.mass * sh.com ** 2 + sh.inertia
    g_hip, g_shank = (th.mass * th.com + sh.mass * th.length) * g, sh.mass * sh.com * g

    def rates(q, activation, hip_ext, knee_ext):
        hip, knee, hip_v, knee_v = q
        hip_flexion = knee_flexion = 0.0
        for (on_hip, sign, a0, a1, a2, b1, b2), a in zip(muscle_factors, activation):
            angle, velocity = (hip, hip_v) if on_hip else (knee, knee_v)
            f = max(a0 + a1 * angle + a2 * angle * angle, 0.0)
            gv = min(max(1.0 + b1 * velocity, 0.0), b2)
            tau = sign * max(a, 0.0) * f * gv
            if on_hip:
                hip_flexion += tau
            else:
                knee_flexion += tau
        hip_p = (hip_c[0] * math.exp(hip_c[1] * hip) - hip_c[2] * math.exp(hip_c[3] * hip) + hip_c[4]
                 + hip_c[5] * hip + hip_k * hip_v)
        knee_p = (knee_c[0] * math.exp(knee_c[1] * knee) - knee_c[2] * math.exp(knee_c[3] * knee) + knee_c[4]
                  + knee_c[5] * knee + knee_k * knee_v)
        m_t = hip_flexion - hip_p + hip_ext
        m_s = -knee_flexion + knee_p + knee_ext
        cos_k = math.cos(knee)
        m11, m12 = m11_0 + m11_1 * cos_k, m12_0 + m12_1 * cos_k
        h = m12_1 * math.sin(knee)
        shank_sin = math.sin(hip - knee)
        r_t = m_t - (-2 * h * hip_v * knee_v + h * knee_v * knee_v + g_hip * math.sin(hip) + g_shank * shank_sin)
        r_s = m_s - (-h * hip_v * hip_v + g_shank * shank_sin)
        det = -m11 * m22 + m12 * m12
        return (hip_v, knee_v, (-m22 * r_t + m12 * r_s) / det, (-m12 * r_t + m11 * r_s) / det)

    x0 = _trial_start(subject, trial)
    q = [float(v) for v in x0[:4]]
    act = [float(v) for v in x0[X_ACTIVATION:X_ACTIVATION + N_MUSCLES]]
    act_rate = [float(v) for v in x0[X_ACTIVATION_RATE:X_ACTIVATION_RATE + N_MUSCLES]]
    out = [q + act + act_rate]
    for k in range(len(times) - 1):
        t0, t1 = times[k], times[k + 1]
        hip_ext, knee_ext = torques[k]
        n_steps = max(1, math.ceil((t1 - t0) / max_step - 1e-9))
        h = (t1 - t0) / n_steps
        for step in range(n_steps):
            t = t0 + step * h
            mid = [propagate(m, act[m], act_rate[m], t, t + 0.5 * h) for m in range(N_MUSCLES)]
            end = [propagate(m, *mid[m], t + 0.5 * h, t + h) for m in range(N_MUSCLES)]
            a_mid, a_end = [a for a, _ in mid], [a for a, _ in end]
            k1 = rates(q, act, hip_ext, knee_ext)
            k2 = rates([q[j] + 0.5 * h * k1[j] for j in range(4)], a_mid, hip_ext, knee_ext)
            k3 = rates([q[j] + 0.5 * h * k2[j] for j in range(4)], a_mid, hip_ext, knee_ext)
            k4 = rates([q[j] + h * k3[j] for j in range(4)], a_end, hip_ext, knee_ext)
            q = [q[j] + h / 6.0 * (k1[j] + 2 * k2[j] + 2 * k3[j] + k4[j]) for j in range(4)]
            act, act_rate = a_end, [r for _, r in end]
        out.append(q + act + act_rate)
    return np.array(out)


# --- where the time goes: the integrator's parts, each alone ------------------------------------
# Compiled like the integrator's kernel (no numba runtime, so no reference counting); they call
# its own helpers over the same grid and steps.

_harness = numba.njit(nogil=True, error_model="numpy", _nrt=False)


@_harness
def _time_rates(p, codes, par_offsets, state_offsets, epar, states, n_evaluations, dx):
    """n_evaluations derivative evaluations, at the trial's sampled states in turn."""
    checksum = 0.0
    n = states.shape[0]
    for i in range(n_evaluations):
        x = states[i % n]
        I._rates(p, codes, par_offsets, state_offsets, epar, x,
                 x[X_ACTIVATION:X_ACTIVATION + N_MUSCLES], 0.0, 0.0, dx)
        checksum += dx[2]
    return checksum


@_harness
def _time_activation(p, codes, par_offsets, epar, t0, times, levels, max_step, muscle, next_change,
                     activation, rate):
    """The activation part of the integrator alone: its segments and steps, each muscle's
    exact midpoint and end values (the kernel's `_step_activation`), from activation (4,)
    and rate (4,) at t0."""
    n_in = times.size
    for m in range(N_MUSCLES):
        delay = p[P_MUSCLES + m * MUS_COUNT + MUS_DELAY]
        k = -1
        while k + 1 < n_in and times[k + 1] + delay <= t0:
            k += 1
        I._hold(p, codes, par_offsets, epar, m, k, times, levels, muscle, next_change)
    checksum = 0.0
    for i in range(n_in - 1):
        t, segment_end = times[i], times[i + 1]
        n_steps = max(1, int(math.ceil((segment_end - t) / max_step - 1e-9)))
        h = (segment_end - t) / n_steps
        for m in range(N_MUSCLES):
            I._half_step_transition(p, m, 0.5 * h, muscle)
        t_start = t
        for step in range(n_steps):
            t = t_start + step * h
            t_next = segment_end if step == n_steps - 1 else t_start + (step + 1) * h
            for m in range(N_MUSCLES):
                I._step_activation(p, codes, par_offsets, epar, m, activation[m], rate[m], t,
                                   t + 0.5 * (t_next - t), t_next, times, levels, muscle, next_change)
                activation[m] = muscle[I._END, m]
                rate[m] = muscle[I._END_RATE, m]
                checksum += activation[m]
    return checksum


# --- the parts of the benchmark ------------------------------------------------------------------

def cold_compile_seconds() -> tuple[float, float]:
    """First simulate() and first simulate_batch() in a fresh process with an empty numba cache."""
    code = textwrap.dedent(f"""
        import time
        import numpy as np
        from fesloop.leg import Trial, load_subject, simulate, simulate_batch
        s = load_subject({str(SUBJECT)!r})
        n = 101
        trial = Trial(time=np.arange(n) / 100.0, hip_angle=np.zeros(n), knee_angle=np.zeros(n),
                      levels=np.full((n, 4), 0.3), torques=np.zeros((n, 2)))
        start = time.perf_counter(); simulate(s, trial); single = time.perf_counter() - start
        start = time.perf_counter(); simulate_batch([s, s], trial); batch = time.perf_counter() - start
        print(single, batch)
    """)
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=900)
    if done.returncode != 0:
        raise RuntimeError(f"cold compile subprocess failed:\n{done.stderr}")
    single, batch = map(float, done.stdout.split())
    return single, batch


def single_trial(subject, repeat: int, reference_seconds: float) -> dict:
    from reference import reference_simulation

    trial = bursts_trial(60.0)
    n_steps = rk4_steps(trial.time, DEFAULT_MAX_STEP)
    best, median = best_of(lambda: simulate(subject, trial), repeat)
    result = simulate(subject, trial).states

    errors = {}
    reference_cost = None
    for name, full in (("bursts", trial), ("quadriceps", quadriceps_trial(60.0))):
        part = head(full, reference_seconds)
        start = time.perf_counter()
        reference = reference_simulation(subject, part)
        elapsed = time.perf_counter() - start
        states = result[:part.time.size] if name == "bursts" else simulate(subject, part).states
        errors[name] = float(np.max(np.abs(states[:, :2] - reference[:, :2])))
        if name == "bursts":
            reference_cost = elapsed * 60.0 / reference_seconds

    span = 1.0
    python_states = python_rk4(subject, trial, DEFAULT_MAX_STEP, span)  # warm up, and check
    python_best, _ = best_of(lambda: python_rk4(subject, trial, DEFAULT_MAX_STEP, span), max(2, repeat // 5))
    python_60 = python_best * 60.0 / span
    python_diff = float(np.max(np.abs(python_states - result[:python_states.shape[0], :STATE_BASE])))
    return dict(best=best, median=median, n_steps=n_steps, errors=errors, reference_60=reference_cost,
                python_60=python_60, python_diff=python_diff, span=span, trial=trial, states=result)


def time_split(subject, trial: Trial, rounds: int) -> dict:
    """Thread CPU time of the whole simulate() and of its two parts alone, interleaved round
    by round (so a busy moment of the machine hits all three), best of `rounds` rounds."""
    p = parameter_vector(subject)
    arrays = effect_arrays(subject)
    states = np.ascontiguousarray(simulate(subject, trial).states)
    n_steps = rk4_steps(trial.time, DEFAULT_MAX_STEP)
    dx = np.zeros(states.shape[1])
    muscle = np.zeros((I._MUSCLE_ROWS, N_MUSCLES))
    next_change = np.zeros(N_MUSCLES, dtype=np.int64)
    times = np.ascontiguousarray(trial.time, dtype=float)
    levels = np.ascontiguousarray(trial.levels, dtype=float)

    def total():
        simulate(subject, trial)

    def rates():
        _time_rates(p, arrays.codes, arrays.par_offsets, arrays.state_offsets, arrays.params, states,
                    4 * n_steps, dx)

    def activation():
        _time_activation(p, arrays.codes, arrays.par_offsets, arrays.params, float(times[0]), times, levels,
                         DEFAULT_MAX_STEP, muscle, next_change, np.zeros(N_MUSCLES), np.zeros(N_MUSCLES))

    parts = {"total": total, "rates": rates, "activation": activation}
    best = dict.fromkeys(parts, math.inf)
    for function in parts.values():
        function()  # compile the harnesses
    for _ in range(rounds):
        for name, function in parts.items():
            start = time.thread_time()
            function()
            best[name] = min(best[name], time.thread_time() - start)
    best["overhead"] = best["total"] - best["rates"] - best["activation"]
    best["n_steps"] = n_steps
    return best


def batch(subject, n: int, repeat: int, sequential_subset: int) -> dict:
    subjects = parameter_sets(subject, n)
    trial = bursts_trial(10.0, seed=3)
    simulate_batch(subjects[:2], trial)  # warm up
    start_cpu = time.process_time()
    best, median = best_of(lambda: simulate_batch(subjects, trial), repeat)
    cpu = (time.process_time() - start_cpu) / repeat
    states = simulate_batch(subjects, trial)
    subset = subjects[:sequential_subset]
    sequential, _ = best_of(lambda: [simulate(s, trial) for s in subset], max(2, repeat))
    sequential_all = sequential * n / sequential_subset
    agree = max(float(np.max(np.abs(states[i] - simulate(s, trial).states))) for i, s in enumerate(subjects[:5]))
    return dict(n=n, best=best, median=median, cpu=cpu, sequential=sequential_all, agree=agree,
                seconds=float(trial.duration), threads=numba.get_num_threads(), layer=numba.threading_layer())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, the reference error over 5 s, a 200-member batch")
    parser.add_argument("--repeat", type=int, default=None, help="timing repeats (best of), default 20 (quick: 5)")
    parser.add_argument("--no-cold-compile", action="store_true", help="skip the compile from an empty cache")
    args = parser.parse_args(argv)
    repeat = args.repeat or (5 if args.quick else 20)
    reference_seconds = 5.0 if args.quick else 60.0
    n_batch, batch_repeat, subset = (200, 2, 20) if args.quick else (1000, 5, 50)

    print(f"bench_leg: numba {numba.__version__}, {os.cpu_count()} CPUs, {numba.get_num_threads()} numba threads, "
          f"load average {os.getloadavg()[0]:.1f} at start; DEFAULT_MAX_STEP = {DEFAULT_MAX_STEP * 1e3:g} ms")
    subject = load_subject(SUBJECT)

    # --- compile ---
    warm = bursts_trial(1.0)
    start = time.perf_counter()
    simulate(subject, warm)
    first_single = time.perf_counter() - start
    start = time.perf_counter()
    simulate_batch([subject, subject], warm)
    first_batch = time.perf_counter() - start
    print(f"\ncompile: first call in this process (compile or load from numba's cache): simulate {first_single:.2f} s, "
          f"simulate_batch {first_batch:.2f} s")
    if not args.no_cold_compile:
        cold_single, cold_batch = cold_compile_seconds()
        print(f"         from an empty cache (fresh process): simulate {cold_single:.1f} s, "
              f"simulate_batch {cold_batch:.1f} s more")

    # --- 1. one 60 s trial ---
    single = single_trial(subject, repeat, reference_seconds)
    steps = single["n_steps"]
    print(f"\n1. one 60 s stimulated trial, 100 Hz, all four muscles switching ({steps} RK4 steps of "
          f"{DEFAULT_MAX_STEP * 1e3:g} ms), best of {repeat}:")
    print(f"   wall {single['best'] * 1e3:.1f} ms (median {single['median'] * 1e3:.1f} ms), "
          f"{60.0 / single['best']:,.0f}x real time, {single['best'] / steps * 1e6:.3f} us per step "
          f"(floor: 1,000x real time = 60 ms)")
    for name, error in single["errors"].items():
        print(f"   max angle error vs DOP853 rtol 1e-10 (tests/reference.py), first {reference_seconds:g} s of the "
              f"{name} trial: {error:.2e} rad (limit 1e-4)")
    print(f"   plain-Python RK4 of the same step: {single['python_60']:.1f} s for 60 s (timed over "
          f"{single['span']:g} s, states equal to {single['python_diff']:.0e}) -> "
          f"compiled is {single['python_60'] / single['best']:,.0f}x faster")
    print(f"   DOP853 reference (scipy, piecewise between switches): {single['reference_60']:.1f} s for 60 s "
          f"(timed over {reference_seconds:g} s) -> compiled is {single['reference_60'] / single['best']:,.0f}x faster")

    # --- 2. batch ---
    b = batch(subject, n_batch, batch_repeat, subset)
    print(f"\n2. batch: {b['n']} parameter sets x {b['seconds']:g} s at 100 Hz (simulate_batch, "
          f"{b['threads']} threads, {b['layer']}), best of {batch_repeat}:")
    print(f"   wall {b['best']:.2f} s (median {b['median']:.2f} s; {b['cpu']:.2f} s CPU), "
          f"{b['n'] / b['best']:,.0f} simulations/s, {b['n'] * b['seconds'] / b['best']:,.0f}x real time "
          f"(floor: 1,000 x 10 s in 2 s)")
    print(f"   {b['n']} sequential simulate() calls: {b['sequential']:.2f} s (timed on "
          f"{subset}, extrapolated) -> batch is {b['sequential'] / b['best']:.2f}x faster; "
          f"members equal the single runs to {b['agree']:.0e}")

    # --- 3. time split ---
    rounds = 3 * repeat
    split = time_split(subject, single["trial"], rounds)
    total = split["total"]
    print(f"\n3. where the 60 s trial's time goes (thread CPU time, each part alone, best of {rounds} "
          f"interleaved rounds): {total * 1e3:.1f} ms in all")
    print(f"   derivative evaluations (4 per step, {4 * steps} in all): {split['rates'] * 1e3:5.1f} ms "
          f"({split['rates'] / total:4.0%}), {split['rates'] / (4 * steps) * 1e9:.0f} ns each")
    print(f"   activation propagation (4 muscles, exact):         {split['activation'] * 1e3:5.1f} ms "
          f"({split['activation'] / total:4.0%}), {split['activation'] / steps * 1e9:.0f} ns per step")
    print(f"   the rest (RK4 stages, segments, output, the call): {split['overhead'] * 1e3:5.1f} ms "
          f"({split['overhead'] / total:4.0%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
