"""The simulated leg against physics and docs/MODEL.md, never against numbers it produced itself.

Energy conservation (gravity only), the two small-oscillation eigenfrequencies of the linearised
Eq. 5, the signs of Eq. 6 (each muscle and each external torque moves its joint the right way),
the whole model against docs/MODEL.md typed again in numpy (`model_md`) and integrated by DOP853,
and the effects (joint friction, fatigue) switched on from a subject file.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from scipy.integrate import solve_ivp

import model_md
from fesloop.leg import PassiveJoint, load_subject, simulate, state_names


def _hanging_energy(s):
    """Potential energy of the leg hanging straight down at rest, J (the minimum)."""
    return -s.gravity * (s.thigh.mass * s.thigh.com + s.shank.mass * (s.thigh.length + s.shank.com))


def _energy(s, result):
    return model_md.mechanical_energy(s, result.hip_angle, result.knee_angle, result["hip_velocity"],
                                      result["knee_velocity"])


# --- 1. energy ---------------------------------------------------------------------------------

def test_gravity_only_leg_conserves_mechanical_energy(default_subject):
    """No passive stiffness, no viscosity, no stimulation: a double pendulum. Its energy, from
    the segment kinematics (centre-of-mass velocities, J about the centre of mass, gravity
    along -Y, shank angle phi = hip - knee), stays constant to 1e-6 of the swing energy."""
    s = model_md.gravity_only(default_subject)
    time = np.arange(0.0, 5.0 + 1e-9, 0.005)
    result = simulate(s, model_md.make_trial(time, hip0=0.4, knee0=0.6))
    # it really swings (chaotically), both joints through tens of degrees
    assert np.ptp(result.hip_angle) > 0.5 and np.ptp(result.knee_angle) > 0.5
    energy = _energy(s, result)
    swing = energy[0] - _hanging_energy(s)
    assert swing > 1.0  # J
    drift = np.max(np.abs(energy - energy[0])) / swing
    assert drift < 1e-6, f"relative energy drift {drift:.3g} over 5 s"
    # the kinetic energy is not trivially zero: the energy moves between its two forms
    kinetic = energy - (model_md.mechanical_energy(s, result.hip_angle, result.knee_angle, 0 * energy,
                                                   0 * energy))
    assert kinetic.max() > 0.5 * swing


# --- 2. small oscillations --------------------------------------------------------------------

def _zero_crossing_period(time, signal):
    """Mean period from linearly interpolated upward and downward zero crossings."""
    sign = np.signbit(signal)
    index = np.nonzero(sign[1:] != sign[:-1])[0]
    t0, t1 = time[index], time[index + 1]
    y0, y1 = signal[index], signal[index + 1]
    crossings = t0 - y0 * (t1 - t0) / (y1 - y0)
    assert crossings.size >= 11, "too few cycles to measure a period"
    return 2.0 * (crossings[-1] - crossings[0]) / (crossings.size - 1)


STIFF_HIP = PassiveJoint(stiffness=(1.5, 2.0, 1.5, -5.0, 0.0, 2.0), viscosity=0.0)
STIFF_KNEE = PassiveJoint(stiffness=(1.0, 2.5, 1.0, -15.0, 0.0, 1.0), viscosity=0.0)


@pytest.mark.parametrize("passive", ["gravity-only", "stiffness-c1-equals-c3"])
def test_small_oscillations_have_the_eigenfrequencies_of_linearised_eq5(default_subject, passive):
    """Linearised about hanging (Eq. 5 at q = 0, with Eq. 7's slope c1 c2 - c3 c4 + c6 when the
    stiffness is on; c1 = c3 and c5 = 0 keep the equilibrium at 0): K v = w^2 M v. Excited
    along one eigenvector with 1e-4 rad, the leg oscillates at that mode's frequency only."""
    s = model_md.gravity_only(default_subject)
    k_hip = k_knee = 0.0
    if passive != "gravity-only":
        s = dataclasses.replace(s, passive=dataclasses.replace(s.passive, hip=STIFF_HIP, knee=STIFF_KNEE))
        c = STIFF_HIP.stiffness
        k_hip = c[0] * c[1] - c[2] * c[3] + c[5]
        c = STIFF_KNEE.stiffness
        k_knee = c[0] * c[1] - c[2] * c[3] + c[5]
    mass, stiffness = model_md.linearised(s, k_hip, k_knee)
    omega_squared, vectors = scipy.linalg.eigh(stiffness, mass)
    assert np.all(omega_squared > 0)
    frequencies = np.sqrt(omega_squared) / (2 * np.pi)
    assert frequencies[1] > 1.5 * frequencies[0]  # two distinct modes
    for mode in range(2):
        v = vectors[:, mode] / np.max(np.abs(vectors[:, mode]))
        q0 = 1e-4 * v
        cycles = 12
        duration = cycles / frequencies[mode]
        time = np.arange(0.0, duration + 1e-9, 1e-3)
        result = simulate(s, model_md.make_trial(time, hip0=q0[0], knee0=q0[1]))
        q = np.column_stack([result.hip_angle, result.knee_angle])
        big = int(np.argmax(np.abs(v)))
        period = _zero_crossing_period(time, q[:, big])
        measured = 1.0 / period
        error = abs(measured - frequencies[mode]) / frequencies[mode]
        assert error < 5e-3, f"mode {mode}: {measured:.5f} Hz simulated, {frequencies[mode]:.5f} Hz linearised"
        # the other mode stays unexcited: q(t) stays along v
        across = q @ np.array([-v[1], v[0]]) / np.hypot(*v)
        assert np.max(np.abs(across)) < 1e-2 * 1e-4


