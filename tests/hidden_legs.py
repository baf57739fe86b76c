"""Measured-looking trials from a truth leg with hidden effects, for the tests of `fesloop discover`.

A *truth* is the default subject plus one or more effects the nominal model lacks, each written
out here again, independently of `fesloop.leg.effects` (the product's effect hooks are never
called for the truth): our own six forms, typed again from the effect modules' docstrings, and
two or three other forms of each, because real legs do not follow our equations (for fatigue:
Ding's force-driven fatigue and a level-squared fitness that recovers all the time; for the
reserve: Xia and Frey Law's three compartments with their recruitment drive, and a reserve that
recovers only at rest; ...: `VARIANTS`), some of them our families at other values of their
variant parameters (`PRODUCT_EQUIVALENTS`), and four effects in no catalogue
(`OUT_OF_CATALOGUE`: reciprocal inhibition, a drifting knee load, moment arms changing with the
knee angle, quadriceps spasm bursts). `TRUTHS` maps each truth to the candidate effect
`discover` should name ("unexplained" for those in no catalogue). A truth subject may also have
its viscosities off by a factor (`truth_subject(..., viscosity_factor=2)`).

The base dynamics are the product's: this module's RK4 (1 ms steps, landing on every 10 ms
sample) calls the compiled scalar functions of `fesloop.leg.equations` for Eq. 1, 3-7, and the
activation (Eq. 2) is solved exactly under each muscle's delayed, zero-order-held level, as
`fesloop.leg.integrator` does; with no effect a truth trial equals `fesloop.leg.simulate` of the
same subject within ~1e-5 rad (tests/test_hidden_legs.py checks 1e-4 rad).

`make_trials(truth, seed, directory)` simulates the truth on the fit set (8 trials, 230 s: three
whole-leg drops, a knee drop, intermittent hamstring stimulation, quadriceps/hamstrings
alternation, a quadriceps staircase, hip bursts) and the held-out set (5 trials, 150 s: other
drops, another alternation, a hamstring staircase, mixed bursts on all four muscles), adds
goniometer noise and writes plain trial CSVs whose names and columns say nothing of the truth.
`python tests/hidden_legs.py` prints every truth's noise-free RMS gap to the nominal model.

Conventions: ``docs/MODEL.md`` (rad, rad/s, N m, s; flexion positive; muscles in the order
hip_flexor, hip_extensor, knee_flexor, knee_extensor). Every stimulation trial starts from the
nominal subject's hanging rest pose; drops start at rest from their poses.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Sequence

import numpy as np

from fesloop.leg import Subject, Trial, load_subject, parameter_vector, simulate, write_trial
from fesloop.leg import equations as eq
from fesloop.leg.compile_cache import numba
from fesloop.leg.layout import (MUS_A0, MUS_A1, MUS_A2, MUS_B1, MUS_B2, MUS_COUNT, P_MUSCLES,
                                P_PASSIVE_HIP, P_PASSIVE_KNEE, PAS_VISCOSITY)

__all__ = ["TRUTHS", "FORMS", "PERIOD", "STEP", "default_subject", "trial_designs", "truth_subject",
           "simulate_truth", "truth_angles", "simulated_angles", "nominal_angles", "model_gap_deg", "rms_gap_deg", "nominal_gaps",
           "make_trials", "gap_report"]

REPO = Path(__file__).resolve().parent.parent
PERIOD = 0.01  # s, the trials' sample period (100 Hz)
STEP = 1e-3  # s, the truth's RK4 step: 10 per sample
_SUBSTEPS = int(round(PERIOD / STEP))

# --- the truth forms ---------------------------------------------------------------------------
# Each form: a kernel code, its parameter values (slots of one row of the kernel's parameter
# table) and its number of states. Values are chosen so that each effect moves the trials by
# 3-8 deg RMS against the nominal model (see `gap_report`) while staying physiological.

_FRICTION, _STRIBECK, _FATIGUE, _FATIGUE_3C, _REFLEX, _REFLEX_FB, _HYSTERESIS, _DAHL, _RECRUIT, \
    _RECRUIT_TS, _RESERVE, _DING, _FRICTION_ASYM, _FATIGUE_SQ, _RESERVE_REST, _REFLEX_LEN, _REFLEX_DELAY, \
    _HYST_MEMORY, _HYST_STRETCH, _RECRUIT_HILL, _COCONTRACT, _LOAD_DRIFT, _MOMENT_ARM, _SPASM = range(24)
_N_CODES = 24
_N_SLOTS = 8


@dataclasses.dataclass(frozen=True)
class Form:
    """One hidden effect's equations: `code` selects them in the kernel, `params` their values
    (named, in slot order), `n_states` its states (rested value `rested`)."""

    code: int
    params: tuple[tuple[str, float], ...]
    n_states: int = 0
    rested: float = 0.0
    doc: str = ""


FORMS: dict[str, Form] = {
    # our forms, typed again from the docstrings of fesloop/leg/effects/*.py
    "joint_friction": Form(_FRICTION, (("hip_torque", 2.5), ("knee_torque", 1.2),
                                       ("smoothing_velocity", 0.05)),
                           doc="tau_j = -F_j tanh(v_j / v_s), flexion direction"),
    "fatigue": Form(_FATIGUE, (("fatigue_rate", 0.08), ("recovery_time", 30.0), ("floor", 0.3)),
                    n_states=4, rested=1.0,
                    doc="dp/dt = (p_min - p) A k + (1 - p)(1 - A)/T_rec per muscle; torque x p"),
    "fatigue_reserve": Form(_RESERVE, (("fatigue_rate", 0.15), ("recovery_time", 25.0)), n_states=4, rested=1.0,
                            doc="dr/dt = -k min(A, r) + (1 - r)/T_rec per muscle; torque at activation "
                                "min(A, r) (a hard min)"),
    "stretch_reflex": Form(_REFLEX, (("threshold", 1.0), ("gain", 2.0), ("delay", 0.06)), n_states=2,
                           doc="knee muscle m: dr/dt = (G max(0, v_stretch - v_th) - r)/T; "
                               "extensor's r extends, flexor's flexes"),
    "passive_hysteresis": Form(_HYSTERESIS, (("fraction", 0.5), ("smoothing_velocity", 0.05)),
                               doc="tau_j = -f |tau_el,j(theta)| tanh(v_j / v_s)"),
    "recruitment_nonlinearity": Form(_RECRUIT, (("weight", 1.0), ("midpoint", 0.5), ("slope", 8.0)),
                                     doc="u_in = (1 - w) u + w (S(s(u - m)) - S(-s m))/(S(s(1 - m)) "
                                         "- S(-s m)), S logistic"),
    # other functional forms of the same effects
    "friction_stribeck": Form(_STRIBECK, (("hip_coulomb", 1.5), ("knee_coulomb", 0.8),
                                          ("hip_static", 3.0), ("knee_static", 1.6),
                                          ("stribeck_velocity", 0.3), ("sign_velocity", 0.02),
                                          ("hip_viscous", 0.3), ("knee_viscous", 0.15)),
                              doc="tau_j = -(Fc_j + (Fs_j - Fc_j) exp(-(v_j/v_st)^2)) tanh(v_j/eps) "
                                  "- b_j v_j"),
    "fatigue_three_compartment": Form(_FATIGUE_3C, (("fatigue_rate", 0.14), ("recovery_rate", 0.045),
                                                    ("recruit_rate", 100.0), ("release_rate", 100.0)),
                                      n_states=8,
                                      doc="Xia & Frey Law 2008: resting M_R, active M_A, fatigued M_F "
                                          "fractions per muscle, M_R = 1 - M_A - M_F, target = activation "
                                          "A; a recruitment drive C moves units between rest and work: "
                                          "C = L_D (A - M_A) if M_A < A and M_R > A - M_A, L_D M_R if "
                                          "M_A < A otherwise, L_R (A - M_A) if M_A >= A; "
                                          "dM_A/dt = C - F M_A, dM_F/dt = F M_A - R M_F; torque uses M_A "
                                          "for A (full force until the rested pool runs out). "
                                          "L_D = L_R = 100/s: FES recruits units with the pulse, not through "
                                          "a voluntary drive (Xia's 10/s), and Eq. 2 already holds the "
                                          "activation's lag; at 10/s the drive's 0.1 s lag alone is 4.8 of "
                                          "the 5.3 deg held-out gap, an activation error, not fatigue"),
    "fatigue_ding": Form(_DING, (("fatigue_time", 40.0), ("force_rate", 0.06), ("reference_torque", 30.0)),
                         n_states=4, rested=1.0,
                         doc="Ding et al. 2003, its force-scaling factor: dA/dt = (1 - A)/tau_fat "
                             "- alpha tau_m/tau_ref per muscle, tau_m the muscle's own torque (with A): "
                             "fatigue driven by the force made, so a muscle tires more where it is "
                             "strong, and recovery runs all the time; torque x A"),
    "reflex_force_feedback": Form(_REFLEX_FB, (("transport_delay", 0.04), ("threshold", 0.8),
                                               ("gain", 0.08), ("length_gain", 1.0),
                                               ("natural_frequency", 20.0)), n_states=4,
                                  doc="knee muscle m: excitation e = min(1, g max(0, v_stretch(t - D) "
                                      "- v_th)(1 + k_l s_m(t - D))), s_m its normalised length; "
                                      "a critically damped reflex activation "
                                      "A_r'' = w^2 (e - A_r) - 2 w A_r' adds to the muscle's "
                                      "activation: torque = min(A + A_r, 1) f(theta) g(omega)"),
    "hysteresis_dahl": Form(_DAHL, (("fraction", 0.5), ("memory_angle", 0.03)), n_states=2,
                            doc="dz/dt = (v - |v| z)/theta_c (Dahl, rate-independent), "
                                "tau_j = -f (|c1 e^(c2 th)| + |c3 e^(c4 th)| + |c5 + c6 th|) z_j: "
                                "each elastic term's tissue hysteretic on its own"),
    "recruitment_threshold_saturation": Form(_RECRUIT_TS, (("threshold", 0.2), ("saturation", 0.75)),
                                             doc="u_in = clip((u - u_th)/(u_sat - u_th), 0, 1)"),
    # more variants a lab meets: some are the product's families at other parameters (checked
    # against them in tests/test_hidden_legs.py), others other authors' forms
    "friction_asymmetric": Form(_FRICTION_ASYM, (("hip_torque", 1.6), ("knee_torque", 0.9),
                                                 ("extension_ratio", 1.8), ("static_ratio", 2.0),
                                                 ("stribeck_velocity", 0.2), ("smoothing_velocity", 0.05)),
                                doc="tau_j = -F_j (e if v_j < 0 else 1)(1 + (s - 1) exp(-(v_j/v_st)^2)) "
                                    "tanh(v_j/v_s): more friction extending than flexing, a breakaway peak"),
    "fatigue_level_squared": Form(_FATIGUE_SQ, (("fatigue_time", 4.0), ("floor", 0.3), ("recovery_time", 30.0)),
                                  n_states=4, rested=1.0,
                                  doc="dp/dt = -A^2 (p - p_min)/T_fat + (1 - p)/T_rec per muscle (recovery "
                                      "all the time, decline with the square of the activation); torque x p"),
    "reserve_rest_recovery": Form(_RESERVE_REST, (("fatigue_rate", 0.15), ("recovery_time", 20.0)),
                                  n_states=4, rested=1.0,
                                  doc="dr/dt = -k min(A, r) + (1 - r)(1 - A)/T_rec per muscle (a working "
                                      "muscle's units do not recover); torque at activation min(A, r)"),
    "reflex_length_asymmetric": Form(_REFLEX_LEN, (("threshold", 1.0), ("gain", 1.2), ("delay", 0.06),
                                                   ("flexor_gain_ratio", 2.5), ("length_gain", 8.0),
                                                   ("extensor_length_threshold", 1.1),
                                                   ("flexor_length_threshold", 0.1)), n_states=2,
                                     doc="knee extensor: dr/dt = (G max(0, v - v_th) + K max(0, th - th_e) - r)/T, "
                                         "flexor: (G q max(0, -v - v_th) + K max(0, th_f - th) - r)/T: a "
                                         "length threshold as well as a velocity one, stronger hamstrings"),
    "reflex_transport_delay": Form(_REFLEX_DELAY, (("transport_delay", 0.05), ("threshold", 0.8), ("gain", 1.8)),
                                   doc="knee muscle m: torque G max(0, v_stretch(t - D) - v_th) at once: a "
                                       "pure transport delay, no lag"),
    "hysteresis_memory": Form(_HYST_MEMORY, (("fraction", 0.9), ("memory_angle", 0.05)), n_states=2,
                              doc="dz/dt = (v - |v| z)/theta_c, tau_j = -f |tau_el,j(theta)| z_j "
                                  "(Dahl's memory on the elastic torque as a whole)"),
    "hysteresis_stretch_only": Form(_HYST_STRETCH, (("fraction", 1.2), ("smoothing_velocity", 0.05)),
                                    doc="tau_j = -f tau_el,j max(0, tanh(v_j sgn(tau_el,j)/v_s)): extra "
                                        "elastic torque while stretching, none while releasing"),
    "recruitment_hill": Form(_RECRUIT_HILL, (("half_level", 0.4), ("exponent", 3.0)),
                             doc="u_in = (1 + c^n) u^n/(u^n + c^n): a Hill-shaped recruitment curve"),
    # physics in no catalogue: discover should say it cannot explain these, never name a family
    "cocontraction_inhibition": Form(_COCONTRACT, (("inhibition", 1.0),),
                                     doc="reciprocal inhibition: muscle m's activation x max(0, 1 - k A_antagonist)"),
    "load_drift": Form(_LOAD_DRIFT, (("amplitude", 1.5), ("period", 23.0), ("phase", 0.7)),
                       doc="a knee flexion torque L sin(2 pi t/P + phi) over each trial's own time: a "
                           "support or cable whose pull drifts"),
    "moment_arm_change": Form(_MOMENT_ARM, (("flexor_slope", 0.6), ("extensor_slope", 0.5),
                                            ("reference_angle", 0.8)),
                              doc="knee muscles' torque x (1 + k_f (th - th_0)) (flexor), "
                                  "x (1 - k_e (th - th_0)) (extensor), at least 0.2: moment arms that "
                                  "change with the knee angle"),
    "spasm_bursts": Form(_SPASM, (("amplitude", 3.0), ("period", 8.0), ("duration", 1.2)),
                         doc="quadriceps spasms: knee extension torque A sin^2(pi (t - t_k)/d) for "
                             "t_k <= t < t_k + d, t_k = P (k + 0.6 h(k)), h a hash in [0, 1): "
                             "bursts at no input's command"),
}

TRUTHS: dict[str, str] = {
    "none": "none",
    "fatigue": "fatigue",
    "fatigue_reserve": "fatigue_reserve",
    "stretch_reflex": "stretch_reflex",
    "passive_hysteresis": "passive_hysteresis",
    "joint_friction": "joint_friction",
    "recruitment_nonlinearity": "recruitment_nonlinearity",
    "fatigue_three_compartment": "fatigue_reserve",
    "fatigue_ding": "fatigue",
    "reflex_force_feedback": "stretch_reflex",
    "friction_stribeck": "joint_friction",
    "hysteresis_dahl": "passive_hysteresis",
    "recruitment_threshold_saturation": "recruitment_nonlinearity",
    "friction_asymmetric": "joint_friction",
    "fatigue_level_squared": "fatigue",
    "reserve_rest_recovery": "fatigue_reserve",
    "reflex_length_asymmetric": "stretch_reflex",
    "reflex_transport_delay": "stretch_reflex",
    "hysteresis_memory": "passive_hysteresis",
    "hysteresis_stretch_only": "passive_hysteresis",
    "recruitment_hill": "recruitment_nonlinearity",
    "cocontraction_inhibition": "unexplained",
    "load_drift": "unexplained",
    "moment_arm_change": "unexplained",
    "spasm_bursts": "unexplained",
}
"""Truth name -> the candidate effect `discover` should name ("none" for the null truth,
"unexplained" for physics in no catalogue)."""

VARIANTS: dict[str, tuple[str, ...]] = {
    "joint_friction": ("friction_stribeck", "friction_asymmetric"),
    "fatigue": ("fatigue_ding", "fatigue_level_squared"),
    "fatigue_reserve": ("fatigue_three_compartment", "reserve_rest_recovery"),
    "stretch_reflex": ("reflex_force_feedback", "reflex_length_asymmetric", "reflex_transport_delay"),
    "passive_hysteresis": ("hysteresis_dahl", "hysteresis_memory", "hysteresis_stretch_only"),
    "recruitment_nonlinearity": ("recruitment_threshold_saturation", "recruitment_hill"),
}
"""Catalogue effect -> the truths that are other forms of it (every family has at least two)."""

OUT_OF_CATALOGUE = tuple(t for t, name in TRUTHS.items() if name == "unexplained")

PRODUCT_EQUIVALENTS: dict[str, tuple[str, tuple[tuple[str, float], ...]]] = {
    "friction_asymmetric": ("joint_friction", (("hip_torque", 1.6), ("knee_torque", 0.9), ("extension_ratio", 1.8),
                                               ("static_ratio", 2.0), ("stribeck_velocity", 0.2),
                                               ("smoothing_velocity", 0.05))),
    "fatigue_level_squared": ("fatigue", (("fatigue_rate", 0.25), ("floor", 0.3), ("recovery_time", 30.0),
                                          ("activation_exponent", 2.0), ("recovery_gate", 0.0))),
    "reflex_length_asymmetric": ("stretch_reflex", (("threshold", 1.0), ("gain", 1.2), ("delay", 0.06),
                                                    ("flexor_gain_ratio", 2.5), ("length_gain", 8.0),
                                                    ("extensor_length_threshold", 1.1),
                                                    ("flexor_length_threshold", 0.1))),
    "hysteresis_memory": ("passive_hysteresis", (("fraction", 0.9), ("memory_angle", 0.05))),
    "recruitment_threshold_saturation": ("recruitment_nonlinearity", (("weight", 1.0), ("slope", 0.0),
                                                                      ("threshold", 0.2), ("saturation", 0.75))),
}
"""Variant truths that are one of the product's families at other parameter values (written here
again in other words): truth -> (effect, its parameters). tests/test_hidden_legs.py checks they
agree, and so the product's variant parameters."""


