"""Bad subject files and bad trial files through the real CLI (`fesloop simulate`).

Every mistake must end the command with exit status 2 and exactly one line on stderr, with no
traceback, naming the file and the key, column or row. Each bad file differs from a good one
(checked to simulate fine, below) by the one mistake under test.

Where the code disagreed with docs/MODEL.md, docs/MODEL.md won: Eq. 4 caps g at b2 and has g = 1 when
isometric, which holds only for b2 >= 1, so a subject file with b2 < 1 is now rejected (it
used to be accepted and silently scaled the isometric torque of Eq. 3 by b2). A segment with
com = 0 and inertia = 0 makes Eq. 5's mass matrix singular and is rejected too.

Each case runs the CLI in-process (`fesloop.cli.main`, the function the console script calls),
so that a case costs milliseconds, not a second of interpreter start-up; a few cases at the end
run the real console script to prove its exit status and its stderr.
"""

from __future__ import annotations

import json
import math
import tomllib

import pytest

from conftest import REPO, run_cli
from fesloop.cli import main

DEFAULT_SUBJECT = REPO / "subjects" / "default.toml"

GOOD_TRIAL = ("time,hip_angle,knee_angle,u_knee_flexor,u_knee_extensor\n"
              "0.00,0.1,0.5,0.0,0.2\n"
              "0.01,0.1,0.5,0.0,0.2\n"
              "0.02,0.1,0.5,0.3,0.0\n"
              "0.03,0.1,0.5,0.3,0.0\n")


# --- a small TOML writer, so that a case can put any value (wrong types too) anywhere -------------

def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, float):
        return "nan" if math.isnan(value) else repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(value)


def _toml(data: dict, prefix: str = "") -> str:
    scalars = [f"{key} = {_value(value)}" for key, value in data.items() if not isinstance(value, dict)]
    lines = ([f"[{prefix}]"] if prefix and scalars else []) + scalars
    text = "\n".join(lines) + ("\n\n" if lines else "")
    for key, value in data.items():
        if isinstance(value, dict):
            text += _toml(value, f"{prefix}.{key}" if prefix else key)
    return text


def _default_data() -> dict:
    return tomllib.loads(DEFAULT_SUBJECT.read_text(encoding="utf-8"))


def _set(key, value):
    def change(data):
        *tables, last = key.split(".")
        for table in tables:
            data = data[table]
        data[last] = value
    return change


def _delete(key):
    def change(data):
        *tables, last = key.split(".")
        for table in tables:
            data = data[table]
        del data[last]
    return change


def _rename(key, new_name):
    def change(data):
        *tables, last = key.split(".")
        for table in tables:
            data = data[table]
        data[new_name] = data.pop(last)
    return change