# --- 4. Eq. 6 signs ------------------------------------------------------------------------------

def _rest_pose(subject):
    """The hanging equilibrium of `subject` with its passive torques: Eq. 5 at rest gives
    M_T = g1, M_S = g2, and Eq. 6 with no muscle M_T = -tau_H,p, M_S = tau_K,p."""
    def residual(q):
        _, _, _, _, g1, g2 = model_md.eq5_terms(subject, q[0], q[1])
        return [g1 + model_md.eq7(subject.passive.hip, q[0], 0.0),
                g2 - model_md.eq7(subject.passive.knee, q[1], 0.0)]

    q, info, found, message = scipy.optimize.fsolve(residual, [0.0, 0.0], xtol=1e-14, full_output=True)
    assert found == 1, message
    return float(q[0]), float(q[1])


@pytest.fixture(scope="module")
def rest_pose(default_subject):
    return _rest_pose(default_subject)


LONE_MUSCLE = [
    # muscle index, joint ("hip"/"knee"), direction of the flexion angle's change
    (0, "hip", +1),   # hip flexor flexes the hip
    (1, "hip", -1),   # hip extensor extends it
    (2, "knee", +1),  # knee flexor flexes the knee
    (3, "knee", -1),  # knee extensor extends it: the knee angle decreases
]


@pytest.mark.parametrize("muscle, joint, direction", LONE_MUSCLE,
                         ids=["hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor"])
def test_a_lone_stimulated_muscle_moves_its_joint_its_way(default_subject, rest_pose, muscle, joint,
                                                          direction):
    hip0, knee0 = rest_pose
    time = np.round(np.arange(0.0, 0.4 + 1e-9, 0.005), 10)
    levels = np.zeros((time.size, 4))
    levels[:, muscle] = 0.3
    moved = simulate(default_subject, model_md.make_trial(time, hip0, knee0, levels=levels))
    still = simulate(default_subject, model_md.make_trial(time, hip0, knee0))
    angle = moved.hip_angle if joint == "hip" else moved.knee_angle
    rest = still.hip_angle if joint == "hip" else still.knee_angle
    assert np.max(np.abs(still.states[:, :4] - still.states[0, :4])) < 1e-9  # at rest, it stays
    change = direction * (angle - rest)
    assert change[-1] > 0.02, f"{joint} moved {angle[-1] - angle[0]:+.4f} rad"
    # before the activation (delayed, second order) has built up nothing happens, then the
    # joint moves only in the muscle's direction
    assert np.all(change >= -1e-9)
    # The torque acts at the muscle's own joint: the other joint moves too (the segments are
    # coupled), and Eq. 5 fixes in which ratio. Just after the onset, from rest, the motion is
    # M^-1 e times the same time profile: a torque at the knee alone gives hip/knee = M12/M11
    # (row 1 of Eq. 5 with M_T = 0), one at the hip alone hip/knee = M22/M12 (row 2, M_S = 0).
    m11, m12, m22, *_ = model_md.eq5_terms(default_subject, hip0, knee0)
    ratio = m22 / m12 if joint == "hip" else m12 / m11
    delay = getattr(default_subject.muscles, model_md.MUSCLES[muscle]).delay
    early = int(np.searchsorted(time, delay + 0.02))
    d_hip = moved.hip_angle[early] - still.hip_angle[early]
    d_knee = moved.knee_angle[early] - still.knee_angle[early]
    assert abs(d_knee) > 1e-7
    assert d_hip / d_knee == pytest.approx(ratio, rel=1e-2)


