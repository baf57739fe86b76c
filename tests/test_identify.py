"""Identification (`fesloop.analysis.identify`, `fesloop fit`): the fits recover known parameters.

Synthetic data come from the model itself with noise: pull tests from Eq. 7 plus gravity with
0.3 N m noise, drop tests from the one-joint pendulum with 0.5 deg noise, dynamometer data from
Eq. 1 with 0.5 N m noise, each with one fixed noise draw (seed 0). A parameter counts as
recovered when it is within 5 % of the truth or the truth lies inside its reported 95 % interval
(c5, c6 and the exponentials of Eq. 7 are nearly collinear, so some are only known to within
their wide intervals; the tests check the fit says so). Over many noise draws the intervals must
cover the truth close to 95 % of the time, so that "within its interval" is a real test, not a
loophole (measured over 200 draws of each pull: 89-98 % per coefficient, c1 the lowest).

The one-joint pendulum (Eq. 5 reduced with the other joint locked) is checked against the
project's two-joint integrator, `leg.simulate`, with the other joint held by the external torque
that inverse dynamics says holds it.

Bad files go through the CLI (`fesloop.cli.main`, in this process): exit status 2, one line on
stderr naming the file and column.
"""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from conftest import REPO, cli, run_cli

from fesloop.analysis.identify import joint as J
from fesloop.analysis.identify.drop import fit_drop, fit_second_order, second_order_response
from fesloop.analysis.identify.isokinetic import fit_isokinetic
from fesloop.progress import is_progress_line
from fesloop.analysis.identify.pull import fit_pull
from fesloop.errors import UserError
from fesloop.leg import Trial, equations as eq, load_subject, parameter_vector, simulate
from fesloop.leg.layout import MUSCLES

DEFAULT = REPO / "subjects" / "default.toml"
C = ("c1", "c2", "c3", "c4", "c5", "c6")
PULL_TRUTH = {"knee": dict(zip(C, (0.05, 2.5, 1.0, -15.0, 0.5, 1.0))),
              "hip": dict(zip(C, (0.2, 2.0, 1.5, -5.0, 0.3, -0.5)))}
PULL_RANGE = {"knee": (-0.05, 2.0), "hip": (-0.35, 1.7)}
DROP_CASES = {  # joint, held angle, truth, release angle
    "knee-supine": ("knee", np.pi / 2, {"viscosity": 0.45, "c5": 0.5, "c6": 1.0}, 0.6),
    "knee-small": ("knee", np.pi / 2, {"viscosity": 0.45, "c5": 0.5, "c6": 1.0}, 1.2),
    "hip-stair": ("hip", 0.0, {"viscosity": 0.9, "c5": 0.3, "c6": 2.0}, 0.4),
}
ISO_TRUTH = {"knee_extensor": ((30.0, 40.0, -20.0), (0.3, 1.5)),
             "knee_flexor": ((20.0, 15.0, -10.0), (-0.3, 1.5)),
             "hip_extensor": ((35.0, 10.0, -10.0), (0.25, 1.4))}


@pytest.fixture(scope="module")
def subject():
    return load_subject(DEFAULT)


def assert_recovered(estimate, truth: dict, tolerance=0.05):
    """Each true value within `tolerance` (relative) or inside the estimate's 95 % interval."""
    failures = []
    for name, true in truth.items():
        value = estimate[name]
        low, high = estimate.interval(name)
        if not (abs(value - true) <= tolerance * abs(true) or low <= true <= high):
            failures.append(f"{name} = {value:.5g} [{low:.5g}, {high:.5g}], truth {true:.5g}")
    assert not failures, "; ".join(failures)


# --- synthetic data -----------------------------------------------------------------------------

def pull_data(subject, joint, seed, held=0.0, noise=0.3, n=400):
    truth = J.with_parameters(subject, joint, PULL_TRUTH[joint])
    low, high = PULL_RANGE[joint]
    angle = np.linspace(low, high, n)
    velocity = np.full(n, (high - low) / 8.0)  # an 8 s pull
    torque = (J.passive_torques(truth, joint, angle, velocity) + J.gravity_torque(truth, joint, angle, held)
              + np.random.default_rng(seed).normal(0.0, noise, n))
    return truth, angle, torque, velocity