# id -> (change to the parsed default subject, what the message must name)
SUBJECT_CASES = {
    "missing-key": (_delete("thigh.mass"), ["thigh.mass"]),
    "missing-table": (_delete("shank"), ["shank"]),
    "missing-muscle": (_delete("muscles.hip_extensor"), ["muscles.hip_extensor"]),
    "misspelt-key": (_rename("muscles.knee_extensor.delay", "dealy"), ["muscles.knee_extensor.dealy"]),
    "misspelt-top-level-key": (_rename("gravity", "gravty"), ["gravty"]),
    "misspelt-muscle": (_rename("muscles.knee_extensor", "knee_extensr"), ["muscles.knee_extensr"]),
    "misspelt-joint": (_rename("passive.knee", "knees"), ["passive.knees"]),
    "string-for-number": (_set("thigh.mass", "7.5"), ["thigh.mass"]),
    "string-in-list": (_set("muscles.knee_extensor.torque_angle", [30.0, "40", -20.0]),
                       ["muscles.knee_extensor.torque_angle[1]"]),
    "bool-for-number": (_set("shank.length", True), ["shank.length"]),
    "table-for-number": (_set("gravity", {"value": 9.81}), ["gravity"]),
    "number-for-list": (_set("passive.hip.stiffness", 1.0), ["passive.hip.stiffness"]),
    "mass-zero": (_set("shank.mass", 0.0), ["shank.mass"]),
    "mass-negative": (_set("thigh.mass", -7.5), ["thigh.mass"]),
    "com-beyond-length": (_set("thigh.com", 0.5), ["thigh.com"]),
    "com-negative": (_set("shank.com", -0.01), ["shank.com"]),
    "singular-segment": (lambda d: (_set("shank.com", 0.0)(d), _set("shank.inertia", 0.0)(d)), ["shank.inertia"]),
    "negative-delay": (_set("muscles.hip_flexor.delay", -0.01), ["muscles.hip_flexor.delay"]),
    "negative-viscosity": (_set("passive.knee.viscosity", -0.3), ["passive.knee.viscosity"]),
    "natural-frequency-zero": (_set("muscles.knee_flexor.natural_frequency", 0.0),
                               ["muscles.knee_flexor.natural_frequency"]),
    "natural-frequency-negative": (_set("muscles.knee_flexor.natural_frequency", -9.4),
                                   ["muscles.knee_flexor.natural_frequency"]),
    "nan-number": (_set("thigh.inertia", float("nan")), ["thigh.inertia"]),
    "nan-gravity": (_set("gravity", float("nan")), ["gravity"]),
    "nan-in-list": (_set("passive.hip.stiffness", [float("nan"), 2.0, 1.5, -5.0, 0.0, 0.0]),
                    ["passive.hip.stiffness[0]"]),
    "stiffness-too-short": (_set("passive.hip.stiffness", [0.2, 2.0, 1.5, -5.0, 0.0]), ["passive.hip.stiffness"]),
    "torque-angle-too-long": (_set("muscles.hip_flexor.torque_angle", [30.0, 0.0, -13.3, 1.0]),
                              ["muscles.hip_flexor.torque_angle"]),
    "torque-velocity-too-short": (_set("muscles.hip_flexor.torque_velocity", [-0.3]),
                                  ["muscles.hip_flexor.torque_velocity"]),
    # Eq. 4: g is capped at b2 and g = 1 when isometric, so b2 < 1 contradicts docs/MODEL.md
    "b2-below-one": (_set("muscles.knee_extensor.torque_velocity", [0.3, 0.8]),
                     ["muscles.knee_extensor.torque_velocity[1]"]),
    "empty-name": (_set("name", ""), ["name"]),
    "unknown-effect": (_set("effects", {"friction": {"hip_torque": 0.5}}), ["effects.friction"]),
    "unknown-effect-key": (_set("effects", {"fatigue": {"fatigue_rat": 0.1}}), ["effects.fatigue.fatigue_rat"]),
    "effect-value-out-of-range": (_set("effects", {"fatigue": {"fatigue_rate": -0.1}}),
                                  ["effects.fatigue.fatigue_rate"]),
}

# id -> (file content as bytes, what the message must name)
SUBJECT_TEXT_CASES = {
    "invalid-toml": (b'name = "x"\ngravity = = 9.81\n', ["line 2"]),
    "unclosed-table": (b'name = "x"\n[thigh\nmass = 1\n', ["line 2"]),
    "not-utf8": (b'name = "caf\xe9"\ngravity = 9.81\n', []),
}