@pytest.mark.parametrize("column, joint, direction", [(0, "hip", +1), (1, "knee", -1)],
                         ids=["hip_torque_ext-flexes-hip", "knee_torque_ext-extends-knee"])
def test_positive_external_torques_flex_the_hip_and_extend_the_knee(default_subject, rest_pose, column,
                                                                     joint, direction):
    hip0, knee0 = rest_pose
    time = np.linspace(0.0, 0.3, 31)
    torques = np.zeros((time.size, 2))
    torques[:, column] = 5.0  # N m
    result = simulate(default_subject, model_md.make_trial(time, hip0, knee0, torques=torques))
    angle = result.hip_angle if joint == "hip" else result.knee_angle
    change = direction * (angle - angle[0])
    assert change[-1] > 0.005
    assert np.all(change >= -1e-12)
    # the external torque acts without a delay: the joint accelerates from the first step
    assert change[1] > 0.0


# --- the whole model against docs/MODEL.md typed again ---------------------------------------------

def _independent_simulation(s, trial, rtol=1e-11, atol=1e-13):
    """docs/MODEL.md Eq. 1-7 (`model_md`, numpy) integrated by DOP853 piecewise between every
    instant at which a held input or a delayed level switches."""
    delays = np.array([getattr(s.muscles, m).delay for m in model_md.MUSCLES])
    times = trial.time
    switches = set(times.tolist())
    for d in delays:
        switches.update((times + d).tolist())
    switches = np.array(sorted(t for t in switches if times[0] <= t <= times[-1]))
    x = np.zeros(12)
    x[0], x[1] = trial.hip_angle[0], trial.knee_angle[0]
    x[2], x[3] = trial.hip_velocity0, trial.knee_velocity0
    out = np.empty((times.size, 12))
    out[0] = x
    next_out = 1
    for t_a, t_b in zip(switches[:-1], switches[1:]):
        mid = 0.5 * (t_a + t_b)
        levels = np.zeros(4)
        for m in range(4):
            k = np.searchsorted(times, mid - delays[m], side="right") - 1
            levels[m] = trial.levels[k, m] if k >= 0 else 0.0
        k = np.searchsorted(times, mid, side="right") - 1
        hip_ext, knee_ext = trial.torques[k]
        sol = solve_ivp(lambda t, y: model_md.full_model_rhs(s, y, levels, hip_ext, knee_ext), (t_a, t_b), x,
                        method="DOP853", rtol=rtol, atol=atol)
        x = sol.y[:, -1]
        while next_out < times.size and times[next_out] <= t_b + 1e-12:
            out[next_out] = x
            next_out += 1
    return out