def _forms(truth: str | Sequence[str]) -> list[Form]:
    names = [truth] if isinstance(truth, str) else list(truth)
    forms = []
    for name in names:
        if name not in TRUTHS:
            raise KeyError(f"unknown truth {name!r}; known: {', '.join(TRUTHS)}")
        if name != "none":
            forms.append(FORMS[name])
    codes = [f.code for f in forms]
    if len(set(codes)) != len(codes):
        raise ValueError(f"truth {truth!r} names one form twice")
    return forms


def _tables(forms: list[Form]):
    """The kernel's arrays: on (codes,), parameter table (codes, slots), state offsets, x0 tail."""
    on = np.zeros(_N_CODES, dtype=np.int64)
    table = np.zeros((_N_CODES, _N_SLOTS))
    offsets = np.zeros(_N_CODES, dtype=np.int64)
    rested = []
    for form in forms:
        on[form.code] = 1
        table[form.code, :len(form.params)] = [value for _, value in form.params]
        offsets[form.code] = 4 + len(rested)
        rested += [form.rested] * form.n_states
    return on, table, offsets, np.array(rested, dtype=float)


# --- the compiled truth simulator ----------------------------------------------------------------

_jit = numba.njit(cache=True, nogil=True, error_model="numpy")
# the small helpers of `_rates` are inlined: called, numba reference-counts every array argument
# (`_rates` itself is called: inlined at its four RK4 stages it tripled the compile time)
_inline = numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")


