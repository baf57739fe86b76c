"""`fesloop discover` on trials in which an effect is hidden (tests/hidden_legs.py).

The truth legs carry effects written independently of `fesloop.leg.effects`, in our forms and
in other functional forms; the trials carry 0.5 deg of goniometer noise and no hint of the
effect. Held-out trials (other poses and stimulation patterns) are never given to discover:
the gap on them is measured by simulating M and M2.

Each case runs discover once (10-60 s here), so the sweeps over seeds and forms live in
benchmarks/bench_discover.py (`--sweep ours|null|other|mismatch|pairs`, with the floors these tests
once held: at most 1 of 20 clean seeds names an effect; every other form, every mismatched form
and both pairs named with the held-out gap halved); the tests keep representative cases of each.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

import hidden_legs
from conftest import cli

pytestmark = pytest.mark.slow

# the catalogue: every one is a candidate of the first round
OUR_FORMS = ("fatigue", "fatigue_reserve", "stretch_reflex", "passive_hysteresis", "joint_friction",
             "recruitment_nonlinearity")
# named through the CLI: a hysteresis (a memory of the path) and a friction (a velocity term);
# all six: --sweep ours (and --confusion). A fatigue (a state of its own) is named in
# test_discover_names_an_effect_of_another_functional_form, from another author's states
NAMED_THROUGH_CLI = ("passive_hysteresis", "joint_friction")
# a fatigue with other states than ours; all six other forms: --sweep other
OTHER_FORMS = ("fatigue_three_compartment",)
# a reflex (delayed, velocity-driven) under mismatch; all six: --sweep mismatch
MISMATCHED_FORMS = ("stretch_reflex",)


def _gap_deg(subject, paths) -> float:
    """RMS gap, deg, hip and knee pooled, of `subject` simulated on the trials at `paths`."""
    from fesloop.leg import read_trial

    return hidden_legs.model_gap_deg(subject, [read_trial(p) for p in paths])


def _discover(truth, seed, directory: Path, mismatch: float = 0.0):
    """discover (Python API) on the truth's fit set: (discovery, held-out paths)."""
    from fesloop.analysis.discover import discover, load_trials
    from fesloop.leg import load_subject

    fit, heldout = hidden_legs.make_trials(truth, seed, directory, mismatch=mismatch)
    return discover(load_subject("default"), load_trials(fit)), heldout


def _simulate_cli(model: Path, trial: Path, tmp: Path) -> dict:
    summary = tmp / f"{model.stem}-{trial.stem}.json"
    completed = cli("simulate", "--model", model, "--trial", trial, "--json", summary)
    assert completed.returncode == 0, completed.stderr
    return json.loads(summary.read_text())


def _pooled_gap_cli(model: Path, trials, tmp: Path) -> float:
    """The held-out gap as `fesloop simulate` reports it (per joint RMS, pooled by samples)."""
    squares = count = 0.0
    for trial in trials:
        summary = _simulate_cli(model, trial, tmp)
        n = summary["samples"]
        squares += n * (summary["rms_deg"]["hip"] ** 2 + summary["rms_deg"]["knee"] ** 2)
        count += 2 * n
    return float(np.sqrt(squares / count))


EVIDENCE = "joint_friction"  # the run whose report and figures test_the_report_and_figures_show_the_evidence reads


@pytest.fixture(scope="module")
def cli_discovery(tmp_path_factory):
    """`fesloop discover` (default model, two held-out trials; figures for EVIDENCE) on one of
    our forms at seed 0, run once per form and read by every test that asks for it:
    truth -> (completed, fit paths, held-out paths, M2 path, report dict, figures folder)."""
    runs = {}

    def run(truth):
        if truth not in runs:
            directory = tmp_path_factory.mktemp(truth)
            fit, heldout = hidden_legs.make_trials(truth, 0, directory / "trials")
            out, report, figures = directory / "M2.toml", directory / "R.json", directory / "figures"
            drawn = ["--figures", figures] if truth == EVIDENCE else []
            completed = cli("discover", "--out", out, "--report", report, *drawn, "--holdout", *heldout[:2],
                            "--", *fit)
            assert completed.returncode == 0, completed.stderr + completed.stdout
            runs[truth] = (completed, fit, heldout, out, json.loads(report.read_text()), figures)
        return runs[truth]
    return run


