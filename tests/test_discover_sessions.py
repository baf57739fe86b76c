"""Recorded MCAP sessions as trials for `fesloop discover`, and the command's bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import cli, run_cli
from session_configs import write_config


@pytest.fixture(scope="module")
def fatigued_session(tmp_path_factory):
    """A 3 s lockstep session whose plant has a fatigue the controller does not know."""
    from fesloop.leg import EffectConfig, load_subject, save_subject

    directory = tmp_path_factory.mktemp("discover_session")
    truth = load_subject("default").with_effect(EffectConfig("fatigue", (("fatigue_rate", 0.2),)))
    subject_path = save_subject(truth, directory / "truth.toml")
    config = write_config(directory, "fatigued", mode="lockstep", duration_s=3.0)
    config.write_text(config.read_text().replace(str(Path(__file__).resolve().parent.parent / "subjects" / "default.toml"),
                                                 str(subject_path)))
    summary = directory / "summary.json"
    completed = run_cli("run", config, "--json", summary, timeout=240)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    return truth, Path(json.loads(summary.read_text())["recording"])


@pytest.mark.bus
def test_a_session_becomes_a_trial_that_reproduces_its_recording(fatigued_session):
    """Simulating the truth leg under the stimulation the session delivered gives back the
    recorded joint states (lockstep: the same one-tick hold), and the nominal leg does not."""
    from fesloop.analysis.discover import load_trials
    from fesloop.leg import load_subject, simulate

    truth, recording = fatigued_session
    (trial,) = load_trials([recording])
    assert trial.time.size >= 300 and trial.levels.max() > 0.05
    result = simulate(truth, trial)
    assert np.max(np.abs(result.knee_angle - trial.knee_angle)) < 1e-6
    assert np.max(np.abs(result.hip_angle - trial.hip_angle)) < 1e-6
    nominal = simulate(load_subject("default"), trial)
    assert np.max(np.abs(nominal.knee_angle - trial.knee_angle)) > 1e-3


@pytest.mark.bus
def test_discover_takes_sessions_and_csv_trials_together(fatigued_session, tmp_path, repo):
    _, recording = fatigued_session
    report = tmp_path / "R.json"
    completed = cli("discover", "--model", repo / "subjects" / "default.toml", "--out", tmp_path / "M2.toml",
                    "--report", report, "--candidates", "fatigue", "--no-refit", "--quiet",
                    recording, repo / "trials" / "example_alternation.csv")
    assert completed.returncode == 0, completed.stderr + completed.stdout
    data = json.loads(report.read_text())
    names = {t["name"]: t for t in data["trials"]}
    assert names[recording.stem]["samples"] >= 300
    assert names["example_alternation"]["samples"] > 0
    assert (tmp_path / "M2.toml").exists()


@pytest.mark.parametrize("options, expected", [
    (["--candidates", "fatigue,telepathy"], "--candidates: unknown effect 'telepathy'"),
    (["--max-effects", "0"], "--max-effects: expected at least 1"),
    (["--out", "{tmp}/no/such/folder/M2.toml"], "does not exist"),
    (["--report", "{tmp}"], "is a directory"),
    (["--model", "{tmp}/nope.toml"], "nope.toml"),
    (["{tmp}/missing.csv"], "missing.csv"),
    (["{tmp}/a.csv"], "two trials are named 'a'"),
])
def test_bad_input_is_exit_2_with_one_line_naming_it(options, expected, tmp_path, repo):
    source = (repo / "trials" / "example_alternation.csv").read_text()
    (tmp_path / "a.csv").write_text(source)
    (tmp_path / "b.csv").write_text(source)
    options = [o.replace("{tmp}", str(tmp_path)) for o in options]
    defaults = {"--out": str(tmp_path / "M2.toml"), "--report": str(tmp_path / "R.json")}
    for flag in list(defaults):
        if flag in options:
            del defaults[flag]
    args = ["discover", *[x for pair in defaults.items() for x in pair], *options, tmp_path / "a.csv", tmp_path / "b.csv"]
    completed = cli(*args)
    assert completed.returncode == 2, completed.stdout + completed.stderr
    assert "Traceback" not in completed.stderr
    assert expected in completed.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "M2.toml").exists()  # nothing written on a user error


def test_one_trial_is_not_enough(tmp_path, repo):
    """Through the console script in a process of its own: exit status 2 as a shell sees it."""
    completed = run_cli("discover", "--out", tmp_path / "M2.toml", "--report", tmp_path / "R.json",
                        repo / "trials" / "example_alternation.csv")
    assert completed.returncode == 2
    assert "at least two trials" in completed.stderr