# id -> (trial CSV text, what the message must name)
TRIAL_CASES = {
    "missing-column": ("time,hip_angle\n0,0\n0.01,0\n", ["'knee_angle'"]),
    "missing-time": ("hip_angle,knee_angle\n0,0\n0,0\n", ["'time'"]),
    "unknown-column": ("time,hip_angle,knee_angle,u_quadriceps\n0,0,0,0.1\n0.01,0,0,0.1\n", ["'u_quadriceps'"]),
    "misspelt-column": ("time,hip_angel,knee_angle\n0,0,0\n0.01,0,0\n", ["'hip_angel'"]),
    "duplicate-column": ("time,hip_angle,knee_angle,hip_angle\n0,0,0,0\n0.01,0,0,0\n", ["'hip_angle'"]),
    "equal-times": ("time,hip_angle,knee_angle\n0,0,0\n0.01,0,0\n0.01,0,0\n0.02,0,0\n", ["row 4", "'time'"]),
    "decreasing-time": ("time,hip_angle,knee_angle\n0,0,0\n0.02,0,0\n0.01,0,0\n", ["row 4", "'time'"]),
    "decreasing-time-after-blank-line": ("time,hip_angle,knee_angle\n0,0,0\n\n0.02,0,0\n0.01,0,0\n",
                                         ["row 5", "'time'"]),
    "empty-file": ("", ["empty"]),
    "header-only": ("time,hip_angle,knee_angle\n", ["no data rows"]),
    "non-numeric-cell": ("time,hip_angle,knee_angle,u_knee_extensor\n0,0,0,0\n0.01,0,0,high\n",
                         ["row 3", "'u_knee_extensor'", "'high'"]),
    "empty-cell": ("time,hip_angle,knee_angle\n0,0,0\n0.01,,0\n", ["row 3", "'hip_angle'"]),
    "nan-cell": ("time,hip_angle,knee_angle\n0,0,0\n0.01,0,nan\n", ["row 3", "'knee_angle'"]),
    "level-above-one": ("time,hip_angle,knee_angle,u_knee_flexor\n0,0,0,0.5\n0.01,0,0,1.5\n",
                        ["row 3", "'u_knee_flexor'"]),
    "level-negative": ("time,hip_angle,knee_angle,u_hip_extensor\n0,0,0,-0.1\n0.01,0,0,0.2\n",
                       ["row 2", "'u_hip_extensor'"]),
    "level-above-one-after-blank-line": ("time,hip_angle,knee_angle,u_hip_flexor\n0,0,0,0.5\n\n0.01,0,0,2\n",
                                         ["row 4", "'u_hip_flexor'"]),
    "short-row": ("time,hip_angle,knee_angle\n0,0,0\n0.01,0\n", ["row 3"]),
}


# id -> (the CLI arguments after "simulate", given the bad file and the good trial)
OTHER_CASES = {
    "missing-subject-file": ("nobody.toml", None, lambda path, good: ["--model", path, "--trial", good],
                             ["not found"]),
    "missing-trial-file": ("no_trial.csv", None, lambda path, good: ["--trial", path], ["not found"]),
    "trial-not-utf8": ("latin1.csv", b"time,hip_angle,knee_angle\n0,0,0\n0.01,0,\xb0\n",
                       lambda path, good: ["--trial", path], []),
}


def _bad_subject(folder, case):
    change, _ = SUBJECT_CASES[case]
    data = _default_data()
    change(data)
    path = folder / f"{case}.toml"
    path.write_text(_toml(data), encoding="utf-8")
    return path


def _good_trial(folder):
    good = folder / "good.csv"
    good.write_text(GOOD_TRIAL, encoding="utf-8")
    return good


def assert_one_line_user_error(capsys, arguments, path, names):
    """`fesloop <arguments>` in-process: exit 2, one line on stderr naming `path` and `names`."""
    code = main([str(a) for a in arguments])
    out, err = capsys.readouterr()
    assert code == 2, (code, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0], lines[0]
    for name in names:
        assert name in lines[0], f"{name!r} not in {lines[0]!r}"
    return lines[0]


def test_the_unchanged_files_simulate(tmp_path):
    """The good files the bad ones are made from pass, so each bad case fails for its mistake."""
    subject = tmp_path / "subject.toml"
    subject.write_text(_toml(_default_data()), encoding="utf-8")
    trial = tmp_path / "good.csv"
    trial.write_text(GOOD_TRIAL, encoding="utf-8")
    out = tmp_path / "out.csv"
    result = run_cli("simulate", "--model", subject, "--trial", trial, "--out", out)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ""
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "time,hip_angle,knee_angle"
    assert len(lines) == 5