@pytest.mark.parametrize("truth", NAMED_THROUGH_CLI)
def test_discover_names_the_hidden_effect_and_halves_the_held_out_gap(truth, cli_discovery, tmp_path, repo):
    _, _, heldout, out, data, _ = cli_discovery(truth)
    assert data["effect"] == truth and data["effects"] == [truth], data["rounds"]
    assert data["gap_after_deg"] < 0.5 * data["gap_before_deg"]
    names = {c["name"] for c in data["candidates"] if c["round"] == 1}
    assert names == set(OUR_FORMS)
    assert f"[effects.{truth}]" in out.read_text()
    model = repo / "subjects" / "default.toml"
    before, after = _pooled_gap_cli(model, heldout, tmp_path), _pooled_gap_cli(out, heldout, tmp_path)
    assert after <= 0.5 * before, (before, after)


@pytest.mark.parametrize("truth", OTHER_FORMS)
def test_discover_names_an_effect_of_another_functional_form(truth, tmp_path):
    discovery, heldout = _discover(truth, 1, tmp_path)
    expected = hidden_legs.TRUTHS[truth]
    assert discovery.effects[:1] == (expected,), [(r.winner, r.note) for r in discovery.selection.rounds]
    assert _gap_deg(discovery.result, heldout) <= 0.5 * _gap_deg(discovery.model, heldout)


@pytest.mark.parametrize("truth", MISMATCHED_FORMS)
def test_discover_names_the_effect_despite_a_few_percent_of_parameter_mismatch(truth, tmp_path):
    discovery, heldout = _discover(truth, 2, tmp_path, mismatch=0.03)
    assert discovery.effects[:1] == (truth,), [(r.winner, r.note) for r in discovery.selection.rounds]
    assert _gap_deg(discovery.result, heldout) <= 0.5 * _gap_deg(discovery.model, heldout)


def test_no_hidden_effect_gives_none_and_leaves_the_model_as_it_was(tmp_path):
    """One clean seed (the first of the null sweep: 20 seeds, at most 1 naming an effect, is
    `bench_discover.py --sweep null`)."""
    from fesloop.leg import dump_subject, load_subject

    discovery, _ = _discover("none", 100, tmp_path)
    assert discovery.effects == (), [(r.winner, r.note) for r in discovery.selection.rounds]
    assert dump_subject(discovery.result) == dump_subject(load_subject("default"))
    # none, and why: the residual is the noise and no base parameter left its prior
    assert discovery.verdict == "none", (discovery.noise_check, discovery.violations)
    assert discovery.noise_check["consistent"] and discovery.noise_check["excess_rms_deg"] < 0.1
    assert discovery.violations == [] and discovery.term is None


# the other pair (fatigue with joint friction, twice this one's time): --sweep pairs
@pytest.mark.parametrize("pair", [("stretch_reflex", "recruitment_nonlinearity")])
def test_two_hidden_effects_are_both_found(pair, tmp_path):
    discovery, heldout = _discover(pair, 3, tmp_path)
    assert set(discovery.effects) == set(pair), [(r.winner, r.note) for r in discovery.selection.rounds]
    assert _gap_deg(discovery.result, heldout) <= 0.5 * _gap_deg(discovery.model, heldout)


# the fit trials of the absorbed-friction case: the drops and the hip bursts, 70 s of the 230
ABSORBED_TRIALS = ("fit_01_drop", "fit_02_drop", "fit_03_drop", "fit_04_knee_drop", "fit_08_hip_bursts")