def drop_data(subject, case, seed, duration=5.0, rate=100.0):
    joint, held, values, release = DROP_CASES[case]
    truth = J.with_parameters(subject, joint, values)
    time = np.arange(0.0, duration, 1.0 / rate)
    angle = J.pendulum(truth, joint, time, release, 0.0, held)[0]
    return truth, time, angle + np.random.default_rng(seed).normal(0.0, np.radians(0.5), time.size)


def isokinetic_data(muscle, seed, level=0.8, eccentric=True, noise=0.5):
    a, b = ISO_TRUTH[muscle]
    iso_angle = np.repeat(np.linspace(0.0, 1.8, 10), 3)
    extensor = muscle.endswith("extensor")
    shortening = np.array([0.5, 1.0, 1.5, 2.0, 3.0]) * (-1 if extensor else 1)
    lengthening = np.array([0.5, 1.0, 2.0, 3.0, 4.0]) * (1 if extensor else -1)
    speeds = np.concatenate([shortening, lengthening]) if eccentric else shortening
    angle = np.concatenate([iso_angle, np.tile([0.8, 1.0, 1.2], speeds.size)])
    velocity = np.concatenate([np.zeros_like(iso_angle), np.repeat(speeds, 3)])
    torque = np.array([eq.muscle_torque(level, *a, *b, x, w) for x, w in zip(angle, velocity)])
    torque = torque + np.random.default_rng(seed).normal(0.0, noise, angle.size)
    return angle, velocity, torque


def write_csv(path, **columns):
    names = list(columns)
    rows = zip(*(np.asarray(columns[n], dtype=float) for n in names))
    path.write_text(",".join(names) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows),
                    encoding="utf-8")
    return path


# --- the one-joint pendulum against the two-joint integrator -------------------------------------

@pytest.mark.parametrize("joint, held, release", [("knee", np.pi / 2, 0.8), ("knee", 0.0, 0.6), ("hip", 0.0, 0.4),
                                                 ("hip", 0.3, -0.3)])
def test_pendulum_matches_leg_simulate_with_the_other_joint_held(subject, joint, held, release):
    p = parameter_vector(subject)
    dt = 5e-4
    time = np.arange(0.0, 2.0, dt)
    angle, velocity = J.pendulum(subject, joint, time, release, 0.0, held, max_step=dt)
    acceleration = np.array([J._acceleration(p, J.JOINT_INDEX[joint], held, x, v, 0.0)
                             for x, v in zip(angle, velocity)])
    n = time.size
    if joint == "knee":  # hip torque that keeps the hip still: M_T + tau_H,p (Eq. 5, 6)
        hold = [eq.joint_torques(p, held, x, 0.0, v, 0.0, a)[0]
                + eq.passive_torque(*subject.passive.hip.stiffness, subject.passive.hip.viscosity, held, 0.0)
                for x, v, a in zip(angle, velocity, acceleration)]
        torques, hip, knee = np.column_stack([hold, np.zeros(n)]), np.full(n, held), angle
    else:  # knee torque (extension direction) that keeps the knee braced: M_S - tau_K,p
        hold = [eq.joint_torques(p, x, held, v, 0.0, a, 0.0)[1]
                - eq.passive_torque(*subject.passive.knee.stiffness, subject.passive.knee.viscosity, held, 0.0)
                for x, v, a in zip(angle, velocity, acceleration)]
        torques, hip, knee = np.column_stack([np.zeros(n), hold]), angle, np.full(n, held)
    # the trial holds each torque sample until the next: use the interval's midpoint value
    held_torques = np.vstack([(torques[:-1] + torques[1:]) / 2, torques[-1:]])
    result = simulate(subject, Trial(time=time, hip_angle=hip, knee_angle=knee, levels=np.zeros((n, 4)),
                                     torques=held_torques), max_step=dt)
    free, other = (result.knee_angle, result.hip_angle) if joint == "knee" else (result.hip_angle, result.knee_angle)
    # what is left is the hold of the torque samples (1e-6 rad; 1e-5 against the knee's stiff stop)
    assert np.max(np.abs(free - angle)) < 1e-4
    assert np.max(np.abs(other - held)) < 1e-4