@_jit
def _map_levels(on, table, levels):
    """Stimulation levels clipped to [0, 1], then through the truth's recruitment curves."""
    out = np.empty_like(levels)
    for k in range(levels.shape[0]):
        for m in range(levels.shape[1]):
            u = min(max(levels[k, m], 0.0), 1.0)
            if on[_RECRUIT]:
                w, mid, s = table[_RECRUIT, 0], table[_RECRUIT, 1], table[_RECRUIT, 2]
                low = 1.0 / (1.0 + math.exp(s * mid))
                high = 1.0 / (1.0 + math.exp(-s * (1.0 - mid)))
                curve = (1.0 / (1.0 + math.exp(-s * (u - mid))) - low) / (high - low)
                u = (1.0 - w) * u + w * curve
            if on[_RECRUIT_HILL]:
                c, n = table[_RECRUIT_HILL, 0], table[_RECRUIT_HILL, 1]
                un = u ** n
                u = (1.0 + c ** n) * un / (un + c ** n)
            if on[_RECRUIT_TS]:
                u = min(max((u - table[_RECRUIT_TS, 0]) / (table[_RECRUIT_TS, 1] - table[_RECRUIT_TS, 0]),
                            0.0), 1.0)
            out[k, m] = u
    return out


@_jit
def _activation_grid(input_times, levels, delays, omegas, t0, half_step, n_eval):
    """Eq. 2 solved exactly at t0 + j half_step (j < n_eval), each muscle seeing input k's level
    from input_times[k] + its delay (0 before the first input), from A = A' = 0 at t0."""
    out = np.empty((n_eval, levels.shape[1]))
    n_in = input_times.size
    for m in range(levels.shape[1]):
        d, w = delays[m], omegas[m]
        a, r, t = 0.0, 0.0, t0
        k = -1
        while k + 1 < n_in and input_times[k + 1] + d <= t0:
            k += 1
        level = levels[k, m] if k >= 0 else 0.0
        for j in range(n_eval):
            tau = t0 + j * half_step
            while k + 1 < n_in and input_times[k + 1] + d <= tau:
                switch = input_times[k + 1] + d
                if switch > t:
                    a, r = eq.activation_after(a, r, level, w, switch - t)
                    t = switch
                k += 1
                level = levels[k, m]
            if tau > t:
                a, r = eq.activation_after(a, r, level, w, tau - t)
                t = tau
            out[j, m] = a
    return out