def test_a_velocity_dependent_effect_the_base_refit_absorbs_is_unexplained_never_none(tmp_path, repo):
    """The overclaim of issue 13: a friction hidden in the trials and no candidate for it (here
    only fatigue is a candidate). The base refit absorbs it into a viscosity (the hip's, 6.7x
    its start here), no candidate passes, and discover once answered "none". Now: the residual
    fails the noise test, the viscosity's prior violation is reported as a velocity-dependent
    torque's evidence, and a term proposed from the data (the friction's tanh at the hip, -2.5 N m
    in the truth) passes the held-out test, also refitted in its model form, and is written into
    M2 as [[terms]]: `unexplained` plus the term, never `none`; M2 shrinks the held-out gap."""
    fit, heldout = hidden_legs.make_trials("joint_friction", 0, tmp_path / "trials")
    fit = [p for p in fit if p.stem in ABSORBED_TRIALS]
    out, report = tmp_path / "M2.toml", tmp_path / "R.json"
    completed = cli("discover", "--out", out, "--report", report, "--candidates", "fatigue", "--", *fit)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    data = json.loads(report.read_text(encoding="utf-8"))
    assert data["effect"] == "unexplained" and "term:hip:direction" in data["effects"], data["effects"]
    assert all(e.startswith("term:") for e in data["effects"])  # no catalogue effect named
    assert not data["noise_test"]["consistent"] and data["noise_test"]["excess_rms_deg"] > 0.5
    absorbed = [v for v in data["prior_violations"] if v["parameter"].endswith("_viscosity")]
    assert absorbed and all(v["z"] > 3 and v["mimics"] == "velocity-dependent torque" and "joint_friction" in v["effects"]
                            for v in absorbed), data["prior_violations"]
    where = data["unexplained"]
    assert {e["trial"] for e in where["trials_and_joints_above_noise"]} >= {"fit_01_drop", "fit_03_drop"}
    assert where["correlations"] and where["excess_rms_deg"] > 0.5
    term = data["proposed_term"]
    hip = [t for t in term["terms"] if t["joint"] == "hip" and t["feature"] == "direction"]
    assert term["passes"] and len(hip) == 1, term
    assert -3.2 < hip[0]["coefficient"] < -1.5 and hip[0]["ci95"][1] < 0.0, hip
    assert "tanh(omega_hip / 0.05 rad/s)" in term["equation"]["hip"] and "N m" in term["equation"]["hip"]
    assert term["heldout_gain"] >= 0.05 and term["p_value"] < 0.01
    # refitted in its model form (the features of the simulated state), it passes again
    form = term["model_form"]
    modelled = [t for t in form["terms"] if t["joint"] == "hip" and t["feature"] == "direction"]
    assert form["written"] and form["passes"] and len(modelled) == 1, form
    assert -3.2 < modelled[0]["coefficient"] < -1.5 and modelled[0]["ci95"][1] < 0.0, modelled
    assert form["heldout_gain"] >= 0.05 and form["p_value"] < 0.01
    text = completed.stdout
    assert text.startswith("discover: unexplained") and "no missing effect" not in text
    assert "prior violated: base." in text and "proposed term at the hip: tau_hip = " in text
    assert f"written into {out} as [[terms]]" in text
    # M2 holds the terms as [[terms]] (tomllib reads them as written), no catalogue effect
    from fesloop.leg import load_subject

    written = tomllib.loads(out.read_text(encoding="utf-8"))
    assert "effects" not in written
    assert [(t["joint"], t["feature"]) for t in written["terms"]] == [(t["joint"], t["feature"]) for t in form["terms"]]
    assert [t["coefficient"] for t in written["terms"]] == pytest.approx([t["coefficient"] for t in form["terms"]])
    m2 = load_subject(out)
    assert [f"term:{t.joint}:{t.feature}" for t in m2.terms] == data["effects"]
    # simulated on the held-out trials (never given to discover) M2 shrinks the gap, and the
    # term is what shrinks it: M2 without it is worse
    import dataclasses

    given, result = _gap_deg(load_subject("default"), heldout), _gap_deg(m2, heldout)
    without = _gap_deg(dataclasses.replace(m2, terms=()), heldout)
    print(f"held-out gap: given {given:.3f} deg, M2 {result:.3f} deg, M2 without its terms {without:.3f} deg")
    assert result < 0.5 * given and result < without, (given, result, without)  # 5.7 -> 0.52 deg here


