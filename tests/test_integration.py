"""The integrator: exact activation dynamics under delayed, held stimulation (Eq. 2), the RK4
mechanics against an independent DOP853 reference, and the three ways to run a leg (simulate,
simulate_batch, LegSimulator) agreeing with each other.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import model_md
from fesloop.leg import (DEFAULT_MAX_STEP, EffectConfig, LegSimulator, PassiveJoint, initial_state, simulate,
                         simulate_batch)
from reference import reference_simulation

PERIOD = 0.01  # s, the trials' sample period


def _grid(duration, period=PERIOD):
    return np.round(np.arange(0.0, duration + 0.5 * period, period), 12)


# --- 3. activation dynamics ----------------------------------------------------------------------

def _exact_activation(time, steps, omega, delay):
    """A(t), A'(t) for a held staircase by superposition of delayed unit-step responses:
    A(t) = sum_j (u_j - u_{j-1}) S(t - t_j - d), S(tau) = 1 - (1 + w tau) e^(-w tau), tau > 0."""
    value = np.zeros(time.size)
    rate = np.zeros(time.size)
    previous = 0.0
    for t_on, level in steps:
        s, r = model_md.step_response(omega, time - t_on - delay)
        value += (level - previous) * s
        rate += (level - previous) * r
        previous = level
    return value, rate


def test_activation_follows_the_delayed_step_response_exactly(default_subject):
    """Level 1 from t = 0; the delay 0.0237 s is not a multiple of the 10 ms sample period, so
    the switch falls inside an integration step: the activation must still be exact."""
    delay, omega = 0.0237, 9.4
    s = model_md.with_muscles(default_subject, knee_extensor={"delay": delay, "natural_frequency": omega})
    time = _grid(1.0)
    levels = np.zeros((time.size, 4))
    levels[:, 3] = 1.0
    result = simulate(s, model_md.make_trial(time, knee0=0.5, levels=levels))
    activation = result.activation[:, 3]
    tau = time - delay
    expected = np.where(tau > 0, 1.0 - (1.0 + omega * tau) * np.exp(-omega * tau), 0.0)
    np.testing.assert_allclose(activation, expected, rtol=0, atol=1e-6)
    assert np.max(np.abs(activation - expected)) < 1e-12  # exact, not merely accurate
    assert np.all(activation[time < delay] == 0.0)
    np.testing.assert_array_equal(result.activation[:, :3], 0.0)  # the others stay off
    # a switch at the next sample (0.03 s) instead would be off by far more than the tolerance
    late = np.where(time - 0.03 > 0, 1.0 - (1.0 + omega * (time - 0.03)) * np.exp(-omega * (time - 0.03)), 0.0)
    assert np.max(np.abs(activation - late)) > 1e-2


def test_activation_step_down_is_exact(default_subject):
    delay, omega = 0.0237, 9.4
    s = model_md.with_muscles(default_subject, knee_flexor={"delay": delay, "natural_frequency": omega})
    time = _grid(1.5)
    steps = [(0.0, 1.0), (0.4, 0.0)]
    levels = np.zeros((time.size, 4))
    levels[:, 2] = model_md.staircase(time, steps)
    result = simulate(s, model_md.make_trial(time, knee0=0.5, levels=levels))
    expected, expected_rate = _exact_activation(time, steps, omega, delay)
    np.testing.assert_allclose(result.activation[:, 2], expected, rtol=0, atol=1e-6)
    np.testing.assert_allclose(result["activation_rate_knee_flexor"], expected_rate, rtol=0, atol=1e-6)
    # it rises, then after the (delayed) step down it decays towards 0
    after = time > 0.4 + delay + 0.2
    assert np.all(np.diff(result.activation[after, 2]) < 0)


def test_a_staircase_on_every_muscle_with_its_own_delay_is_exact(default_subject):
    delays = {"hip_flexor": 0.0237, "hip_extensor": 0.0411, "knee_flexor": 0.0, "knee_extensor": 0.05}
    omegas = {"hip_flexor": 6.0, "hip_extensor": 9.4, "knee_flexor": 12.5, "knee_extensor": 18.0}
    s = model_md.with_muscles(default_subject, **{m: {"delay": delays[m], "natural_frequency": omegas[m]}
                                                  for m in model_md.MUSCLES})
    time = _grid(2.0)
    staircases = {
        "hip_flexor": [(0.0, 0.2), (0.3, 0.7), (0.55, 0.4), (0.81, 1.0), (1.2, 0.0)],
        "hip_extensor": [(0.13, 0.5), (0.14, 0.1), (0.9, 0.9), (1.37, 0.25)],
        "knee_flexor": [(0.05, 1.0), (0.62, 0.3), (0.63, 0.8), (1.5, 0.0)],
        "knee_extensor": [(0.2, 0.35), (0.71, 0.0), (1.02, 0.6), (1.7, 0.61)],
    }
    levels = np.column_stack([model_md.staircase(time, staircases[m]) for m in model_md.MUSCLES])
    result = simulate(s, model_md.make_trial(time, hip0=0.2, knee0=0.6, levels=levels))
    for index, muscle in enumerate(model_md.MUSCLES):
        expected, expected_rate = _exact_activation(time, staircases[muscle], omegas[muscle], delays[muscle])
        np.testing.assert_allclose(result.activation[:, index], expected, rtol=0, atol=1e-6, err_msg=muscle)
        np.testing.assert_allclose(result[f"activation_rate_{muscle}"], expected_rate, rtol=0, atol=1e-6,
                                   err_msg=muscle)


# --- 5. RK4 against DOP853 ---------------------------------------------------------------------

def _stimulated_trial(duration=10.0, period=0.02, seed=0):
    """All four muscles switching at various times, with external torque pulses."""
    time = _grid(duration, period)
    levels = np.column_stack([
        model_md.staircase(time, [(0.5, 0.5), (1.7, 0.0), (5.1, 0.35), (6.3, 0.0), (8.6, 0.6), (9.3, 0.0)]),
        model_md.staircase(time, [(2.2, 0.6), (3.3, 0.0), (7.0, 0.4), (7.9, 0.0)]),
        model_md.staircase(time, [(1.0, 0.7), (2.0, 0.2), (2.6, 0.0), (6.6, 0.9), (7.4, 0.0)]),
        model_md.staircase(time, [(0.0, 0.3), (0.4, 0.8), (1.2, 0.0), (3.6, 0.6), (4.9, 0.1), (5.8, 0.0),
                                  (8.0, 0.7), (8.8, 0.0)]),
    ])
    torques = np.column_stack([model_md.staircase(time, [(4.0, 4.0), (4.3, 0.0)]),
                               model_md.staircase(time, [(9.5, -3.0), (9.7, 0.0)])])
    return model_md.make_trial(time, hip0=0.1, knee0=0.3, levels=levels, torques=torques, name="stimulated")


def test_rk4_matches_dop853_on_a_stimulated_10s_trial(default_subject):
    s = model_md.with_muscles(default_subject,
                              hip_flexor={"delay": 0.0237}, hip_extensor={"delay": 0.041},
                              knee_flexor={"delay": 0.0312}, knee_extensor={"delay": 0.025})
    trial = _stimulated_trial()
    result = simulate(s, trial)  # the default max step
    reference = reference_simulation(s, trial, rtol=1e-10)
    # it moves over tens of degrees at both joints
    assert np.degrees(np.ptp(result.hip_angle)) > 20 and np.degrees(np.ptp(result.knee_angle)) > 20
    error = np.max(np.abs(result.states[:, :2] - reference[:, :2]))
    assert error < 1e-4, f"max angle error {error:.3g} rad at max_step={DEFAULT_MAX_STEP}"
    np.testing.assert_allclose(result.activation, reference[:, 4:8], rtol=0, atol=1e-8)


# --- 6. the batch, the stepper ---------------------------------------------------------------------

def _variants(subject, n):
    """n different parameter sets: segment masses, passive viscosity, muscle strength, delay."""
    out = []
    for i in range(n):
        thigh = dataclasses.replace(subject.thigh, mass=subject.thigh.mass * (0.8 + 0.1 * i))
        knee = PassiveJoint(subject.passive.knee.stiffness, subject.passive.knee.viscosity * (1 + 0.5 * i))
        variant = dataclasses.replace(subject, thigh=thigh, passive=dataclasses.replace(subject.passive, knee=knee))
        a0, a1, a2 = variant.muscles.knee_extensor.torque_angle
        variant = model_md.with_muscles(variant, knee_extensor={"torque_angle": (a0 * (1 + 0.2 * i), a1, a2),
                                                                "delay": 0.02 + 0.0071 * i})
        out.append(variant)
    return out


def test_batch_of_parameter_sets_equals_single_runs(default_subject):
    trial = _stimulated_trial(duration=2.0)
    subjects = _variants(default_subject, 5)
    batch = simulate_batch(subjects, trial)
    assert batch.shape[0] == 5
    for i, subject in enumerate(subjects):
        np.testing.assert_allclose(batch[i], simulate(subject, trial).states, rtol=0, atol=1e-12)
    assert np.max(np.abs(batch[0, :, :2] - batch[-1, :, :2])) > 1e-2  # the members differ


def test_batch_with_effects_of_different_parameters_equals_single_runs(default_subject):
    trial = _stimulated_trial(duration=2.0)
    subjects = [default_subject.with_effect(EffectConfig("joint_friction", (("hip_torque", 0.2 * i),
                                                                            ("knee_torque", 0.1 * i),
                                                                            ("smoothing_velocity", 0.05))))
                .with_effect(EffectConfig("fatigue", (("fatigue_rate", 0.2 * i), ("recovery_time", 30.0),
                                                      ("floor", 0.3))))
                for i in range(4)]
    batch = simulate_batch(subjects, trial)
    for i, subject in enumerate(subjects):
        np.testing.assert_allclose(batch[i], simulate(subject, trial).states, rtol=0, atol=1e-12)


def test_batch_of_trials_equals_single_runs(default_subject):
    base = _stimulated_trial(duration=2.0)
    trials = []
    for i in range(4):
        trials.append(dataclasses.replace(base, levels=np.roll(base.levels, i, axis=1) * (1 - 0.1 * i),
                                          torques=base.torques * i,
                                          hip_angle=base.hip_angle + 0.05 * i, knee_angle=base.knee_angle + 0.1 * i,
                                          knee_velocity0=-0.2 * i, name=f"trial{i}"))
    batch = simulate_batch(default_subject, trials)
    assert batch.shape[0] == 4
    for i, trial in enumerate(trials):
        np.testing.assert_allclose(batch[i], simulate(default_subject, trial).states, rtol=0, atol=1e-12)


def test_batch_rejects_mismatched_grids(default_subject):
    a = _stimulated_trial(duration=1.0)
    b = _stimulated_trial(duration=1.2)
    with pytest.raises(ValueError, match="time grid"):
        simulate_batch(default_subject, [a, b])


def test_leg_simulator_tick_by_tick_equals_simulate(default_subject):
    """Delays longer than a tick (and not multiples of it), so the stepper must remember past
    inputs; external torques held the same way."""
    s = model_md.with_muscles(default_subject,
                              hip_flexor={"delay": 0.0237}, hip_extensor={"delay": 0.047},
                              knee_flexor={"delay": 0.0}, knee_extensor={"delay": 0.0333})
    s = s.with_effect(EffectConfig("fatigue", (("fatigue_rate", 0.3), ("recovery_time", 10.0), ("floor", 0.3))))
    trial = _stimulated_trial(duration=3.0, period=0.01)
    reference = simulate(s, trial)
    leg = LegSimulator(s, initial_state(s, hip_angle=float(trial.hip_angle[0]),
                                        knee_angle=float(trial.knee_angle[0])))
    states = [leg.state_vector]
    for k in range(trial.time.size - 1):
        leg.advance(trial.levels[k], float(trial.time[k + 1] - trial.time[k]), torques=trial.torques[k])
        states.append(leg.state_vector)
    states = np.array(states)
    assert leg.time == pytest.approx(trial.time[-1], abs=1e-9)
    np.testing.assert_allclose(states, reference.states, rtol=0, atol=1e-10)
    assert np.ptp(states[:, 1]) > 0.3


def test_levels_given_late_within_the_shortest_delay_give_the_same_leg_bit_for_bit(default_subject):
    """A lockstep plant advances before the newest ticks' levels are known (fesloop.nodes.steps):
    given later, but before any muscle sees them, they must change nothing at all. Delays not
    multiples of the tick, the shortest 23.7 ms: each tick's level may come two ticks late. With
    an effect whose state the levels drive, and levels that change every tick."""
    s = model_md.with_muscles(default_subject,
                              hip_flexor={"delay": 0.0237}, hip_extensor={"delay": 0.047},
                              knee_flexor={"delay": 0.031}, knee_extensor={"delay": 0.0333})
    s = s.with_effect(EffectConfig("fatigue", (("fatigue_rate", 0.3), ("recovery_time", 10.0), ("floor", 0.3))))
    period, late_ticks, ticks = 0.01, 2, 300
    levels = np.random.default_rng(7).uniform(0.0, 1.0, (ticks, 4))
    start = initial_state(s, hip_angle=0.3, knee_angle=0.2)
    in_time, late = LegSimulator(s, start), LegSimulator(s, start)
    times, expected, got = [], [], []
    for k in range(ticks):
        times.append(late.time)
        in_time.hold(in_time.time, levels[k])
        expected.append(in_time.advance_held(period).to_vector())
        if k >= late_ticks:  # tick k - 2's levels only now, after ticks k - 1 and k began
            late.hold(times[k - late_ticks], levels[k - late_ticks])
        got.append(late.advance_held(period).to_vector())
    # the levels a muscle sees 23.7 ms on: every tick's levels moved the leg
    assert np.ptp(np.array(expected)[:, 1]) > 0.1
    np.testing.assert_array_equal(np.array(got)[:-late_ticks], np.array(expected)[:-late_ticks])
    # levels from 29 ms ago: the hip flexor (23.7 ms) would have seen them already
    with pytest.raises(ValueError, match="come too late"):
        late.hold(times[ticks - late_ticks - 1] + 0.001, levels[0])
    # and levels go in time order
    with pytest.raises(ValueError, match="not after the last input"):
        late.hold(times[ticks - late_ticks - 1], levels[0])


def test_trial_csv_columns_reach_the_inputs_they_name(tmp_path):
    """Columns in any order; levels in MUSCLES order, torques as (hip flexion, knee extension),
    velocities from the first row only, missing inputs 0."""
    from fesloop.leg import read_trial

    path = tmp_path / "shuffled.csv"
    path.write_text("knee_torque_ext,u_knee_extensor,time,knee_angle,u_hip_flexor,hip_angle,knee_velocity\n"
                    "-2.0,0.4,0.0,0.5,0.1,0.2,-1.5\n"
                    "-3.0,0.6,0.01,0.6,0.2,0.3,7.0\n", encoding="utf-8")
    trial = read_trial(path)
    np.testing.assert_array_equal(trial.time, [0.0, 0.01])
    np.testing.assert_array_equal(trial.hip_angle, [0.2, 0.3])
    np.testing.assert_array_equal(trial.knee_angle, [0.5, 0.6])
    np.testing.assert_array_equal(trial.levels, [[0.1, 0.0, 0.0, 0.4], [0.2, 0.0, 0.0, 0.6]])
    np.testing.assert_array_equal(trial.torques, [[0.0, -2.0], [0.0, -3.0]])
    assert (trial.hip_velocity0, trial.knee_velocity0) == (0.0, -1.5)