@_inline
def _elastic(p, base, angle):
    """Eq. 7 without the viscous term, N m (positive resists flexion)."""
    return (p[base] * math.exp(p[base + 1] * angle) - p[base + 2] * math.exp(p[base + 3] * angle)
            + p[base + 4] + p[base + 5] * angle)


@_inline
def _tissues(p, base, angle):
    """The magnitudes of Eq. 7's elastic terms summed, N m: each exponential is one group of
    tissues (one resisting flexion, one extension), stretched and hysteretic on its own."""
    return (abs(p[base] * math.exp(p[base + 1] * angle)) + abs(p[base + 2] * math.exp(p[base + 3] * angle))
            + abs(p[base + 4] + p[base + 5] * angle))


@_inline
def _delayed(history, n_last, t0, h, tau):
    """history[n] holds a signal at t0 + n h (n <= n_last); its value at tau, linearly
    interpolated, the first value before t0."""
    q = (tau - t0) / h
    if q <= 0.0:
        return history[0]
    i = int(q)
    if i >= n_last:
        return history[n_last]
    f = q - i
    return (1.0 - f) * history[i] + f * history[i + 1]


@_jit
def _rates(p, on, table, so, x, act, row, hip_ext, knee_ext, t, t0, h, knee_angle_hist, knee_velocity_hist,
           n_last, dx):
    """dx/dt of the truth's state [hip, knee, hip velocity, knee velocity, effect states...];
    act[row]: the muscles' activations now."""
    hip, knee, hip_v, knee_v = x[0], x[1], x[2], x[3]
    hip_flexion = 0.0
    knee_flexion = 0.0
    for m in range(4):
        base = P_MUSCLES + m * MUS_COUNT
        on_hip = m < 2
        a = act[row, m]
        if on[_FATIGUE_3C]:  # the active compartment replaces the activation
            a = x[so[_FATIGUE_3C] + m]
        if on[_RESERVE]:
            a = min(a, x[so[_RESERVE] + m])
        if on[_RESERVE_REST]:
            a = min(a, x[so[_RESERVE_REST] + m])
        if on[_COCONTRACT]:
            antagonist = act[row, m + 1] if m % 2 == 0 else act[row, m - 1]
            a *= max(0.0, 1.0 - table[_COCONTRACT, 0] * max(antagonist, 0.0))
        if on[_REFLEX_FB] and m >= 2:
            a = min(a + x[so[_REFLEX_FB] + 2 * (m - 2)], 1.0)
        a = a if a > 0.0 else 0.0
        tau = eq.muscle_torque(a, p[base + MUS_A0], p[base + MUS_A1], p[base + MUS_A2], p[base + MUS_B1],
                               p[base + MUS_B2], hip if on_hip else knee, hip_v if on_hip else knee_v)
        if on[_FATIGUE]:
            tau *= x[so[_FATIGUE] + m]
        if on[_FATIGUE_SQ]:
            tau *= x[so[_FATIGUE_SQ] + m]
        if on[_MOMENT_ARM] and not on_hip:
            lever = knee - table[_MOMENT_ARM, 2]
            arm = 1.0 + table[_MOMENT_ARM, 0] * lever if m == 2 else 1.0 - table[_MOMENT_ARM, 1] * lever
            tau *= max(arm, 0.2)
        if on[_DING]:
            tau *= x[so[_DING] + m]
            dx[so[_DING] + m] = ((1.0 - x[so[_DING] + m]) / table[_DING, 0]
                                 - table[_DING, 1] * tau / table[_DING, 2])
        if m % 2 == 1:
            tau = -tau
        if on_hip:
            hip_flexion += tau
        else:
            knee_flexion += tau
    if on[_FRICTION]:
        vs = table[_FRICTION, 2]
        hip_flexion -= table[_FRICTION, 0] * math.tanh(hip_v / vs)
        knee_flexion -= table[_FRICTION, 1] * math.tanh(knee_v / vs)
    if on[_STRIBECK]:
        for j in range(2):
            v = hip_v if j == 0 else knee_v
            coulomb, static, viscous = table[_STRIBECK, j], table[_STRIBECK, 2 + j], table[_STRIBECK, 6 + j]
            level = coulomb + (static - coulomb) * math.exp(-(v / table[_STRIBECK, 4]) ** 2)
            friction = -level * math.tanh(v / table[_STRIBECK, 5]) - viscous * v
            if j == 0:
                hip_flexion += friction
            else:
                knee_flexion += friction
    if on[_REFLEX]:
        knee_flexion += x[so[_REFLEX] + 1] - x[so[_REFLEX]]
    if on[_FRICTION_ASYM]:
        for j in range(2):
            v = hip_v if j == 0 else knee_v
            level = table[_FRICTION_ASYM, j]
            if v < 0.0:
                level = level * table[_FRICTION_ASYM, 2]
            level = level * (1.0 + (table[_FRICTION_ASYM, 3] - 1.0) * math.exp(-(v / table[_FRICTION_ASYM, 4]) ** 2))
            friction = -level * math.tanh(v / table[_FRICTION_ASYM, 5])
            if j == 0:
                hip_flexion += friction
            else:
                knee_flexion += friction
    if on[_REFLEX_LEN]:
        knee_flexion += x[so[_REFLEX_LEN] + 1] - x[so[_REFLEX_LEN]]
    if on[_REFLEX_DELAY]:
        past_velocity = _delayed(knee_velocity_hist, n_last, t0, h, t - table[_REFLEX_DELAY, 0])
        threshold, gain = table[_REFLEX_DELAY, 1], table[_REFLEX_DELAY, 2]
        # the hamstrings' reflex (stretched by extension) flexes, the quadriceps' extends
        knee_flexion += gain * (max(0.0, -past_velocity - threshold) - max(0.0, past_velocity - threshold))
    if on[_HYST_MEMORY]:
        f = table[_HYST_MEMORY, 0]
        hip_flexion -= f * abs(_elastic(p, P_PASSIVE_HIP, hip)) * x[so[_HYST_MEMORY]]
        knee_flexion -= f * abs(_elastic(p, P_PASSIVE_KNEE, knee)) * x[so[_HYST_MEMORY] + 1]
    if on[_HYST_STRETCH]:
        f, vs = table[_HYST_STRETCH, 0], table[_HYST_STRETCH, 1]
        for j in range(2):
            elastic = _elastic(p, P_PASSIVE_HIP if j == 0 else P_PASSIVE_KNEE, hip if j == 0 else knee)
            v = hip_v if j == 0 else knee_v
            stretching = max(0.0, math.tanh(v * (1.0 if elastic >= 0.0 else -1.0) / vs))
            if j == 0:
                hip_flexion -= f * elastic * stretching
            else:
                knee_flexion -= f * elastic * stretching
    if on[_LOAD_DRIFT]:
        amplitude, period, phase = table[_LOAD_DRIFT, 0], table[_LOAD_DRIFT, 1], table[_LOAD_DRIFT, 2]
        knee_flexion += amplitude * math.sin(2.0 * math.pi * (t - t0) / period + phase)
    if on[_SPASM]:
        amplitude, period, duration = table[_SPASM, 0], table[_SPASM, 1], table[_SPASM, 2]
        k = int(math.floor((t - t0) / period))
        for burst in (k - 1, k):  # a burst may run over into the next period
            if burst < 0:
                continue
            noise = math.sin(12.9898 * burst + 4.1414) * 43758.5453
            onset = period * (burst + 0.6 * (noise - math.floor(noise)))
            into = t - t0 - onset
            if 0.0 <= into < duration:
                knee_flexion -= amplitude * math.sin(math.pi * into / duration) ** 2
    if on[_HYSTERESIS]:
        f, vs = table[_HYSTERESIS, 0], table[_HYSTERESIS, 1]
        hip_flexion -= f * abs(_elastic(p, P_PASSIVE_HIP, hip)) * math.tanh(hip_v / vs)
        knee_flexion -= f * abs(_elastic(p, P_PASSIVE_KNEE, knee)) * math.tanh(knee_v / vs)
    if on[_DAHL]:
        f = table[_DAHL, 0]
        hip_flexion -= f * _tissues(p, P_PASSIVE_HIP, hip) * x[so[_DAHL]]
        knee_flexion -= f * _tissues(p, P_PASSIVE_KNEE, knee) * x[so[_DAHL] + 1]
    hip_passive = eq.passive_torque(p[P_PASSIVE_HIP], p[P_PASSIVE_HIP + 1], p[P_PASSIVE_HIP + 2],
                                    p[P_PASSIVE_HIP + 3], p[P_PASSIVE_HIP + 4], p[P_PASSIVE_HIP + 5],
                                    p[P_PASSIVE_HIP + PAS_VISCOSITY], hip, hip_v)
    knee_passive = eq.passive_torque(p[P_PASSIVE_KNEE], p[P_PASSIVE_KNEE + 1], p[P_PASSIVE_KNEE + 2],
                                     p[P_PASSIVE_KNEE + 3], p[P_PASSIVE_KNEE + 4], p[P_PASSIVE_KNEE + 5],
                                     p[P_PASSIVE_KNEE + PAS_VISCOSITY], knee, knee_v)
    m_t = hip_flexion - hip_passive + hip_ext
    m_s = -knee_flexion + knee_passive + knee_ext
    hip_acc, knee_acc = eq.accelerations(p, hip, knee, hip_v, knee_v, m_t, m_s)
    dx[0], dx[1], dx[2], dx[3] = hip_v, knee_v, hip_acc, knee_acc
    if on[_FATIGUE]:
        rate, recovery, floor = table[_FATIGUE, 0], table[_FATIGUE, 1], table[_FATIGUE, 2]
        o = so[_FATIGUE]
        for m in range(4):
            a = min(max(act[row, m], 0.0), 1.0)
            dx[o + m] = (floor - x[o + m]) * a * rate + (1.0 - x[o + m]) * (1.0 - a) / recovery
    if on[_RESERVE]:
        rate, recovery = table[_RESERVE, 0], table[_RESERVE, 1]
        o = so[_RESERVE]
        for m in range(4):
            a = min(max(act[row, m], 0.0), 1.0)
            dx[o + m] = -rate * min(a, x[o + m]) + (1.0 - x[o + m]) / recovery
    if on[_RESERVE_REST]:
        rate, recovery = table[_RESERVE_REST, 0], table[_RESERVE_REST, 1]
        o = so[_RESERVE_REST]
        for m in range(4):
            a = min(max(act[row, m], 0.0), 1.0)
            dx[o + m] = -rate * min(a, x[o + m]) + (1.0 - x[o + m]) * (1.0 - a) / recovery
    if on[_FATIGUE_SQ]:
        fatigue_time, floor, recovery = table[_FATIGUE_SQ, 0], table[_FATIGUE_SQ, 1], table[_FATIGUE_SQ, 2]
        o = so[_FATIGUE_SQ]
        for m in range(4):
            a = min(max(act[row, m], 0.0), 1.0)
            dx[o + m] = -a * a * (x[o + m] - floor) / fatigue_time + (1.0 - x[o + m]) / recovery
    if on[_REFLEX_LEN]:
        threshold, gain, lag = table[_REFLEX_LEN, 0], table[_REFLEX_LEN, 1], table[_REFLEX_LEN, 2]
        ratio, length_gain = table[_REFLEX_LEN, 3], table[_REFLEX_LEN, 4]
        extensor_at, flexor_at = table[_REFLEX_LEN, 5], table[_REFLEX_LEN, 6]
        o = so[_REFLEX_LEN]
        extensor = gain * max(0.0, knee_v - threshold) + length_gain * max(0.0, knee - extensor_at)
        flexor = ratio * gain * max(0.0, -knee_v - threshold) + length_gain * max(0.0, flexor_at - knee)
        dx[o] = (extensor - x[o]) / lag
        dx[o + 1] = (flexor - x[o + 1]) / lag
    if on[_HYST_MEMORY]:
        theta_c = table[_HYST_MEMORY, 1]
        o = so[_HYST_MEMORY]
        dx[o] = (hip_v - abs(hip_v) * x[o]) / theta_c
        dx[o + 1] = (knee_v - abs(knee_v) * x[o + 1]) / theta_c
    if on[_FATIGUE_3C]:
        f_rate, r_rate = table[_FATIGUE_3C, 0], table[_FATIGUE_3C, 1]
        recruit, release = table[_FATIGUE_3C, 2], table[_FATIGUE_3C, 3]
        o = so[_FATIGUE_3C]
        for m in range(4):
            active, fatigued = x[o + m], x[o + 4 + m]
            resting = 1.0 - active - fatigued
            target = min(max(act[row, m], 0.0), 1.0)
            if active < target:
                drive = recruit * (target - active) if resting > target - active else recruit * resting
            else:
                drive = release * (target - active)
            dx[o + m] = drive - f_rate * active
            dx[o + 4 + m] = f_rate * active - r_rate * fatigued
    if on[_REFLEX]:
        threshold, gain, lag = table[_REFLEX, 0], table[_REFLEX, 1], table[_REFLEX, 2]
        o = so[_REFLEX]
        dx[o] = (gain * max(0.0, knee_v - threshold) - x[o]) / lag
        dx[o + 1] = (gain * max(0.0, -knee_v - threshold) - x[o + 1]) / lag
    if on[_REFLEX_FB]:
        delay, threshold, gain = table[_REFLEX_FB, 0], table[_REFLEX_FB, 1], table[_REFLEX_FB, 2]
        length_gain, w = table[_REFLEX_FB, 3], table[_REFLEX_FB, 4]
        past_angle = _delayed(knee_angle_hist, n_last, t0, h, t - delay)
        past_velocity = _delayed(knee_velocity_hist, n_last, t0, h, t - delay)
        o = so[_REFLEX_FB]
        for j in range(2):  # 0: knee flexor (stretched by extension), 1: knee extensor
            stretch_velocity = -past_velocity if j == 0 else past_velocity
            length = 1.0 - past_angle / (0.5 * math.pi) if j == 0 else past_angle / (0.5 * math.pi)
            length = min(max(length, 0.0), 1.5)
            drive = min(gain * max(0.0, stretch_velocity - threshold) * (1.0 + length_gain * length), 1.0)
            a_r, rate_r = x[o + 2 * j], x[o + 2 * j + 1]
            dx[o + 2 * j] = rate_r
            dx[o + 2 * j + 1] = w * w * (drive - a_r) - 2.0 * w * rate_r
    if on[_DAHL]:
        theta_c = table[_DAHL, 1]
        o = so[_DAHL]
        dx[o] = (hip_v - abs(hip_v) * x[o]) / theta_c
        dx[o + 1] = (knee_v - abs(knee_v) * x[o + 1]) / theta_c