def test_physics_in_no_catalogue_is_unexplained_when_a_catalogue_effect_explains_only_part_of_it(tmp_path):
    """Moment arms that change with the knee angle (hidden_legs' moment_arm_change, in no
    catalogue): a joint friction passes the selection's tests (significant, held-out error 5 %
    lower) and discover once named it, the held-out gap going only 4.16 -> 3.41 deg. The named
    effects are now accepted only if the residual is the noise or they remove a third of the
    refitted base model's leave-one-trial-out error above the noise: here neither (9 %), so `unexplained`, the model as given,
    the friction reported as a partial explanation, the term proposed from the baseline. Only the
    friction is a candidate (it is the one the full catalogue named here): one round, 40 % of
    the run, the rest the term's proposal; with drops and the staircase alone (80 s of the 230)
    the friction's screen is not significant and the case tests nothing, so all 8 trials."""
    fit, _ = hidden_legs.make_trials("moment_arm_change", 5, tmp_path / "trials")  # the benchmark's case
    out, report = tmp_path / "M2.toml", tmp_path / "R.json"
    completed = cli("discover", "--out", out, "--report", report, "--candidates", "joint_friction", "--", *fit)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    data = json.loads(report.read_text(encoding="utf-8"))
    # the selection named it; the acceptance refused it
    assert data["rounds"][0]["winner"] == "joint_friction", data["rounds"]
    assert data["effect"] == "unexplained" and data["effects"] == [], (data["effect"], data["acceptance"])
    assert not data["noise_test"]["consistent"]
    accepted = data["acceptance"]
    assert not accepted["accepted"] and accepted["explained_above_noise"] < accepted["min_explained"], accepted
    assert not accepted["residual_consistent_with_noise"]
    partial = data["partial"]
    assert [p["effect"] for p in partial] == ["joint_friction"], partial
    assert 0.5 < partial[0]["ratio"] < 1.0 and partial[0]["residual_consistent_with_noise"] is False
    assert partial[0]["heldout_rms_deg_after"] < partial[0]["heldout_rms_deg_before"]
    # the result is the baseline's: no friction parameter reported, the residual described, a term proposed
    assert not any(name.startswith("joint_friction.") for name in data["parameters"]), data["parameters"]
    assert data["unexplained"] and data["unexplained"]["excess_rms_deg"] > 0.5
    assert data["proposed_term"] is not None and data["proposed_term"]["regression"]
    assert "effects" not in tomllib.loads(out.read_text(encoding="utf-8"))
    text = completed.stdout
    assert text.startswith("discover: unexplained: joint_friction explains part of the misfit"), text
    assert "not accepted: joint_friction (round 1)" in text and "of the misfit above it" in text


def test_leave_one_trial_out_by_one_step_agrees_with_true_refits(tmp_path):
    """The held-out score's shortcut (one regularised Gauss-Newton step per fold) against
    refitting the model without each trial: per-trial held-out RMS within 10 % or 0.05 deg."""
    from fesloop.analysis.discover.engine import Engine, prepare
    from fesloop.analysis.discover.fit import fit_space, heldout_residuals, residuals_at
    from fesloop.analysis.discover.space import ModelSpace
    from fesloop.leg import load_subject, read_trial

    fit_paths, _ = hidden_legs.make_trials("fatigue", 4, tmp_path)
    trials = [prepare(read_trial(p)) for p in fit_paths]
    space = ModelSpace(load_subject("default"), ("fatigue",), refit_base=False)
    with Engine() as engine:
        fit = fit_space(engine, space, trials)
        shortcut = heldout_residuals(engine, fit, trials, space.null_values("fatigue", fit.values))
        for k, trial in enumerate(trials):
            rest = trials[:k] + trials[k + 1:]
            refit = fit_space(engine, space, rest, fit.values)
            exact = residuals_at(engine, space, refit.values, [trial])[0]
            exact_deg = np.degrees(np.sqrt(np.mean(exact ** 2)))
            shortcut_deg = np.degrees(np.sqrt(np.mean(shortcut[k] ** 2)))
            assert shortcut_deg == pytest.approx(exact_deg, rel=0.1, abs=0.05), trial.name


def test_a_simulation_asked_for_again_is_reused_only_when_every_input_is_the_same(tmp_path):
    """The engine's store of results: the same simulation asked for again (from another
    ModelSpace object of the same model too) is not run again and gives the same angles; a
    different parameter value, start state or external torque is simulated; what a caller
    gets it may write into without changing what the next one gets."""
    import dataclasses

    from fesloop.analysis.discover.engine import Engine, prepare
    from fesloop.analysis.discover.space import ModelSpace
    from fesloop.leg import load_subject, read_trial

    fit_paths, _ = hidden_legs.make_trials("fatigue", 7, tmp_path)
    trials = [prepare(read_trial(p)) for p in fit_paths[:2]]
    space = ModelSpace(load_subject("default"), ("fatigue",))
    values = space.start * (1.0 + 1e-7 * np.random.default_rng().standard_normal(space.start.size))  # new to the store
    with Engine(workers=2) as engine:
        first = engine.run((space, values, t) for t in trials)
        assert (engine.simulations, engine.reused) == (2, 0)
        first_copy = [a.copy() for a in first]
        first[0][:] = 0.0
        again = engine.run((ModelSpace(load_subject("default"), ("fatigue",)), values, t) for t in trials)
        assert (engine.simulations, engine.reused) == (2, 2)
        for a, b in zip(again, first_copy):
            np.testing.assert_array_equal(a, b)
        moved = values.copy()
        moved[0] *= 1.0 + 1e-6
        started = dataclasses.replace(trials[0], start=trials[0].start + np.array([1e-3, 0.0, 0.0, 0.0]))
        pushed = dataclasses.replace(trials[0], torques=trials[0].torques + 0.5)
        different = engine.run([(space, moved, trials[0]), (space, values, started), (space, values, pushed)])
        assert (engine.simulations, engine.reused) == (5, 2)
        for a in different:
            assert not np.array_equal(a, first_copy[0])
        full = engine.run([(space, values, trials[0])], full=True)[0]
        assert engine.simulations == 6  # the angles alone were stored: the states are simulated
        np.testing.assert_array_equal(full[:, 0:2], first_copy[0])
        twice = engine.run([(space, values, trials[1]), (space, values, trials[1])], full=True)
        assert engine.simulations == 7 and engine.reused == 3  # the same job twice in one call runs once