def test_simulate_agrees_with_model_md_integrated_independently(default_subject):
    """Every muscle, both external torques, distinct delays and natural frequencies."""
    s = model_md.with_muscles(default_subject,
                              hip_flexor={"delay": 0.0237, "natural_frequency": 7.0},
                              hip_extensor={"delay": 0.041, "natural_frequency": 12.0},
                              knee_flexor={"delay": 0.0, "natural_frequency": 9.4},
                              knee_extensor={"delay": 0.0333, "natural_frequency": 15.0})
    time = np.arange(0.0, 2.0 + 1e-9, 0.02)
    levels = np.column_stack([
        model_md.staircase(time, [(0.1, 0.6), (0.7, 0.0), (1.5, 0.3)]),
        model_md.staircase(time, [(0.9, 0.5), (1.3, 0.0)]),
        model_md.staircase(time, [(0.3, 0.8), (0.8, 0.0)]),
        model_md.staircase(time, [(0.0, 0.2), (0.5, 0.9), (1.1, 0.0), (1.6, 0.4)]),
    ])
    torques = np.column_stack([model_md.staircase(time, [(1.2, 3.0), (1.4, 0.0)]),
                               model_md.staircase(time, [(0.6, -2.0), (1.0, 0.0)])])
    trial = model_md.make_trial(time, hip0=0.2, knee0=0.4, levels=levels, torques=torques,
                                hip_velocity0=0.5, knee_velocity0=-0.3)
    # a fine step, so that what is left is the model, not the RK4 error (at the default 1 ms
    # step the angles agree to ~1e-7 rad, the velocities to ~2e-6 rad/s)
    result = simulate(s, trial, max_step=1e-4)
    expected = _independent_simulation(s, trial)
    assert np.ptp(result.knee_angle) > 0.3 and np.ptp(result.hip_angle) > 0.3
    np.testing.assert_allclose(result.states[:, :4], expected[:, :4], rtol=0, atol=1e-7)
    np.testing.assert_allclose(result.activation, expected[:, 4:8], rtol=0, atol=1e-8)


# --- 7. effects --------------------------------------------------------------------------------

def _subject_with(tmp_path, repo, effect_toml, name):
    text = (repo / "subjects" / "default.toml").read_text(encoding="utf-8")
    path = tmp_path / f"{name}.toml"
    path.write_text(text + "\n" + effect_toml, encoding="utf-8")
    return load_subject(path)


def _alternation(time):
    levels = np.column_stack([
        model_md.staircase(time, [(0.2, 0.4), (0.8, 0.0)]),
        model_md.staircase(time, [(1.0, 0.4), (1.5, 0.0)]),
        model_md.staircase(time, [(1.6, 0.6), (2.2, 0.0)]),
        model_md.staircase(time, [(0.0, 0.5), (0.6, 0.0), (2.4, 0.7), (2.9, 0.0)]),
    ])
    return model_md.make_trial(time, hip0=0.3, knee0=0.5, levels=levels)


FRICTION = "[effects.joint_friction]\nhip_torque = {hip}\nknee_torque = {knee}\nsmoothing_velocity = 0.05\n"
FATIGUE = "[effects.fatigue]\nfatigue_rate = {rate}\nrecovery_time = {recovery}\nfloor = 0.3\n"
RESERVE = "[effects.fatigue_reserve]\nfatigue_rate = {rate}\nrecovery_time = {recovery}\n"
REFLEX = "[effects.stretch_reflex]\nthreshold = 0.3\ngain = {gain}\ndelay = 0.06\n"
HYSTERESIS = "[effects.passive_hysteresis]\nfraction = {fraction}\nsmoothing_velocity = 0.05\n"
RECRUITMENT = "[effects.recruitment_nonlinearity]\nweight = {weight}\nmidpoint = 0.5\nslope = 10.0\n"


@pytest.mark.parametrize("effect, active, null", [
    ("joint_friction", FRICTION.format(hip=0.8, knee=0.5), FRICTION.format(hip=0.0, knee=0.0)),
    ("fatigue", FATIGUE.format(rate=0.5, recovery=30.0), FATIGUE.format(rate=0.0, recovery=30.0)),
    ("fatigue_reserve", RESERVE.format(rate=1.0, recovery=30.0), RESERVE.format(rate=0.0, recovery=30.0)),
    ("stretch_reflex", REFLEX.format(gain=3.0), REFLEX.format(gain=0.0)),
    ("passive_hysteresis", HYSTERESIS.format(fraction=0.5), HYSTERESIS.format(fraction=0.0)),
    ("recruitment_nonlinearity", RECRUITMENT.format(weight=1.0), RECRUITMENT.format(weight=0.0)),
], ids=["joint_friction", "fatigue", "fatigue_reserve", "stretch_reflex", "passive_hysteresis",
        "recruitment_nonlinearity"])