@_jit
def _integrate(p, on, table, so, x0, t0, n_samples, substeps, h, act, torques):
    """RK4 from x0 at t0, `substeps` steps of h per sample; act: activations at t0 + j h/2.
    Returns the states at the samples (n_samples, nx)."""
    nx = x0.size
    out = np.empty((n_samples, nx))
    x = x0.copy()
    stage = np.empty(nx)
    k1, k2, k3, k4 = np.empty(nx), np.empty(nx), np.empty(nx), np.empty(nx)
    n_steps = (n_samples - 1) * substeps
    knee_angle_hist = np.empty(n_steps + 1)
    knee_velocity_hist = np.empty(n_steps + 1)
    knee_angle_hist[0], knee_velocity_hist[0] = x[1], x[3]
    out[0] = x
    for i in range(n_samples - 1):
        hip_ext, knee_ext = torques[i, 0], torques[i, 1]
        for s in range(substeps):
            n = i * substeps + s
            t = t0 + n * h
            _rates(p, on, table, so, x, act, 2 * n, hip_ext, knee_ext, t, t0, h, knee_angle_hist,
                   knee_velocity_hist, n, k1)
            for j in range(nx):
                stage[j] = x[j] + 0.5 * h * k1[j]
            _rates(p, on, table, so, stage, act, 2 * n + 1, hip_ext, knee_ext, t + 0.5 * h, t0, h,
                   knee_angle_hist, knee_velocity_hist, n, k2)
            for j in range(nx):
                stage[j] = x[j] + 0.5 * h * k2[j]
            _rates(p, on, table, so, stage, act, 2 * n + 1, hip_ext, knee_ext, t + 0.5 * h, t0, h,
                   knee_angle_hist, knee_velocity_hist, n, k3)
            for j in range(nx):
                stage[j] = x[j] + h * k3[j]
            _rates(p, on, table, so, stage, act, 2 * n + 2, hip_ext, knee_ext, t + h, t0, h,
                   knee_angle_hist, knee_velocity_hist, n, k4)
            for j in range(nx):
                x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            knee_angle_hist[n + 1], knee_velocity_hist[n + 1] = x[1], x[3]
        out[i + 1] = x
    return out