def test_gravity_and_inertia_are_eq5s(subject):
    m_s, d_s, j_s = subject.shank.mass, subject.shank.com, subject.shank.inertia
    m_t, d_t, j_t, l_t = subject.thigh.mass, subject.thigh.com, subject.thigh.inertia, subject.thigh.length
    g = subject.gravity
    assert J.inertia(subject, "knee") == pytest.approx(m_s * d_s ** 2 + j_s)
    assert J.inertia(subject, "hip", 0.0) == pytest.approx(m_t * d_t ** 2 + j_t + m_s * (l_t + d_s) ** 2 + j_s)
    angles = np.array([-0.2, 0.4, 1.3])
    np.testing.assert_allclose(J.gravity_torque(subject, "knee", angles, 0.5), m_s * g * d_s * np.sin(angles - 0.5))
    np.testing.assert_allclose(J.gravity_torque(subject, "hip", angles, 0.0),
                               (m_t * d_t + m_s * (l_t + d_s)) * g * np.sin(angles))


# --- pull ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("joint, held", [("knee", 0.0), ("knee", np.pi / 2), ("hip", 0.0)])
def test_pull_recovers_eq7(subject, joint, held):
    truth, angle, torque, velocity = pull_data(subject, joint, seed=0, held=held)
    fit = fit_pull(subject, joint, angle, torque, velocity, other_angle=held)
    assert_recovered(fit.estimate, PULL_TRUTH[joint])
    assert fit.estimate.rms == pytest.approx(0.3, rel=0.15)
    grid = np.linspace(*PULL_RANGE[joint], 100)  # the curve is much better known than its coefficients
    assert np.max(np.abs(J.passive_torques(fit.subject, joint, grid) - J.passive_torques(truth, joint, grid))) < 0.3
    assert fit.estimate.collinear(), "Eq. 7's coefficients overlap; the fit must report it"
    assert fit.changed == (f"passive.{joint}.stiffness",)


def test_pull_intervals_cover_the_truth(subject):
    inside = []
    for seed in range(20):
        _, angle, torque, velocity = pull_data(subject, "knee", seed=100 + seed)
        estimate = fit_pull(subject, "knee", angle, torque, velocity).estimate
        inside += [estimate.interval(n)[0] <= v <= estimate.interval(n)[1] for n, v in PULL_TRUTH["knee"].items()]
    assert np.mean(inside) >= 0.85, f"95 % intervals covered the truth in only {np.mean(inside):.0%} of cases"


def test_pull_refuses_noise(subject):
    angle = np.linspace(0.2, 1.2, 100)
    torque = J.gravity_torque(subject, "knee", angle) + np.random.default_rng(0).normal(0.0, 0.3, angle.size)
    with pytest.raises(UserError, match="no passive stiffness"):
        fit_pull(subject, "knee", angle, torque)


# --- drop ----------------------------------------------------------------------------------------

def test_second_order_fit_recovers_a_damped_oscillation():
    time = np.arange(0.0, 4.0, 0.01)
    truth = {"offset": 1.3, "magnitude": -0.15, "natural_frequency": 6.0, "damping_ratio": 0.1}
    quadrature = truth["magnitude"] * 0.1 / np.sqrt(1 - 0.01)  # released from rest
    clean = second_order_response(time, truth["offset"], truth["magnitude"], quadrature, 6.0, 0.1)
    angle = clean + np.random.default_rng(4).normal(0.0, np.radians(0.5), time.size)
    estimate = fit_second_order(time, angle)
    assert_recovered(estimate, truth)
    assert estimate.rms == pytest.approx(np.radians(0.5), rel=0.15)


@pytest.mark.parametrize("case", DROP_CASES)
def test_drop_model_fit_recovers_viscosity_and_stiffness(subject, case):
    joint, held, values, _ = DROP_CASES[case]
    truth, time, angle = drop_data(subject, case, seed=0)
    fit = fit_drop(subject, joint, time, angle, other_angle=held)
    assert_recovered(fit.model, values)
    assert fit.model.rms == pytest.approx(np.radians(0.5), rel=0.15)
    assert set(fit.changed) == {f"passive.{joint}.stiffness", f"passive.{joint}.viscosity"}
    # (a): the linearised viscosity matches; the effective stiffness is the one about the offset
    # (a) is a linear model of a nonlinear swing: unbiased for small swings (40 draws of knee-small:
    # mean 0.4496, sd 0.014), +2 % for the large one; (b) is the fit held to the 5 %/interval rule
    assert fit.effective["viscosity"] == pytest.approx(values["viscosity"], rel=0.10)
    effective = fit.effective["passive_stiffness"]
    if case == "knee-small":  # a small swing: the local stiffness at the equilibrium
        assert effective == pytest.approx(J.passive_stiffness(truth, joint, fit.second_order["offset"]), rel=0.05)
    else:  # a large swing averages the nonlinear stiffness over the angles it visits
        local = [J.passive_stiffness(truth, joint, x) for x in np.linspace(angle.min(), angle.max(), 50)]
        assert min(local) < effective < max(local)


