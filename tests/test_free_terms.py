"""Free terms (`fesloop.leg.terms`, a subject file's ``[[terms]]``): read, written, simulated.

Each feature is checked against a path the integrator already had for the same torque: a bias
against an external torque, a direction term against the catalogue's friction, a velocity term
against a viscosity, an angle term against the passive c6, an activation term against the
torque of the leg's own activation fed in from outside; and a knee bias against the rest pose
Eq. 7 gives by hand.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from scipy.optimize import brentq

from fesloop.cli import main
from fesloop.leg import EffectConfig, Trial, load_subject, save_subject, simulate, write_trial
from fesloop.leg.subject_file import update_subject_text
from fesloop.leg.terms import FreeTerm


def _trial(seconds: float, bursts: bool, name: str = "t") -> Trial:
    """100 Hz, from 0.3 rad at both joints; with bursts: the knee extensor and hip flexor
    stimulated in turns (0.4 s of every 1.5 s)."""
    time = np.arange(0.0, seconds, 0.01)
    levels = np.zeros((time.size, 4))
    if bursts:
        phase = time % 1.5
        levels[:, 3] = np.where(phase < 0.4, 0.5, 0.0)
        levels[:, 0] = np.where((phase > 0.75) & (phase < 1.15), 0.4, 0.0)
    angles = np.full(time.size, 0.3)
    return Trial(time, angles, angles.copy(), levels, np.zeros((time.size, 2)), name=name)


def _with(subject, *terms):
    return dataclasses.replace(subject, terms=tuple(terms))


def test_a_terms_table_reads_back_and_survives_an_update(default_subject, repo, tmp_path):
    subject = _with(default_subject, FreeTerm("hip", "direction", -1.81), FreeTerm("knee", "bias", 0.4))
    path = save_subject(subject, tmp_path / "with_terms.toml")
    data = tomllib.loads(path.read_text(encoding="utf-8"))
    assert data["terms"] == [{"joint": "hip", "feature": "direction", "coefficient": -1.81},
                             {"joint": "knee", "feature": "bias", "coefficient": 0.4}]
    assert load_subject(path) == subject
    text = (repo / "subjects" / "default.toml").read_text(encoding="utf-8")
    updated = update_subject_text(text, subject)             # what fit --out writes
    assert tomllib.loads(updated)["terms"] == data["terms"]
    fewer = _with(default_subject, FreeTerm("knee", "bias", 0.5))
    assert tomllib.loads(update_subject_text(updated, fewer))["terms"] == [
        {"joint": "knee", "feature": "bias", "coefficient": 0.5}]
    assert "terms" not in tomllib.loads(update_subject_text(updated, default_subject))


def test_a_knee_bias_rests_the_knee_where_its_passive_moment_balances_it(default_subject, repo, tmp_path):
    """Without gravity the leg rests where each joint's passive moment (Eq. 7) is zero; a knee
    bias b (flexion direction) moves the knee to P_knee(theta) = b, found here by hand from the
    subject file's coefficients. Through `fesloop simulate` and its CSV, as a user would."""
    bias = 0.3
    weightless = dataclasses.replace(default_subject, gravity=0.0)
    write_trial(_trial(200.0, bursts=False), tmp_path / "rest.csv")  # the hip swings slowly into its rest
    rest = {}
    for label, subject in (("without", weightless), ("with", _with(weightless, FreeTerm("knee", "bias", bias)))):
        save_subject(subject, tmp_path / f"{label}.toml")
        assert main(["simulate", "--model", str(tmp_path / f"{label}.toml"), "--trial", str(tmp_path / "rest.csv"),
                     "--out", str(tmp_path / f"{label}.csv")]) == 0
        rest[label] = np.genfromtxt(tmp_path / f"{label}.csv", delimiter=",", names=True)["knee_angle"]
    c1, c2, c3, c4, c5, c6 = tomllib.loads((repo / "subjects" / "default.toml").read_text())["passive"]["knee"]["stiffness"]

    def passive(theta):
        return c1 * math.exp(c2 * theta) - c3 * math.exp(c4 * theta) + c5 + c6 * theta

    for label, b in (("without", 0.0), ("with", bias)):
        expected = brentq(lambda theta: passive(theta) - b, -0.5, 2.0)
        assert abs(rest[label][-1] - expected) < 1e-5, (label, rest[label][-1], expected)
    assert rest["with"][-1] - rest["without"][-1] > 0.3  # 0.171 rad without, 0.717 with


def _same(a, b, atol):
    np.testing.assert_allclose(a.states[:, :4], b.states[:, :4], rtol=0, atol=atol)


def test_each_feature_is_the_torque_the_model_already_had_for_it(default_subject):
    trial = _trial(6.0, bursts=True)
    hip, knee = default_subject.passive.hip, default_subject.passive.knee
    cases = [
        # bias: a constant knee flexion torque is an external torque against the knee's extension
        (FreeTerm("knee", "bias", 0.7), default_subject,
         dataclasses.replace(trial, torques=np.column_stack([np.zeros(trial.time.size),
                                                             np.full(trial.time.size, -0.7)]))),
        # direction: the catalogue's plain friction at the hip alone
        (FreeTerm("hip", "direction", -1.2), default_subject.with_effect(
            EffectConfig("joint_friction", (("hip_torque", 1.2), ("knee_torque", 0.0)))), trial),
        # velocity: more viscosity; angle: more linear stiffness (c6)
        (FreeTerm("knee", "velocity", -0.4), dataclasses.replace(default_subject, passive=dataclasses.replace(
            default_subject.passive, knee=dataclasses.replace(knee, viscosity=knee.viscosity + 0.4))), trial),
        (FreeTerm("hip", "angle", -2.0), dataclasses.replace(default_subject, passive=dataclasses.replace(
            default_subject.passive, hip=dataclasses.replace(hip, stiffness=hip.stiffness[:5] + (hip.stiffness[5] + 2.0,)))),
         trial),
    ]
    for term, same_leg, same_trial in cases:
        with_term = simulate(_with(default_subject, term), trial)
        _same(with_term, simulate(same_leg, same_trial), atol=1e-10)
        assert np.max(np.abs(with_term.states[:, :2] - simulate(default_subject, trial).states[:, :2])) > 1e-3, term