def simulate_truth(truth: str | Sequence[str], subject: Subject, trial: Trial, *,
                   states: bool = False) -> np.ndarray:
    """The truth leg (`subject`'s base model + the truth's hidden forms) driven by `trial`'s
    inputs from its first sample at rest: noise-free (hip, knee) flexion angles (n, 2), rad.

    states=True: the whole state (n, 4 + effect states): hip, knee (rad), their velocities
    (rad/s), then each form's states in the truth's order (fatigue: fitness per muscle;
    fatigue_reserve and fatigue_ding: r and A per muscle; fatigue_three_compartment: M_A per
    muscle, then M_F; reflexes: extensor, flexor, or for
    reflex_force_feedback (A_r, A_r') of flexor then extensor; hysteresis_dahl: z hip, knee).
    `subject`'s own effects are ignored: the truth's effects are this module's forms.
    """
    time = np.ascontiguousarray(trial.time, dtype=float)
    steps = np.diff(time)
    if not np.allclose(steps, PERIOD, rtol=0, atol=1e-9):
        raise ValueError(f"simulate_truth: trial {trial.name!r} is not sampled every {PERIOD} s")
    forms = _forms(truth)
    on, table, offsets, rested = _tables(forms)
    p = parameter_vector(subject)
    levels = _map_levels(on, table, np.ascontiguousarray(trial.levels, dtype=float))
    delays = np.array([m.delay for m in subject.muscles])
    omegas = np.array([m.natural_frequency for m in subject.muscles])
    n_steps = (time.size - 1) * _SUBSTEPS
    act = _activation_grid(time, levels, delays, omegas, float(time[0]), 0.5 * STEP, 2 * n_steps + 1)
    x0 = np.concatenate([[trial.hip_angle[0], trial.knee_angle[0], trial.hip_velocity0,
                          trial.knee_velocity0], rested])
    out = _integrate(p, on, table, offsets, x0, float(time[0]), time.size, _SUBSTEPS, STEP, act,
                     np.ascontiguousarray(trial.torques, dtype=float))
    return out if states else out[:, :2]