def test_drop_intervals_cover_the_truth(subject):
    """One draw of the coverage sweep (seed 200, the first of benchmarks/bench_identify.py's ten,
    which must cover the truth in at least 80 % of 30 intervals; 97 % when it moved there): each
    of the three 95 % intervals holds its truth, with no 5 % allowance (assert_recovered's)."""
    joint, held, values, _ = DROP_CASES["knee-supine"]
    _, time, angle = drop_data(subject, "knee-supine", seed=200)
    model = fit_drop(subject, joint, time, angle, other_angle=held).model
    outside = {n: (v, model.interval(n)) for n, v in values.items()
               if not model.interval(n)[0] <= v <= model.interval(n)[1]}
    assert not outside, f"truth outside the 95 % interval: {outside}"


def test_drop_fits_the_shank_inertia_when_the_stiffness_is_known(subject):
    truth = J.with_parameters(subject, "knee", {"viscosity": 0.45, "inertia": 0.12})
    time = np.arange(0.0, 5.0, 0.01)
    angle = J.pendulum(truth, "knee", time, 1.0, 0.0, np.pi / 2)[0]
    angle = angle + np.random.default_rng(5).normal(0.0, np.radians(0.5), time.size)
    fit = fit_drop(subject, "knee", time, angle, other_angle=np.pi / 2, free=("viscosity", "inertia"))
    assert_recovered(fit.model, {"viscosity": 0.45, "inertia": 0.12})
    assert "shank.inertia" in fit.changed
    assert fit.subject.shank.inertia == pytest.approx(fit.model["inertia"])
    # (a) with the stiffness assumed (gravity + the known passive stiffness) measures the inertia
    stiff = fit_drop(subject, "knee", time, angle, other_angle=np.pi / 2, assume="stiffness")
    expected = J.inertia(truth, "knee")
    assert stiff.effective["inertia"] == pytest.approx(expected, rel=0.05)


def test_pull_then_drop_recovers_the_viscosity(subject):
    """The workflow: a pull (with the model's viscosity), then a drop with the pull's stiffness
    kept (free = viscosity), then the pull again with the drop's viscosity."""
    truth = J.with_parameters(subject, "knee", {**PULL_TRUTH["knee"], "viscosity": 0.45})
    rng = np.random.default_rng(0)
    low, high = PULL_RANGE["knee"]
    angle = np.linspace(low, high, 400)
    velocity = np.full(angle.size, (high - low) / 8.0)
    torque = (J.passive_torques(truth, "knee", angle, velocity) + J.gravity_torque(truth, "knee", angle)
              + rng.normal(0.0, 0.3, angle.size))
    time = np.arange(0.0, 5.0, 0.01)
    swing = J.pendulum(truth, "knee", time, 0.6, 0.0, np.pi / 2)[0] + rng.normal(0.0, np.radians(0.5), time.size)
    pulled = fit_pull(subject, "knee", angle, torque, velocity).subject
    dropped = fit_drop(pulled, "knee", time, swing, other_angle=np.pi / 2, free=("viscosity",))
    assert_recovered(dropped.model, {"viscosity": 0.45})
    assert dropped.model.rms == pytest.approx(np.radians(0.5), rel=0.15)
    assert dropped.subject.passive.knee.stiffness == pulled.passive.knee.stiffness
    again = fit_pull(dropped.subject, "knee", angle, torque, velocity)
    assert again.viscosity == dropped.model["viscosity"]
    assert_recovered(again.estimate, PULL_TRUTH["knee"])


@pytest.mark.parametrize("kind", ["noise", "overdamped", "short"])
def test_drop_refuses_data_without_a_swing(kind):
    time = np.arange(0.0, 5.0, 0.01)
    noise = np.random.default_rng(1).normal(0.0, np.radians(0.5), time.size)
    if kind == "noise":
        angle, message = 1.0 + 6 * noise, "no damped oscillation"
    elif kind == "overdamped":
        angle, message = 1.0 + 0.3 * np.exp(-2.0 * time) + noise, "does not oscillate"
    else:
        time = time[:50]
        angle, message = second_order_response(time, 1.3, -0.2, 0.0, 6.0, 0.08) + noise[:50], "too short"
    with pytest.raises(UserError, match=message):
        fit_second_order(time, angle)