def test_an_effect_changes_the_motion_and_its_null_values_give_the_base_model(tmp_path, repo, default_subject,
                                                                             effect, active, null):
    time = np.arange(0.0, 3.0 + 1e-9, 0.01)
    trial = _alternation(time)
    base = simulate(default_subject, trial)
    on = _subject_with(tmp_path, repo, active, "on")
    off = _subject_with(tmp_path, repo, null, "off")
    assert [e.name for e in on.effects] == [effect]
    with_effect = simulate(on, trial)
    at_null = simulate(off, trial)
    assert with_effect.states.shape[1] == len(state_names(on))
    # at its null values the effect is not there at all: bit for bit the base model
    np.testing.assert_array_equal(at_null.states[:, :base.states.shape[1]], base.states)
    # switched on, it changes the motion measurably
    difference = np.max(np.abs(with_effect.states[:, :2] - base.states[:, :2]))
    assert difference > 1e-2, f"{effect} changed the angles by only {difference:.2g} rad"


def test_joint_friction_dissipates_energy(tmp_path, repo, default_subject):
    """On a gravity-only leg the friction torque opposes the motion at both joints, so the
    mechanical energy never rises, and the swing dies down."""
    s = _subject_with(tmp_path, repo, FRICTION.format(hip=0.5, knee=0.3), "friction")
    s = dataclasses.replace(model_md.gravity_only(s), effects=s.effects)
    time = np.arange(0.0, 5.0 + 1e-9, 0.005)
    result = simulate(s, model_md.make_trial(time, hip0=0.4, knee0=0.6))
    energy = _energy(s, result)
    swing = energy[0] - _hanging_energy(s)
    assert np.all(np.diff(energy) <= 1e-9 * swing)
    assert energy[-1] - _hanging_energy(s) < 0.8 * swing


def _knee_extensor_held(level, off_s, duration_s):
    """(time, trial): the knee extensor alone held at `level` from 0 to off_s, then rest, every 2 ms."""
    time = np.arange(0.0, duration_s + 1e-9, 0.002)
    levels = np.zeros((time.size, 4))
    levels[:, 3] = model_md.staircase(time, [(0.0, level), (off_s, 0.0)])
    return time, model_md.make_trial(time, hip0=0.0, knee0=0.6, levels=levels)


def test_fatigue_declines_under_stimulation_and_recovers_at_rest(tmp_path, repo, default_subject):
    """fitness p: dp/dt = (floor - p) A rate + (1 - p)(1 - A) / recovery_time (the effect's
    documented law); checked against that law integrated from the simulated activation."""
    rate, recovery, floor = 0.8, 2.0, 0.3
    s = _subject_with(tmp_path, repo, FATIGUE.format(rate=rate, recovery=recovery), "fatigue")
    off = 3.0
    time, trial = _knee_extensor_held(0.8, off, 8.0)
    result = simulate(s, trial)
    base = simulate(default_subject, trial)
    fitness = result["fatigue.fitness_knee_extensor"]
    activation = result.activation[:, 3]
    # the other muscles are never active: they stay fully fit
    for muscle in ("hip_flexor", "hip_extensor", "knee_flexor"):
        np.testing.assert_array_equal(result[f"fatigue.fitness_{muscle}"], 1.0)
    # fatigue changes the force, not the activation dynamics
    np.testing.assert_array_equal(activation, base.activation[:, 3])
    stimulated = (time > 0.2) & (time <= off)
    resting = time > off + 1.0  # the activation has decayed
    assert np.all(np.diff(fitness[stimulated]) < 0)
    assert np.all(np.diff(fitness[resting]) > 0)
    assert fitness[time <= off + 1e-9][-1] < 0.5
    assert fitness[-1] > fitness[time <= off + 1e-9][-1] + 0.3
    assert np.all((fitness >= floor - 1e-12) & (fitness <= 1.0 + 1e-12))
    # the law, integrated from the simulated activation
    def law(t, p):
        a = np.clip(np.interp(t, time, activation), 0.0, 1.0)
        return (floor - p) * a * rate + (1.0 - p) * (1.0 - a) / recovery
    expected = solve_ivp(law, (time[0], time[-1]), [1.0], t_eval=time, rtol=1e-10, atol=1e-12,
                         max_step=0.002).y[0]
    np.testing.assert_allclose(fitness, expected, atol=1e-4)
    # and a fatigued knee extensor holds the knee less extended than a fresh one
    assert result.knee_angle[time <= off + 1e-9][-1] > base.knee_angle[time <= off + 1e-9][-1] + 1e-2