@pytest.mark.parametrize("effect, coarse", [("fatigue", True), ("passive_hysteresis", False)])
def test_a_fit_differences_at_the_coarse_step_only_where_it_agrees(tmp_path, effect, coarse):
    """A fit's Jacobian against forward differences at the fit's own step: a smooth model
    (fatigue) is differenced at the coarse step, within 1 %; a stiff one (hysteresis at its
    truth's fraction, where RK4 at 10 ms is off by 1000x) falls back to the fit's step."""
    from fesloop.analysis.discover.engine import Engine, prepare
    from fesloop.analysis.discover.fit import fit_space, jacobian, residuals_at
    from fesloop.analysis.discover.space import ModelSpace
    from fesloop.leg import load_subject, read_trial

    fit_paths, _ = hidden_legs.make_trials(effect, 4, tmp_path)
    trials = [prepare(read_trial(p)) for p in fit_paths]
    space = ModelSpace(load_subject("default"), (effect,), refit_base=True)
    with Engine() as engine:
        fit = fit_space(engine, space, trials, max_iterations=8)
        base = np.concatenate([r.ravel() for r in residuals_at(engine, space, fit.values, trials)])
        fine = jacobian(engine, space, fit.values, trials, base)
    error = np.linalg.norm(fit.jacobian - fine, axis=0) / np.linalg.norm(fine, axis=0)
    if coarse:
        assert 0.0 < error.max() < 0.01, dict(zip(space.names, error))
    else:
        assert error.max() == 0.0, dict(zip(space.names, error))


def test_the_report_and_figures_show_the_evidence(cli_discovery):
    completed, _, _, _, data, figures = cli_discovery(EVIDENCE)
    for key in ("effect", "effects", "gap_before_deg", "gap_after_deg", "candidates", "trials"):
        assert key in data
    winner = next(c for c in data["candidates"] if c["round"] == 1 and c["name"] == EVIDENCE)
    others = [c for c in data["candidates"] if c["round"] == 1 and c["name"] != EVIDENCE]
    assert winner["passes"] and winner["score"] < min(c["score"] for c in others if c["joint_fit"])
    # a candidate screened out was never refitted jointly: no held-out score, and its reason says why
    assert all(c["score"] is None and c["heldout_gain"] is None and c["reasons"][0].startswith("scree")
               for c in others if not c["joint_fit"])
    assert winner["params"]["knee_torque"]["ci95"][0] > 0.0
    held = [t for t in data["trials"] if t["heldout"]]
    assert len(held) == 2 and all(t["gap_after_leave_one_out_deg"] is None for t in held)
    assert data["heldout_gap_after_deg"] < 0.5 * data["heldout_gap_before_deg"]
    for t in data["trials"]:
        low, high = t["gap_after_ci95"]
        assert low <= t["gap_after_deg"] <= high
    # friction shows against the direction of motion in the base model's residual
    assert any(s["signal"] == "direction_of_motion" and s["signature"] for s in data["signatures"])
    assert sorted(p.name for p in figures.iterdir()) == ["angles.png", "gaps.png", "residuals.png",
                                                         "scoreboard.png", "signatures.png"]
    assert all(p.stat().st_size > 10_000 for p in figures.iterdir())
    assert "[" in completed.stderr and "round 1" in completed.stderr  # progress lines