# --- isokinetic ----------------------------------------------------------------------------------

@pytest.mark.parametrize("muscle", ISO_TRUTH)
def test_isokinetic_recovers_eq3_and_eq4(subject, muscle):
    angle, velocity, torque = isokinetic_data(muscle, seed=0)
    fit = fit_isokinetic(subject, muscle, angle, velocity, torque, 0.8)
    a, b = ISO_TRUTH[muscle]
    assert fit.b2_fitted
    assert_recovered(fit.torque_angle, dict(zip(("a0", "a1", "a2"), a)))
    assert_recovered(fit.torque_velocity, dict(zip(("b1", "b2"), b)))
    assert fit.subject.muscles.muscle(muscle).torque_angle == tuple(fit.torque_angle.values)
    assert fit.subject.muscles.muscle(muscle).torque_velocity == (fit.b1, fit.b2)


def test_isokinetic_without_lengthening_keeps_b2(subject):
    angle, velocity, torque = isokinetic_data("knee_extensor", seed=0, eccentric=False)
    fit = fit_isokinetic(subject, "knee_extensor", angle, velocity, torque, 0.8)
    assert not fit.b2_fitted
    assert fit.b2 == subject.muscles.knee_extensor.torque_velocity[1]
    assert fit.torque_velocity.names == ("b1",)
    assert_recovered(fit.torque_velocity, {"b1": 0.3})


def test_isokinetic_refuses_a_reversed_velocity_sign(subject):
    angle, velocity, torque = isokinetic_data("knee_extensor", seed=1, eccentric=False)
    with pytest.raises(UserError, match="velocity's sign"):
        fit_isokinetic(subject, "knee_extensor", angle, -velocity, torque, 0.8)


def test_the_cli_knows_every_muscle():
    from fesloop.commands.fit import _MUSCLES

    assert _MUSCLES == MUSCLES


# --- the CLI: written subject files --------------------------------------------------------------

def _flatten(table, prefix=""):
    out = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        out.update(_flatten(value, name + ".") if isinstance(value, dict) else {name: value})
    return out


@pytest.fixture(scope="module")
def good_runs(tmp_path_factory, subject):
    """Good data for each experiment through the CLI: {name: (result, out toml, json, png)}."""
    folder = tmp_path_factory.mktemp("fit_good")
    _, angle, torque, velocity = pull_data(subject, "knee", seed=41)
    pull = write_csv(folder / "pull.csv", angle=angle, torque=torque, velocity=velocity)
    _, time, swing = drop_data(subject, "knee-supine", seed=42)
    drop = write_csv(folder / "drop.csv", time=time, angle=swing)
    angle, velocity, torque = isokinetic_data("knee_extensor", seed=43)
    iso = write_csv(folder / "iso.csv", angle=angle, velocity=velocity, torque=torque, level=np.full(angle.size, 0.8))
    jobs = {"pull": ["pull", pull, "--joint", "knee"],
            "pull-viscosity": ["pull", pull, "--joint", "knee", "--viscosity", "0.3"],
            "drop": ["drop", drop, "--joint", "knee", "--hip-angle", repr(np.pi / 2)],
            "isokinetic": ["isokinetic", iso, "--muscle", "knee_extensor"]}
    runs = {}
    for name, arguments in jobs.items():
        out, report, figure = folder / f"{name}.toml", folder / f"{name}.json", folder / f"{name}.png"
        runs[name] = ([*arguments, "--model", DEFAULT, "--out", out, "--json", report, "--plot", figure],
                      out, report, figure)
    return {name: (cli("fit", *job[0]), *job[1:]) for name, job in runs.items()}


EXPECTED_CHANGES = {"pull": {"passive.knee.stiffness"},
                    "pull-viscosity": {"passive.knee.stiffness", "passive.knee.viscosity"},
                    "drop": {"passive.knee.stiffness", "passive.knee.viscosity"},
                    "isokinetic": {"muscles.knee_extensor.torque_angle", "muscles.knee_extensor.torque_velocity"}}