@pytest.mark.parametrize("case", SUBJECT_CASES, ids=list(SUBJECT_CASES))
def test_bad_subject_file(tmp_path, capsys, case):
    path = _bad_subject(tmp_path, case)
    assert_one_line_user_error(capsys, ["simulate", "--model", path, "--trial", _good_trial(tmp_path)], path,
                               SUBJECT_CASES[case][1])


def test_a_misspelt_key_is_named_with_the_key_it_resembles(tmp_path, capsys):
    path = _bad_subject(tmp_path, "misspelt-key")
    line = assert_one_line_user_error(capsys, ["simulate", "--model", path, "--trial", _good_trial(tmp_path)],
                                      path, [])
    assert line.endswith(f"{path}: muscles.knee_extensor.dealy: expected one of natural_frequency, delay, "
                         "torque_angle, torque_velocity, got an unknown key (did you mean delay?)"), line


@pytest.mark.parametrize("case", SUBJECT_TEXT_CASES, ids=list(SUBJECT_TEXT_CASES))
def test_unreadable_subject_file(tmp_path, capsys, case):
    content, names = SUBJECT_TEXT_CASES[case]
    path = tmp_path / f"{case}.toml"
    path.write_bytes(content)
    assert_one_line_user_error(capsys, ["simulate", "--model", path, "--trial", _good_trial(tmp_path)], path, names)


@pytest.mark.parametrize("case", TRIAL_CASES, ids=list(TRIAL_CASES))
def test_bad_trial_file(tmp_path, capsys, case):
    text, names = TRIAL_CASES[case]
    path = tmp_path / f"{case}.csv"
    path.write_text(text, encoding="utf-8")
    assert_one_line_user_error(capsys, ["simulate", "--model", "default", "--trial", path], path, names)


@pytest.mark.parametrize("case", OTHER_CASES, ids=list(OTHER_CASES))
def test_missing_or_unreadable_file(tmp_path, capsys, case):
    name, content, arguments, names = OTHER_CASES[case]
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert_one_line_user_error(capsys, ["simulate", *arguments(path, _good_trial(tmp_path))], path, names)


@pytest.mark.parametrize("kind, case", [("subject", "misspelt-key"), ("trial", "non-numeric-cell")])
def test_the_console_script_exits_2_with_one_line(tmp_path, kind, case):
    """The real console script, a fresh interpreter: exit status 2 and one line, no traceback."""
    good = _good_trial(tmp_path)
    if kind == "subject":
        path, names = _bad_subject(tmp_path, case), SUBJECT_CASES[case][1]
        arguments = ["--model", path, "--trial", good]
    else:
        text, names = TRIAL_CASES[case]
        path = tmp_path / f"{case}.csv"
        path.write_text(text, encoding="utf-8")
        arguments = ["--trial", path]
    result = run_cli("simulate", *arguments)
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr and "Traceback" not in result.stdout
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], result.stderr
    assert all(name in lines[0] for name in names), lines[0]


def test_trial_file_with_a_byte_order_mark_is_read(tmp_path):
    """Spreadsheets export UTF-8 with a byte-order mark; it is not part of the first column."""
    path = tmp_path / "excel.csv"
    path.write_bytes(b"\xef\xbb\xbf" + GOOD_TRIAL.encode())
    result = run_cli("simulate", "--trial", path)
    assert result.returncode == 0, result.stderr


def test_a_reader_that_goes_away_ends_the_command_quietly():
    """`fesloop schema session | head -1`: the pipe closes before fesloop has written; the shell
    sees SIGPIPE's status (141) and the user no BrokenPipeError traceback."""
    import subprocess
    import sys

    process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "schema", "session"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    process.stdout.close()  # before the interpreter has even imported fesloop: every write fails
    stderr = process.stderr.read()
    assert process.wait(timeout=60) == 141, stderr
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr, stderr