# --- subjects ----------------------------------------------------------------------------------

def default_subject() -> Subject:
    return load_subject(REPO / "subjects" / "default.toml").without_effects()


def _factors(seed: int, mismatch: float, n: int) -> np.ndarray:
    normal = np.clip(np.random.default_rng([seed, 2]).standard_normal(n), -2.5, 2.5)
    return 1.0 + mismatch * normal


def truth_subject(seed: int, mismatch: float = 0.0, viscosity_factor: float = 1.0) -> Subject:
    """The truth's base model: the default subject, with mismatch > 0 its segment masses and
    inertias, its passive c1..c6 and viscosities each scaled by 1 + mismatch N(0, 1) (clipped
    at 2.5 SD), drawn from `seed`; both joints' viscosities times `viscosity_factor` (a subject
    whose damping is off by that factor from the nominal one)."""
    subject = default_subject()
    if viscosity_factor != 1.0:
        subject = dataclasses.replace(subject, passive=dataclasses.replace(subject.passive, **{
            name: dataclasses.replace(subject.passive.joint(name),
                                      viscosity=subject.passive.joint(name).viscosity * viscosity_factor)
            for name in ("hip", "knee")}))
    if mismatch == 0.0:
        return subject
    f = iter(float(x) for x in _factors(seed, mismatch, 18))
    segments = {name: dataclasses.replace(getattr(subject, name), mass=getattr(subject, name).mass * next(f),
                                          inertia=getattr(subject, name).inertia * next(f))
                for name in ("thigh", "shank")}
    joints = {}
    for name in ("hip", "knee"):
        joint = subject.passive.joint(name)
        joints[name] = dataclasses.replace(joint, stiffness=tuple(c * next(f) for c in joint.stiffness),
                                           viscosity=joint.viscosity * next(f))
    return dataclasses.replace(subject, **segments,
                               passive=dataclasses.replace(subject.passive, **joints))


_REST: tuple[float, float] | None = None


def _rest_pose() -> tuple[float, float]:
    """The nominal subject's hanging rest pose (hip, knee), rad: gravity balances Eq. 7."""
    global _REST
    if _REST is None:
        import scipy.optimize

        p = parameter_vector(default_subject())

        def residual(q):
            hip_p = eq.passive_torque(*p[P_PASSIVE_HIP:P_PASSIVE_HIP + 7], q[0], 0.0)
            knee_p = eq.passive_torque(*p[P_PASSIVE_KNEE:P_PASSIVE_KNEE + 7], q[1], 0.0)
            return eq.accelerations(p, q[0], q[1], 0.0, 0.0, -hip_p, knee_p)

        solution = scipy.optimize.fsolve(residual, [0.0, 0.05], xtol=1e-13)
        _REST = (float(solution[0]), float(solution[1]))
    return _REST


# --- the trial sets ----------------------------------------------------------------------------

_MUSCLE = {"hip_flexor": 0, "hip_extensor": 1, "knee_flexor": 2, "knee_extensor": 3}