def _fitted_errors(name: str, summary: dict) -> dict[str, dict]:
    """Subject parameter name -> the JSON's entry (value, stderr, at_bound) of each fitted value."""
    if name.startswith("pull"):
        return {f"passive.knee.{c}": summary["fit"]["parameters"][c] for c in ("c1", "c2", "c3", "c4", "c5", "c6")}
    if name == "drop":
        return {f"passive.knee.{n}": summary["model_fit"]["parameters"][n] for n in ("viscosity", "c5", "c6")}
    out = {f"muscles.knee_extensor.{a}": summary["torque_angle"]["parameters"][a] for a in ("a0", "a1", "a2")}
    names = ("b1", "b2") if summary["b2_fitted"] else ("b1",)
    return out | {f"muscles.knee_extensor.{b}": summary["torque_velocity"]["parameters"][b] for b in names}


@pytest.mark.parametrize("name", EXPECTED_CHANGES)
def test_fit_writes_a_subject_that_differs_only_in_the_fitted_keys(good_runs, name):
    result, out, report, figure = good_runs[name]
    assert result.returncode == 0, result.stderr
    assert "95 % interval" in result.stdout
    fitted = load_subject(out)  # loads and validates
    assert fitted.name == load_subject(DEFAULT).name
    before = _flatten(tomllib.loads(DEFAULT.read_text(encoding="utf-8")))
    after = _flatten(tomllib.loads(out.read_text(encoding="utf-8")))
    # the --model file's comments are kept (tomlkit), the values are the fit's
    comments = [line for line in DEFAULT.read_text(encoding="utf-8").splitlines() if line.startswith("#")]
    assert comments and all(line in out.read_text(encoding="utf-8").splitlines() for line in comments)
    # the fit's standard errors, in the [uncertainty] table, are the JSON's stderr of each value it fitted
    summary = json.loads(report.read_text(encoding="utf-8"))
    errors = {f"uncertainty.{key}": entry["stderr"] for key, entry in _fitted_errors(name, summary).items()
              if entry["stderr"] is not None and not entry["at_bound"]}
    assert errors and set(after) - set(before) == set(errors)
    assert all(after[key] == error for key, error in errors.items()), (errors, after)
    assert set(before) == set(after) - set(errors)
    changed = {key for key in before if before[key] != after[key]}
    if name == "pull-viscosity":  # the model's viscosity was 0.3 already: written, unchanged
        assert changed == {"passive.knee.stiffness"}
    else:
        assert changed == EXPECTED_CHANGES[name]
    assert set(summary["changed"]) == EXPECTED_CHANGES[name]
    if name == "drop":
        assert after["passive.knee.viscosity"] == summary["model_fit"]["parameters"]["viscosity"]["value"]
    assert figure.stat().st_size > 10_000


def test_fit_json_has_the_values_and_intervals(good_runs):
    drop = json.loads(good_runs["drop"][2].read_text(encoding="utf-8"))
    for name, true in DROP_CASES["knee-supine"][2].items():
        entry = drop["model_fit"]["parameters"][name]
        assert entry["ci95"][0] < entry["value"] < entry["ci95"][1]
        assert abs(entry["value"] - true) <= 0.05 * abs(true) or entry["ci95"][0] <= true <= entry["ci95"][1]
    iso = json.loads(good_runs["isokinetic"][2].read_text(encoding="utf-8"))
    assert iso["b2_fitted"] is True
    assert iso["torque_velocity"]["parameters"]["b1"]["value"] == pytest.approx(0.3, rel=0.05)
    pull = json.loads(good_runs["pull"][2].read_text(encoding="utf-8"))
    assert pull["fit"]["collinear"], "the pull fit must report its collinear coefficients"


# --- the CLI: bad files --------------------------------------------------------------------------