def test_fatigue_reserve_holds_full_force_until_the_reserve_runs_out(tmp_path, repo, default_subject):
    """reserve r: dr/dt = -rate min(A, r) + (1 - r) / recovery_time, torque at activation
    min(A, r) (the effect's documented law). While the reserve covers the activation the leg
    moves as the base model's; once it falls to the activation the force goes with it."""
    rate, recovery = 0.5, 20.0
    s = _subject_with(tmp_path, repo, RESERVE.format(rate=rate, recovery=recovery), "reserve")
    off = 8.0
    time, trial = _knee_extensor_held(0.4, off, 14.0)
    result = simulate(s, trial)
    base = simulate(default_subject, trial)
    reserve = result["fatigue_reserve.reserve_knee_extensor"]
    activation = result.activation[:, 3]
    for muscle in ("hip_flexor", "hip_extensor", "knee_flexor"):
        np.testing.assert_array_equal(result[f"fatigue_reserve.reserve_{muscle}"], 1.0)
    np.testing.assert_array_equal(activation, base.activation[:, 3])
    # the law, integrated from the simulated activation with the hard min
    def law(t, r):
        a = np.clip(np.interp(t, time, activation), 0.0, 1.0)
        return -rate * np.minimum(a, r) + (1.0 - r) / recovery
    expected = solve_ivp(law, (time[0], time[-1]), [1.0], t_eval=time, rtol=1e-10, atol=1e-12,
                         max_step=0.002).y[0]
    np.testing.assert_allclose(reserve, expected, atol=2e-3)  # the smoothed min's width is 0.01
    # covered: from the start until the reserve first comes within 0.1 of the activation
    covered = np.cumprod(reserve > activation + 0.1).astype(bool)
    spent = (time > 1.0) & (time <= off) & (reserve < activation - 0.02)
    assert covered[time < 1.0].all() and spent.sum() > 500, "the trial should spend the reserve before `off`"
    # while covered, the base model's motion (a smoothed min costs < 1e-3 of the force there)
    assert np.max(np.abs(result.knee_angle[covered] - base.knee_angle[covered])) < 1e-3
    # spent: the knee extensor holds the knee less and less extended than a fresh one
    lag = result.knee_angle[spent] - base.knee_angle[spent]
    assert lag[0] > 0 and lag[-1] > 1e-2 + lag[0]
    # and at rest the reserve recovers
    resting = time > off + 1.0
    assert np.all(np.diff(reserve[resting]) > 0)


def test_recruitment_curve_sets_the_steady_activation(tmp_path, repo, default_subject):
    """A held level u settles the activation at the recruitment curve's value R(u), computed
    here from the curve's definition: below the midpoint less than u, above it more."""
    on = _subject_with(tmp_path, repo, RECRUITMENT.format(weight=1.0), "recruitment")
    time = np.arange(0.0, 4.0 + 1e-9, 0.01)
    for level in (0.2, 0.8):
        levels = np.zeros((time.size, 4))
        levels[:, 3] = level
        result = simulate(on, model_md.make_trial(time, levels=levels))

        def logistic(z):
            return 1.0 / (1.0 + np.exp(-z))

        low, high = logistic(-10 * 0.5), logistic(10 * 0.5)
        expected = (logistic(10 * (level - 0.5)) - low) / (high - low)
        assert result.activation[-1, 3] == pytest.approx(expected, abs=1e-6)
        assert (expected < level) if level < 0.5 else (expected > level)


def test_stretch_reflex_damps_a_knee_pendulum(tmp_path, repo, default_subject):
    """A released knee swings through fast stretches; the reflex resists them, so the swing
    dies down sooner than without it (the spastic pendulum test)."""
    time = np.arange(0.0, 4.0 + 1e-9, 0.005)
    trial = model_md.make_trial(time, hip0=0.0, knee0=1.2)
    base = simulate(default_subject, trial)
    spastic = simulate(_subject_with(tmp_path, repo, REFLEX.format(gain=3.0), "reflex"), trial)
    late = time > 1.0
    assert np.ptp(spastic.knee_angle[late]) < 0.8 * np.ptp(base.knee_angle[late])