class _Design:
    """Builds one trial: a start pose and held stimulation bursts, jittered by the seed's rng."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def pose(self, hip: float, knee: float) -> tuple[float, float]:
        jitter = np.clip(self.rng.normal(0.0, 0.03, 2), -0.06, 0.06)
        return hip + jitter[0], knee + jitter[1]

    def level(self, value: float) -> float:
        return float(np.clip(value * (1.0 + np.clip(self.rng.normal(0.0, 0.06), -0.12, 0.12)), 0.05, 0.85))

    def shift(self) -> float:
        return float(np.clip(self.rng.normal(0.0, 0.08), -0.15, 0.15))

    @staticmethod
    def trial(name: str, duration: float, pose: tuple[float, float], bursts=()) -> Trial:
        """bursts: (muscle, t_on, t_off, level); a level holds from sample t_on to t_off."""
        n = int(round(duration / PERIOD)) + 1
        time = np.round(np.arange(n) * PERIOD, 10)
        levels = np.zeros((n, 4))
        for muscle, t_on, t_off, level in bursts:
            held = (time >= t_on - 1e-9) & (time < t_off - 1e-9)
            levels[held, _MUSCLE[muscle]] = level
        return Trial(time=time, hip_angle=np.full(n, pose[0]), knee_angle=np.full(n, pose[1]),
                     levels=levels, torques=np.zeros((n, 2)), name=name)


def _fit_set(d: _Design, rest) -> list[Trial]:
    trials = [d.trial("fit_01_drop", 10.0, d.pose(0.9, 0.3)),  # whole leg into flexion
              d.trial("fit_02_drop", 10.0, d.pose(-0.35, 0.05)),  # into extension
              d.trial("fit_03_drop", 10.0, d.pose(0.6, 1.0)),  # hip and knee flexed
              d.trial("fit_04_knee_drop", 10.0, d.pose(0.05, 1.5))]  # thigh down, shank lifted high
    level = d.level(0.45)  # intermittent hamstrings, 2 s on / 2 s off
    start = 1.0 + d.shift()
    trials.append(d.trial("fit_05_hamstrings", 60.0, rest,
                          [("knee_flexor", start + 4 * k, start + 4 * k + 2, level) for k in range(14)]))
    hamstrings, quadriceps = d.level(0.45), d.level(0.35)  # 2 s hamstrings, 2 s quadriceps, 1 s rest
    start = 1.0 + d.shift()
    bursts = []
    for k in range(11):
        t = start + 5 * k
        bursts += [("knee_flexor", t, t + 2, hamstrings), ("knee_extensor", t + 2, t + 4, quadriceps)]
    trials.append(d.trial("fit_06_alternation", 60.0, rest, bursts))
    # quadriceps staircase against a held hamstring background that flexes the knee
    background = d.level(0.6)
    bursts = [("knee_flexor", 1.0, 39.0, background)]
    t = 4.0 + d.shift()
    for level in (0.1, 0.2, 0.3, 0.45, 0.6, 0.8):
        bursts.append(("knee_extensor", t, t + 3.0, d.level(level)))
        t += 5.5
    trials.append(d.trial("fit_07_quadriceps_staircase", 40.0, rest, bursts))
    bursts = []
    t = 1.0 + d.shift()
    for flexor, extensor in ((0.3, 0.25), (0.5, 0.35), (0.7, 0.45), (0.4, 0.3), (0.6, 0.4)):
        bursts += [("hip_flexor", t, t + 1.5, d.level(flexor)), ("hip_extensor", t + 3.0, t + 4.5, d.level(extensor))]
        t += 5.8
    trials.append(d.trial("fit_08_hip_bursts", 30.0, rest, bursts))
    return trials


def _heldout_set(d: _Design, rest) -> list[Trial]:
    trials = [d.trial("heldout_01_drop", 10.0, d.pose(1.0, 0.7)),
              d.trial("heldout_02_knee_drop", 10.0, d.pose(0.3, 1.25))]
    hamstrings, quadriceps = d.level(0.6), d.level(0.25)  # 1.5 s / 1 s / 1.5 s rest
    start = 1.0 + d.shift()
    bursts = []
    for k in range(12):
        t = start + 4 * k
        bursts += [("knee_flexor", t, t + 1.5, hamstrings), ("knee_extensor", t + 1.5, t + 2.5, quadriceps)]
    trials.append(d.trial("heldout_03_alternation", 50.0, rest, bursts))
    bursts = []
    t = 1.0 + d.shift()
    for level in (0.15, 0.25, 0.35, 0.5, 0.65, 0.8):
        bursts.append(("knee_flexor", t, t + 3.0, d.level(level)))
        t += 6.0
    trials.append(d.trial("heldout_04_hamstring_staircase", 40.0, rest, bursts))
    # mixed bursts on all four muscles: seeded order, levels, durations, gaps
    bursts = []
    t = 1.0
    muscles = list(_MUSCLE)
    while t < 36.0:
        muscle = muscles[int(d.rng.integers(4))]
        high = 0.65 if muscle != "knee_extensor" else 0.4
        duration = float(d.rng.uniform(0.8, 2.0))
        bursts.append((muscle, t, t + duration, float(d.rng.uniform(0.2, high))))
        t += duration + float(d.rng.uniform(0.5, 1.5))
    trials.append(d.trial("heldout_05_mixed_bursts", 40.0, rest, bursts))
    return trials


def trial_designs(seed: int) -> tuple[list[Trial], list[Trial]]:
    """The fit set and the held-out set for `seed`: inputs, time grids and start poses (every
    angle sample holds the start pose; simulate them to get angles)."""
    design = _Design(np.random.default_rng([seed, 1]))
    rest = _rest_pose()
    return _fit_set(design, rest), _heldout_set(design, rest)


# --- trajectories, gaps, files ------------------------------------------------------------------

def truth_angles(truth: str | Sequence[str], seed: int, mismatch: float = 0.0, viscosity_factor: float = 1.0):
    """Noise-free truth angles (n, 2) rad for every trial of both sets: (fit, heldout) lists,
    with the designs: returns (fit_designs, heldout_designs, fit_angles, heldout_angles)."""
    subject = truth_subject(seed, mismatch, viscosity_factor)
    fit, heldout = trial_designs(seed)
    return (fit, heldout, [simulate_truth(truth, subject, t) for t in fit],
            [simulate_truth(truth, subject, t) for t in heldout])


def simulated_angles(subject: Subject, trials: Sequence[Trial]) -> list[np.ndarray]:
    """`subject` on `trials` by `fesloop.leg.simulate`: (n, 2) hip, knee angles per trial, rad."""
    out = []
    for trial in trials:
        result = simulate(subject, trial)
        out.append(np.column_stack([result.hip_angle, result.knee_angle]))
    return out


def nominal_angles(trials: Sequence[Trial]) -> list[np.ndarray]:
    """The nominal model (default subject, no effects) on `trials`, by `fesloop.leg.simulate`."""
    return simulated_angles(default_subject(), trials)


def model_gap_deg(subject: Subject, trials: Sequence[Trial]) -> float:
    """RMS gap, deg, hip and knee pooled, between `subject` simulated on `trials` and their
    measured angles."""
    measured = [np.column_stack([t.hip_angle, t.knee_angle]) for t in trials]
    return rms_gap_deg(simulated_angles(subject, trials), measured)


def rms_gap_deg(a: Sequence[np.ndarray], b: Sequence[np.ndarray]) -> float:
    """RMS angle difference over all samples of all trials, hip and knee pooled, deg."""
    squares = sum(float(np.sum((x - y) ** 2)) for x, y in zip(a, b))
    count = sum(x.size for x in a)
    return math.degrees(math.sqrt(squares / count))


def nominal_gaps(truth: str | Sequence[str], seed: int, mismatch: float = 0.0,
                 viscosity_factor: float = 1.0) -> tuple[float, float]:
    """Noise-free RMS gap (deg) between the truth and the nominal model: (fit set, held-out set)."""
    fit, heldout, fit_truth, heldout_truth = truth_angles(truth, seed, mismatch, viscosity_factor)
    return (rms_gap_deg(fit_truth, nominal_angles(fit)), rms_gap_deg(heldout_truth, nominal_angles(heldout)))


def make_trials(truth: str | Sequence[str], seed: int, directory: Path, *, mismatch: float = 0.0,
                noise_deg: float = 0.5, viscosity_factor: float = 1.0) -> tuple[list[Path], list[Path]]:
    """Simulate the truth leg (default subject + the hidden effect(s); a sequence = several
    effects at once) on the fit set and the held-out set, add Gaussian goniometer noise
    (noise_deg SD, deg, independent per angle sample), write the CSVs into directory and return
    (fit_paths, heldout_paths). mismatch > 0 scales the truth's segment masses and inertias and
    its passive c1..c6 and viscosities by 1 + mismatch N(0, 1) each (see `truth_subject`).
    The same (truth, seed, mismatch, noise_deg) always writes the same files."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    fit, heldout, fit_truth, heldout_truth = truth_angles(truth, seed, mismatch, viscosity_factor)
    noise = np.random.default_rng([seed, 3])
    sd = math.radians(noise_deg)
    paths: tuple[list[Path], list[Path]] = ([], [])
    for out, designs, angles in ((paths[0], fit, fit_truth), (paths[1], heldout, heldout_truth)):
        for design, clean in zip(designs, angles):
            measured = clean + sd * noise.standard_normal(clean.shape)
            trial = dataclasses.replace(design, hip_angle=measured[:, 0], knee_angle=measured[:, 1])
            out.append(write_trial(trial, directory / f"{design.name}.csv"))
    return paths


def gap_report(seeds: Sequence[int] = (0, 1, 2), mismatch: float = 0.0) -> str:
    """A table of every truth's noise-free RMS gap (deg) to the nominal model, per seed."""
    lines = [f"noise-free RMS gap to the nominal model, deg (hip and knee pooled), mismatch {mismatch}",
             f"{'truth':34s} {'names':26s} " + "  ".join(f"seed {s}: fit / held-out" for s in seeds)]
    for truth, name in TRUTHS.items():
        gaps = [nominal_gaps(truth, s, mismatch) for s in seeds]
        lines.append(f"{truth:34s} {name:26s} " + "  ".join(f"{f:8.2f} / {h:8.2f}      " for f, h in gaps))
    return "\n".join(lines)


if __name__ == "__main__":
    import sys
    import time as _time

    started = _time.perf_counter()
    print(gap_report(mismatch=float(sys.argv[1]) if len(sys.argv) > 1 else 0.0))
    print(f"({_time.perf_counter() - started:.1f} s)")
