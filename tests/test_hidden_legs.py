"""hidden_legs, the generator of measured trials with hidden effects for the discover tests.

The truth leg without an effect is the product's simulation; our five forms, typed again in
hidden_legs, agree with the product's effect modules, and so do the variants that are the
product's families at other parameter values (the variant parameters of `fesloop.leg.effects`);
every catalogue family has at least two other forms, and at least two truths are physics in no
catalogue; every truth moves the trials by at least 2 deg RMS; the noise has the asked SD; mismatch changes the truth reproducibly; the files read
back as trials and say nothing of the truth.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

import hidden_legs as hl
from fesloop.leg import EffectConfig, read_trial, simulate
from fesloop.leg.effects import EFFECTS

SEED = 0
MIN_GAP_DEG = 2.0


@pytest.fixture(scope="module")
def designs():
    return hl.trial_designs(SEED)


@pytest.fixture(scope="module")
def nominal(designs):
    fit, heldout = designs
    return hl.nominal_angles(fit), hl.nominal_angles(heldout)


def _angles(result):
    return np.column_stack([result.hip_angle, result.knee_angle])


def test_the_trial_sets_are_the_papers_experiments(designs):
    fit, heldout = designs
    assert len(fit) == 8 and 4 <= len(heldout) <= 5
    assert sum(t.duration for t in fit) == pytest.approx(230.0, abs=1e-6)  # about 4 minutes
    assert sum(t.duration for t in heldout) == pytest.approx(150.0, abs=1e-6)
    for trial in fit + heldout:
        np.testing.assert_allclose(np.diff(trial.time), hl.PERIOD, rtol=0, atol=1e-9)
        assert np.all((trial.levels >= 0.0) & (trial.levels <= 0.85))
    drops = [t for t in fit + heldout if "drop" in t.name]
    assert len(drops) == 6 and all(not t.levels.any() for t in drops)
    # every muscle is stimulated in the fit set, at several levels (recruitment needs them)
    fit_levels = np.concatenate([t.levels for t in fit])
    for m in range(4):
        assert np.unique(np.round(fit_levels[:, m], 6)).size >= 2
    assert np.unique(np.round(fit_levels[:, 3], 6)).size >= 7  # the quadriceps staircase
    # the held-out set is not the fit set: other poses, other patterns
    fit_poses = {(round(t.hip_angle[0], 3), round(t.knee_angle[0], 3)) for t in drops if t.name.startswith("fit")}
    for trial in drops:
        if trial.name.startswith("heldout"):
            assert (round(trial.hip_angle[0], 3), round(trial.knee_angle[0], 3)) not in fit_poses
    # the seed jitters poses, levels and timings, a little
    other_fit, _ = hl.trial_designs(SEED + 1)
    assert other_fit[0].hip_angle[0] != fit[0].hip_angle[0]
    assert abs(other_fit[0].hip_angle[0] - fit[0].hip_angle[0]) < 0.13
    assert not np.array_equal(other_fit[4].levels, fit[4].levels)


def test_no_effect_truth_is_the_product_simulation(designs, nominal):
    """The truth's own RK4 (1 ms) on the compiled equations against `fesloop.leg.simulate`
    (2.5 ms): equal within 1e-4 rad on every trial, also for a mismatched subject."""
    fit, heldout = designs
    subject = hl.default_subject()
    worst = 0.0
    for trial, expected in zip(fit + heldout, nominal[0] + nominal[1]):
        worst = max(worst, float(np.max(np.abs(hl.simulate_truth("none", subject, trial) - expected))))
    assert worst < 1e-4, f"{worst:.2e} rad"
    mismatched = hl.truth_subject(SEED, 0.05)
    for trial in (fit[0], fit[3], fit[5], heldout[4]):
        got = hl.simulate_truth("none", mismatched, trial)
        assert np.max(np.abs(got - _angles(simulate(mismatched, trial)))) < 1e-4


_OUR_FORMS = ("joint_friction", "fatigue", "stretch_reflex", "passive_hysteresis", "recruitment_nonlinearity")


@pytest.mark.parametrize("truth, effect, params", [(name, name, hl.FORMS[name].params) for name in _OUR_FORMS]
                         + [(t, *hl.PRODUCT_EQUIVALENTS[t]) for t in hl.PRODUCT_EQUIVALENTS],
                         ids=list(_OUR_FORMS) + list(hl.PRODUCT_EQUIVALENTS))
def test_our_forms_typed_again_agree_with_the_product_effects(truth, effect, params, designs):
    """hidden_legs writes our five forms from the effect modules' docstrings, without calling
    them, and variants in other words (an asymmetric Stribeck friction, a level-squared fatigue
    recovering all the time, a length-and-velocity reflex with stronger hamstrings, Dahl's
    memory on the elastic torque, a threshold-saturation recruitment) that are the product's
    families at other values of their variant parameters; the product's effect (same
    parameters, same 1 ms step) must give the same legs, to 1e-4 rad."""
    fit, heldout = designs
    subject = hl.default_subject()
    with_effect = subject.with_effect(EffectConfig(effect, params))
    moved = 0.0
    for trial in (fit[0], fit[3], fit[4], fit[6], heldout[4]):
        truth_angles = hl.simulate_truth(truth, subject, trial)
        product = _angles(simulate(with_effect, trial, max_step=hl.STEP))
        assert np.max(np.abs(truth_angles - product)) < 1e-4, trial.name
        moved = max(moved, float(np.max(np.abs(truth_angles - hl.simulate_truth("none", subject, trial)))))
    assert moved > 0.05  # rad: the comparison is not between two base models


@pytest.mark.parametrize("truth, gate", [("fatigue_reserve", 0.0), ("reserve_rest_recovery", 1.0)])
def test_the_reserve_forms_agree_with_the_products_smoothed_reserve(truth, gate, designs):
    """The truth's hard min(A, r) against the product's min smoothed over 0.01 of activation:
    within 0.01 rad, on legs that fatigue moves by more than 1 rad."""
    fit, _ = designs
    subject = hl.default_subject()
    params = dict(hl.FORMS[truth].params)
    with_effect = subject.with_effect(EffectConfig("fatigue_reserve", (
        ("fatigue_rate", params["fatigue_rate"]), ("recovery_time", params["recovery_time"]), ("recovery_gate", gate))))
    trial = fit[6]
    truth_angles = hl.simulate_truth(truth, subject, trial)
    assert np.max(np.abs(truth_angles - _angles(simulate(with_effect, trial, max_step=hl.STEP)))) < 1e-2
    assert np.max(np.abs(truth_angles - hl.simulate_truth("none", subject, trial))) > 0.5


def test_the_reflex_cascade_approaches_the_pure_transport_delay(designs):
    """The product's reflex through n equal lags of total time D (`stages`) against the truth's
    pure transport delay D, written with a delay line: closer with every stage, within 0.1 deg
    RMS at n = 4, where the truth is 4 deg from the nominal model."""
    fit, _ = designs
    subject = hl.default_subject()
    params = dict(hl.FORMS["reflex_transport_delay"].params)
    knee_drop = fit[3]
    truth = hl.simulate_truth("reflex_transport_delay", subject, knee_drop)
    gaps = []
    for stages in (1, 2, 4):
        effect = EffectConfig("stretch_reflex", (("threshold", params["threshold"]), ("gain", params["gain"]),
                                                 ("delay", params["transport_delay"]), ("stages", float(stages))))
        product = _angles(simulate(subject.with_effect(effect), knee_drop, max_step=hl.STEP))
        gaps.append(hl.rms_gap_deg([product], [truth]))
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.1 and gaps[2] < gaps[0] / 2, gaps
    assert hl.rms_gap_deg([hl.simulate_truth("none", subject, knee_drop)], [truth]) > 2.0


def test_the_catalogue_of_truths():
    """Every catalogue family has at least two other forms, each a truth that should be named as
    it; at least two truths are in no catalogue, and their expected verdict is "unexplained"."""
    assert set(hl.VARIANTS) == set(EFFECTS)
    for effect, variants in hl.VARIANTS.items():
        assert len(variants) >= 2 and all(hl.TRUTHS[v] == effect for v in variants), effect
        assert hl.TRUTHS[effect] == effect
    assert len(hl.OUT_OF_CATALOGUE) >= 2
    assert not set(hl.OUT_OF_CATALOGUE) & set(EFFECTS)
    named = {t for variants in hl.VARIANTS.values() for t in variants} | set(EFFECTS) | set(hl.OUT_OF_CATALOGUE)
    assert named | {"none"} == set(hl.TRUTHS)


def test_a_truth_subject_may_have_its_viscosity_off():
    base = hl.default_subject()
    damped = hl.truth_subject(0, viscosity_factor=2.0)
    for joint in ("hip", "knee"):
        assert damped.passive.joint(joint).viscosity == pytest.approx(2.0 * base.passive.joint(joint).viscosity)
        assert damped.passive.joint(joint).stiffness == base.passive.joint(joint).stiffness
    assert dataclasses.replace(damped, passive=base.passive) == base
    both = hl.truth_subject(3, 0.03, viscosity_factor=2.0)
    mismatched = hl.truth_subject(3, 0.03)
    assert both.passive.joint("knee").viscosity == pytest.approx(2.0 * mismatched.passive.joint("knee").viscosity)
    assert both.thigh == mismatched.thigh


# reciprocal inhibition acts only where a joint's two muscles are stimulated together, which the
# held-out set (alternations, a staircase, single bursts) does little
_HELDOUT_GAP_DEG = {"cocontraction_inhibition": 0.4}


@pytest.mark.parametrize("truth", [t for t in hl.TRUTHS if t != "none"])
def test_every_truth_moves_the_trials_by_the_intended_gap(truth, designs, nominal):
    """At least 2 deg RMS (hip and knee pooled) on both sets, and the leg stays in its joints'
    ranges (the default knee's soft extension stop lets whole-leg drops whip to ~-14 deg)."""
    fit, heldout = designs
    subject = hl.default_subject()
    fit_truth = [hl.simulate_truth(truth, subject, t) for t in fit]
    heldout_truth = [hl.simulate_truth(truth, subject, t) for t in heldout]
    fit_gap = hl.rms_gap_deg(fit_truth, nominal[0])
    heldout_gap = hl.rms_gap_deg(heldout_truth, nominal[1])
    assert MIN_GAP_DEG <= fit_gap < 12.0, f"fit gap {fit_gap:.2f} deg"
    assert _HELDOUT_GAP_DEG.get(truth, MIN_GAP_DEG) <= heldout_gap < 12.0, f"held-out gap {heldout_gap:.2f} deg"
    angles = np.degrees(np.concatenate(fit_truth + heldout_truth))
    assert -35.0 < angles[:, 0].min() and angles[:, 0].max() < 75.0
    assert -15.0 < angles[:, 1].min() and angles[:, 1].max() < 110.0


def test_effects_stay_where_they_belong(designs, nominal):
    """Fatigue and recruitment need stimulation: they leave the drops alone; the reflexes fire
    in the fast knee drop."""
    fit, _ = designs
    subject = hl.default_subject()
    drop, knee_drop = fit[0], fit[3]
    for truth in ("fatigue", "fatigue_reserve", "fatigue_three_compartment", "fatigue_ding", "fatigue_level_squared",
                  "reserve_rest_recovery", "recruitment_nonlinearity", "recruitment_threshold_saturation",
                  "recruitment_hill", "cocontraction_inhibition", "moment_arm_change"):
        np.testing.assert_array_equal(hl.simulate_truth(truth, subject, drop),
                                      hl.simulate_truth("none", subject, drop))
    for truth in ("stretch_reflex", "reflex_force_feedback", "reflex_length_asymmetric", "reflex_transport_delay"):
        assert hl.rms_gap_deg([hl.simulate_truth(truth, subject, knee_drop)], [nominal[0][3]]) > 2.0
    # a drifting load and spasms need no stimulation: they move a drop too
    for truth in ("load_drift", "spasm_bursts"):
        assert hl.rms_gap_deg([hl.simulate_truth(truth, subject, drop)], [nominal[0][0]]) > 1.0


def test_fatigue_truths_tire_the_muscle_and_it_recovers(designs):
    fit, _ = designs
    subject = hl.default_subject()
    staircase = fit[6]  # 38 s of held hamstring stimulation
    riener = hl.simulate_truth("fatigue", subject, staircase, states=True)[:, 4:8]
    assert 0.4 <= riener[:, 2].min() <= 0.6  # the hamstrings to about half their force
    assert riener[-1, 2] > riener[:, 2].min() + 0.01  # recovering after the stimulation ends
    np.testing.assert_array_equal(riener[:, :2], 1.0)  # hip muscles never stimulated here
    states = hl.simulate_truth("fatigue_three_compartment", subject, staircase, states=True)
    active, fatigued = states[:, 4:8], states[:, 8:12]
    background = staircase.levels[:, 2].max()
    assert fatigued[:, 2].max() > 1.0 - background + 0.1  # the rested pool ran out: force falls short
    assert fatigued[-1, 2] < fatigued[:, 2].max() - 0.01  # and recovers
    assert active[:, 2].max() > 0.5 * background  # the hamstrings worked
    assert np.all(active + fatigued <= 1.0 + 1e-9) and np.all(active >= -1e-9)  # fractions of one pool
    np.testing.assert_array_equal(np.hstack([active[:, :2], fatigued[:, :2]]), 0.0)


def test_two_effects_at_once_show_both(designs):
    fit, _ = designs
    subject = hl.default_subject()
    both = [hl.simulate_truth(("fatigue", "joint_friction"), subject, t) for t in fit]
    for single in ("fatigue", "joint_friction"):
        alone = [hl.simulate_truth(single, subject, t) for t in fit]
        assert hl.rms_gap_deg(both, alone) > 1.0
    with pytest.raises(ValueError):
        hl.simulate_truth(("fatigue", "fatigue"), subject, fit[0])
    with pytest.raises(KeyError):
        hl.simulate_truth("fatigue_typo", subject, fit[0])


def test_noise_has_the_requested_sd(tmp_path):
    fit_paths, heldout_paths = hl.make_trials("joint_friction", SEED, tmp_path / "noisy", noise_deg=0.5)
    _, _, fit_clean, heldout_clean = hl.truth_angles("joint_friction", SEED)
    noise = np.concatenate([_angles(read_trial(p)) - clean
                            for p, clean in zip(fit_paths + heldout_paths, fit_clean + heldout_clean)])
    noise_deg = np.degrees(noise)
    assert noise_deg.std() == pytest.approx(0.5, rel=0.02)
    assert abs(noise_deg.mean()) < 0.01
    for j in range(2):
        assert noise_deg[:, j].std() == pytest.approx(0.5, rel=0.03)
        assert abs(np.corrcoef(noise_deg[1:, j], noise_deg[:-1, j])[0, 1]) < 0.02  # white
    assert abs(np.corrcoef(noise_deg[:, 0], noise_deg[:, 1])[0, 1]) < 0.02  # independent joints
    # noise_deg = 0: the files hold the noise-free truth exactly
    clean_paths, _ = hl.make_trials("joint_friction", SEED, tmp_path / "clean", noise_deg=0.0)
    for path, clean in zip(clean_paths, fit_clean):
        np.testing.assert_array_equal(_angles(read_trial(path)), clean)


def test_mismatch_changes_the_truth_reproducibly(tmp_path):
    base = hl.default_subject()
    mismatched = hl.truth_subject(3, 0.03)
    factors = [getattr(getattr(mismatched, s), f) / getattr(getattr(base, s), f)
               for s in ("thigh", "shank") for f in ("mass", "inertia")]
    for joint in ("hip", "knee"):
        new, old = mismatched.passive.joint(joint), base.passive.joint(joint)
        factors += [a / b for a, b in zip(new.stiffness, old.stiffness) if b != 0.0]
        factors.append(new.viscosity / old.viscosity)
        assert [a for a, b in zip(new.stiffness, old.stiffness) if b == 0.0] == [0.0, 0.0]  # c5, c6
    factors = np.array(factors)
    assert factors.size == 14 and np.all(factors != 1.0)
    assert np.all(np.abs(factors - 1.0) <= 0.03 * 2.5 + 1e-12)
    assert 0.01 < np.std(factors) < 0.06  # "a few percent"
    assert mismatched.muscles == base.muscles and mismatched.thigh.length == base.thigh.length
    assert hl.truth_subject(3, 0.0) == base
    assert hl.truth_subject(3, 0.03) == mismatched and hl.truth_subject(4, 0.03) != mismatched
    # the files: reproducible per seed; the same inputs as without mismatch, other angles
    first, _ = hl.make_trials("none", 3, tmp_path / "a", mismatch=0.03)
    again, _ = hl.make_trials("none", 3, tmp_path / "b", mismatch=0.03)
    fit, _, mismatched_clean, _ = hl.truth_angles("none", 3, mismatch=0.03)
    _, _, plain_clean, _ = hl.truth_angles("none", 3)
    measured = []
    for a, b, design in zip(first, again, fit):
        assert a.read_bytes() == b.read_bytes()
        np.testing.assert_array_equal(read_trial(a).levels, design.levels)
        measured.append(_angles(read_trial(a)))
    # the files hold the mismatched truth plus 0.5 deg of noise, not the plain one
    assert hl.rms_gap_deg(measured, mismatched_clean) == pytest.approx(0.5, rel=0.03)
    assert hl.rms_gap_deg(measured, plain_clean) > 0.6
    # a few percent: visible against the nominal model, but far less than any hidden effect
    fit_gap, heldout_gap = hl.nominal_gaps("none", 3, mismatch=0.03)
    assert 0.1 < fit_gap < MIN_GAP_DEG / 2 and 0.1 < heldout_gap < MIN_GAP_DEG / 2


def test_files_read_back_and_name_no_effect(tmp_path):
    forbidden = set(hl.TRUTHS) | set(EFFECTS) | {"fatigue", "reflex", "friction", "hysteresis", "recruitment",
                                                   "truth", "effect", "stribeck", "dahl"}
    for truth in ("fatigue_three_compartment",):
        fit_paths, heldout_paths = hl.make_trials(truth, SEED, tmp_path / truth)
        fit, heldout = hl.trial_designs(SEED)  # the names come from here, which knows no truth
        assert [p.name for p in fit_paths + heldout_paths] == [f"{t.name}.csv" for t in fit + heldout]
        assert len(fit_paths) == 8 and len(heldout_paths) == 5
        for path, design in zip(fit_paths + heldout_paths, fit + heldout):
            assert path.parent == tmp_path / truth
            text = path.read_text().lower()
            assert not any(word in text or word in path.name for word in forbidden), path.name
            assert text.splitlines()[0] == ("time,hip_angle,knee_angle,u_hip_flexor,u_hip_extensor,"
                                            "u_knee_flexor,u_knee_extensor,hip_torque_ext,knee_torque_ext")
            trial = read_trial(path)
            np.testing.assert_array_equal(trial.time, design.time)
            np.testing.assert_array_equal(trial.levels, design.levels)
            np.testing.assert_array_equal(trial.torques, 0.0)
            assert trial.hip_velocity0 == 0.0 and trial.knee_velocity0 == 0.0
            assert abs(trial.hip_angle[0] - design.hip_angle[0]) < math.radians(3.0)  # start pose + noise


def test_truth_subject_is_a_valid_subject_file(tmp_path):
    from fesloop.leg import load_subject, save_subject

    subject = dataclasses.replace(hl.truth_subject(5, 0.03), name="mismatched")
    path = tmp_path / "m.toml"
    save_subject(subject, path)
    assert load_subject(path) == subject