def _bad_cases(subject):
    _, angle, torque, velocity = pull_data(subject, "knee", seed=51)
    _, time, swing = drop_data(subject, "knee-supine", seed=52)
    iso_angle, iso_velocity, iso_torque = isokinetic_data("knee_extensor", seed=53)
    static = iso_velocity == 0
    pull = ["pull", "--joint", "knee"]
    drop = ["drop", "--joint", "knee", "--hip-angle", "1.5708"]
    iso = ["isokinetic", "--muscle", "knee_extensor"]
    # name: (columns, arguments, words the one-line message must contain)
    return {
        "pull-missing-torque": (dict(angle=angle, velocity=velocity), pull, ["'torque'", "missing"]),
        "pull-unknown-column": (dict(angle=angle, torque=torque, velocty=velocity), pull, ["'velocty'", "velocity"]),
        "pull-too-few-rows": (dict(angle=angle[::40], torque=torque[::40]), pull, ["rows"]),
        "pull-flat-angle": (dict(angle=np.full(400, 0.5), torque=torque), pull, ["'angle'", "flat"]),
        "pull-degrees": (dict(angle=np.degrees(angle), torque=torque), pull, ["'angle'", "degrees"]),
        "pull-noise": (dict(angle=angle, torque=J.gravity_torque(subject, "knee", angle)
                            + np.random.default_rng(0).normal(0, 0.3, angle.size)), pull, ["'torque'", "noise"]),
        "pull-nan": ("angle,torque\n0.1,1.0\n0.2,nan\n", pull, ["'torque'", "row 3", "finite"]),
        "drop-missing-time": (dict(angle=swing), drop, ["'time'", "missing"]),
        "drop-flat": (dict(time=time, angle=np.full(time.size, 1.3)), drop, ["'angle'", "flat"]),
        "drop-too-short": (dict(time=time[:40], angle=swing[:40]), drop, ["'time'", "too short"]),
        "drop-no-swing": (dict(time=time, angle=1.3 + 0.3 * np.exp(-2.0 * time)), drop, ["'angle'", "oscillat"]),
        "drop-time-backwards": (dict(time=time[::-1], angle=swing), drop, ["'time'", "increasing"]),
        "iso-no-isokinetic": (dict(angle=iso_angle[static], velocity=iso_velocity[static],
                                   torque=iso_torque[static]), iso, ["'velocity'", "isokinetic rows"]),
        "iso-two-angles": (dict(angle=np.r_[np.full(6, 0.5), np.full(6, 1.0), iso_angle[~static]],
                                velocity=np.r_[np.zeros(12), iso_velocity[~static]],
                                torque=np.r_[np.full(6, 40.0), np.full(6, 50.0), iso_torque[~static]]), iso,
                           ["'angle'", "3 or more angles"]),
        "iso-bad-level": (dict(angle=iso_angle, velocity=iso_velocity, torque=iso_torque,
                               level=np.full(iso_angle.size, 80.0)), iso, ["'level'", "(0, 1]"]),
    }


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory, subject):
    """Each bad experiment file and the `fit` arguments for it: {case: (path, arguments, words)}."""
    folder = tmp_path_factory.mktemp("fit_bad")
    cases = _bad_cases(subject)
    assert set(cases) == set(BAD_CASES)
    jobs = {}
    for name, (columns, arguments, words) in cases.items():
        path = folder / f"{name}.csv"
        if isinstance(columns, str):
            path.write_text(columns, encoding="utf-8")
        else:
            write_csv(path, **columns)
        jobs[name] = (path, [arguments[0], path, *arguments[1:], "--out", folder / f"{name}.toml"], words)
    return jobs


BAD_CASES = ("pull-missing-torque", "pull-unknown-column", "pull-too-few-rows", "pull-flat-angle", "pull-degrees",
             "pull-noise", "pull-nan", "drop-missing-time", "drop-flat", "drop-too-short", "drop-no-swing",
             "drop-time-backwards", "iso-no-isokinetic", "iso-two-angles", "iso-bad-level")


@pytest.mark.parametrize("case", BAD_CASES)
def test_bad_data_exits_2_with_one_line(bad_files, capsys, case):
    """`fesloop fit` in-process (the console script's exit status: test_bad_options_exit_2)."""
    from fesloop.cli import main

    path, arguments, words = bad_files[case]
    code = main(["fit", *map(str, arguments)])
    out, err = capsys.readouterr()
    assert code == 2, (code, out, err)
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if not is_progress_line(line)]  # a long fit's progress
    assert len(lines) == 1, err
    assert str(path) in lines[0], lines[0]
    for word in words:
        assert word in lines[0], f"{word!r} not in {lines[0]!r}"
    assert not (path.parent / f"{case}.toml").exists(), "a refused fit must not write a subject file"


def test_bad_options_exit_2():
    result = cli("fit", "pull", "x.csv", "--joint", "ankle")  # argparse's exit 2, in this process
    assert result.returncode == 2 and "--joint" in result.stderr
    result = cli("fit", "isokinetic", "x.csv", "--muscle", "quadriceps")
    assert result.returncode == 2 and "--muscle" in result.stderr
    result = run_cli("fit", "pull", REPO / "missing.csv", "--joint", "knee")
    assert result.returncode == 2 and "missing.csv" in result.stderr and "not found" in result.stderr