@pytest.mark.parametrize("joint, feature, muscle", [("knee", "extensor_activation", 3), ("hip", "flexor_activation", 0)])
def test_an_activation_term_is_that_activation_times_its_coefficient(default_subject, joint, feature, muscle):
    """The activations do not depend on the motion, so the term's torque is the plain leg's
    activation times c, fed in as an external torque (held between samples at each interval's
    mean: within 1 % of the 0.05-0.17 rad the term moves the leg)."""
    trial = _trial(6.0, bursts=True)
    c = 10.0
    plain = simulate(default_subject, trial)
    activation = np.clip(plain.activation[:, muscle], 0.0, None)
    torque = c * np.append(0.5 * (activation[:-1] + activation[1:]), activation[-1])  # held: the interval's mean
    external = np.zeros((trial.time.size, 2))
    if joint == "hip":
        external[:, 0] = torque
    else:
        external[:, 1] = -torque  # the knee's input is in extension
    with_term = simulate(_with(default_subject, FreeTerm(joint, feature, c)), trial)
    fed = simulate(default_subject, dataclasses.replace(trial, torques=external))
    moved = np.max(np.abs(with_term.states[:, :2] - plain.states[:, :2]))
    assert moved > 0.03
    np.testing.assert_allclose(with_term.states[:, :2], fed.states[:, :2], rtol=0, atol=0.01 * moved)


@pytest.mark.parametrize("entry, expected", [
    ('joint = "knee"\nfeature = "flexor_level"\ncoefficient = 1.0',
     "terms[0].feature: expected a feature the leg model evaluates: one of bias, angle, velocity, direction, "
     "velocity_squared, flexor_activation, extensor_activation"),
    ('joint = "ankle"\nfeature = "bias"\ncoefficient = 1.0', "terms[0].joint: expected one of 'hip', 'knee', got 'ankle'"),
    ('joint = "knee"\nfeature = "bias"', "terms[0].coefficient: expected a finite number (N m per feature unit), got nothing"),
])
def test_a_bad_term_is_exit_2_and_one_line_naming_the_file_and_key(repo, tmp_path, capsys, entry, expected):
    model = tmp_path / "bad.toml"
    model.write_text((repo / "subjects" / "default.toml").read_text(encoding="utf-8") + f"\n[[terms]]\n{entry}\n",
                     encoding="utf-8")
    write_trial(_trial(1.0, bursts=False), tmp_path / "t.csv")
    assert main(["simulate", "--model", str(model), "--trial", str(tmp_path / "t.csv")]) == 2
    err = capsys.readouterr().err
    assert f"{model}: {expected}" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_discovers_model_form_of_a_term_simulates_as_the_subject_file_it_writes(default_subject, tmp_path):
    """`ModelTermSpace` (what discover refits a passing term in) at some values, through the
    integrator's vectors, against `simulate` of the subject file its `subject_at` writes."""
    from fesloop.analysis.discover.engine import Engine, prepare
    from fesloop.analysis.discover.term import ModelTermSpace, Term

    subject = default_subject.with_effect(EffectConfig("fatigue"))
    space = ModelTermSpace(subject, ("joint_friction",), [Term("hip", "direction", -1.0), Term("knee", "velocity", -0.2)])
    values = space.start.copy()
    values[space.index("base.knee_viscosity")] = 0.5
    values[space.index("joint_friction.knee_torque")] = 0.4
    values[space.index("term.hip.direction")] = -1.7
    values[space.index("term.knee.velocity")] = -0.3
    written = save_subject(space.subject_at(values), tmp_path / "M2.toml")
    m2 = load_subject(written)
    assert m2.terms == (FreeTerm("hip", "direction", -1.7), FreeTerm("knee", "velocity", -0.3))
    assert m2.passive.knee.viscosity == 0.5 and m2.effect("joint_friction").value("knee_torque", 0) == 0.4
    trial = _trial(6.0, bursts=True)
    with Engine(1) as engine:
        angles, nothing = engine.run([(space, values, prepare(trial)), (space, space.without_terms(values), prepare(trial))],
                                     max_step=2.5e-3)
    np.testing.assert_allclose(angles, simulate(m2, trial).states[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(nothing, simulate(dataclasses.replace(m2, terms=()), trial).states[:, :2], rtol=0, atol=1e-12)


def test_a_batch_of_subjects_with_different_terms_simulates_each_as_alone(default_subject):
    from fesloop.leg import simulate_batch

    trial = _trial(3.0, bursts=True)
    subjects = [_with(default_subject, FreeTerm("hip", "direction", -1.0)), _with(default_subject, FreeTerm("knee", "bias", 0.5))]
    batch = simulate_batch(subjects, trial)
    for states, subject in zip(batch, subjects):
        np.testing.assert_allclose(states, simulate(subject, trial).states, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="as many free terms"):
        simulate_batch([subjects[0], default_subject], trial)
