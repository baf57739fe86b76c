"""Every file a command writes, read back by the reader a user would use (csv, numpy, json,
tomllib, the mcap reader with every message checked against the JSON Schema stored in the file,
matplotlib's PNG reader), and compared with what the command meant to write.

What other tests already read back with a standard reader is left to them: `fesloop fit`'s
subject and JSON (test_identify, tomllib and json), `report`'s JSON and figures (test_report),
`animate`'s GIF (test_animation, PIL), `emulate`'s pulse log (test_rehastim2_emulator, csv),
`replay`'s summary (test_replay), `tune`'s JSON and figures (test_tuning, json and matplotlib's
PNG reader: one tune run). Here: `simulate`'s three files; `demo` (the `run` session's MCAP and
summary, and demo's figure) and `report` on that recording; `fit`'s figure; `discover`'s
subject, report and figures. (`node` writes what `run` does, through the same recorder; `swap`
writes no file.)
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread
from mcap.reader import make_reader

from fesloop import cli
from fesloop.leg import dump_subject, load_subject, read_trial, simulate, write_trial

TRIAL = "trials/example_alternation.csv"


def test_simulate_writes_angles_a_csv_reader_reads(tmp_path, capsys):
    out, plot, summary = tmp_path / "S.csv", tmp_path / "S.png", tmp_path / "R.json"
    status = cli.main(["simulate", "--trial", TRIAL, "--out", str(out), "--plot", str(plot), "--json", str(summary)])
    assert status == 0, capsys.readouterr().err
    expected = simulate(load_subject("default"), read_trial(TRIAL))

    with out.open(newline="", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["time", "hip_angle", "knee_angle"]
    assert len(rows) == expected.time.size
    for column, values in (("time", expected.time), ("hip_angle", expected.hip_angle),
                           ("knee_angle", expected.knee_angle)):
        # every cell is a plain decimal number, exactly the float that was simulated
        np.testing.assert_array_equal([float(row[column]) for row in rows], values)

    table = np.genfromtxt(out, delimiter=",", names=True)
    assert not np.isnan(table["knee_angle"]).any()
    np.testing.assert_array_equal(table["knee_angle"], expected.knee_angle)
    # and it is a trial file fesloop itself reads
    np.testing.assert_array_equal(read_trial(out).hip_angle, expected.hip_angle)

    written = json.loads(summary.read_text(encoding="utf-8"))
    knee_rms = np.degrees(np.sqrt(np.mean((expected.knee_angle - read_trial(TRIAL).knee_angle) ** 2)))
    assert written["samples"] == expected.time.size
    assert abs(written["rms_deg"]["knee"] - knee_rms) < 1e-9

    _assert_figure(plot)


def _assert_figure(path) -> None:
    """A PNG matplotlib reads back as an image of some size with something drawn in it."""
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100, path
    assert image[..., :3].std() > 0.01, f"{path}: the figure is blank"


def _quiet_cli(argv, capsys) -> str:
    status = cli.main([str(a) for a in argv])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    return captured.out


# --- a recorded session: fesloop demo (run's session, and its figure), then report ---------------

@pytest.fixture(scope="module")
def demo_session(tmp_path_factory):
    """`fesloop demo --config` on a 1 s lockstep session: (summary dict, recording path, stdout)."""
    from session_configs import write_config

    directory = tmp_path_factory.mktemp("outputs")
    config = write_config(directory, "outputs", duration_s=1.0)
    summary = directory / "summary.json"
    status = cli.main(["demo", "--config", str(config), "--json", str(summary)])
    assert status == 0
    written = json.loads(summary.read_text(encoding="utf-8"))
    return written, Path(written["recording"])


def _recorded(recording) -> dict[str, list[dict]]:
    """topic -> its messages, each checked against the JSON Schema the file stores for its channel
    (jsonschema, draft 2020-12: the dialect the recorder declares)."""
    from jsonschema import Draft202012Validator

    messages: dict[str, list[dict]] = {}
    with open(recording, "rb") as handle:
        reader = make_reader(handle)
        summary = reader.get_summary()
        validators = {}
        for schema_id, schema in summary.schemas.items():
            assert schema.encoding == "jsonschema", schema.name
            document = json.loads(schema.data)
            Draft202012Validator.check_schema(document)
            validators[schema_id] = Draft202012Validator(document)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json", channel.topic
            payload = json.loads(message.data)
            errors = sorted(validators[schema.id].iter_errors(payload), key=str)
            assert not errors, f"{channel.topic} seq {payload.get('seq')}: {errors[0].message}"
            messages.setdefault(channel.topic, []).append(payload)
        counts = {summary.channels[i].topic: n for i, n in summary.statistics.channel_message_counts.items()}
    assert counts == {topic: len(m) for topic, m in messages.items()}  # the summary section tells the truth
    return messages


def _tracking_rms_deg(messages) -> dict[str, float]:
    """RMS of measured minus reference angle per joint, deg, over the ticks both were recorded at."""
    state = {m["tick"]: m for m in messages["leg/joint_state"]}
    reference = {m["tick"]: m for m in messages["leg/reference"]}
    ticks = sorted(set(state) & set(reference))
    return {joint: math.degrees(math.sqrt(np.mean([(state[t][joint]["angle"] - reference[t][joint]["angle"]) ** 2
                                                   for t in ticks]))) for joint in ("hip", "knee")}


@pytest.mark.bus
def test_demo_records_a_session_every_message_matching_its_stored_schema(demo_session):
    written, recording = demo_session
    messages = _recorded(recording)
    assert {"leg/joint_state", "leg/reference", "leg/stim", "leg/activation"} <= set(messages)
    # the summary JSON says what the recording holds
    assert written["complete"] is True and written["ticks"] == 101
    assert len(messages["leg/joint_state"]) == written["ticks"]
    assert sorted(m["tick"] for m in messages["leg/joint_state"]) == list(range(written["ticks"]))
    rms = _tracking_rms_deg(messages)
    for joint in ("hip", "knee"):
        assert rms[joint] == pytest.approx(written["rms_deg"][joint], rel=1e-9, abs=1e-12)
    # demo's figure, beside the recording
    _assert_figure(recording.with_suffix(".png"))


@pytest.mark.bus
def test_report_of_the_recording_reads_back(demo_session, tmp_path, capsys):
    written, recording = demo_session
    out = tmp_path / "report"
    _quiet_cli(["report", recording, "--out", out], capsys)
    report = json.loads((out / "report.json").read_text(encoding="utf-8"))
    assert report["tracking"]["ticks"] == written["ticks"]
    for joint in ("hip", "knee"):
        assert report["tracking"][joint]["rms_deg"] == pytest.approx(written["rms_deg"][joint], rel=1e-9)
    assert set(report["figures"]) >= {"angles", "errors", "stimulation"}
    for path in report["figures"].values():
        assert Path(path).parent == out
        _assert_figure(path)


# --- fit and discover --------------------------------------------------------------------------

def test_fit_writes_a_figure_matplotlib_reads(tmp_path, capsys):
    from fesloop.analysis.identify import joint as J

    subject = load_subject("default")
    angle = np.linspace(-0.05, 2.0, 200)
    velocity = np.full(angle.size, 2.05 / 8.0)
    torque = J.passive_torques(subject, "knee", angle, velocity) + J.gravity_torque(subject, "knee", angle, 0.0)
    data = tmp_path / "pull.csv"
    with data.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["angle", "torque", "velocity"])
        writer.writerows(zip(angle, torque, velocity))
    out, report, figure = tmp_path / "fit.toml", tmp_path / "fit.json", tmp_path / "fit.png"
    _quiet_cli(["fit", "pull", data, "--joint", "knee", "--out", out, "--json", report, "--plot", figure], capsys)
    _assert_figure(figure)
    # data from the model itself: the fitted file, read by tomllib, keeps the model's stiffness
    fitted = tomllib.loads(out.read_text(encoding="utf-8"))["passive"]["knee"]["stiffness"]
    np.testing.assert_allclose(fitted, subject.passive.joint("knee").stiffness, rtol=1e-3, atol=1e-4)


def test_discover_writes_a_subject_a_report_and_figures_standard_readers_read(tmp_path, capsys):
    """Two halves of the example trial, no refit, one candidate (the cheapest discover): the
    subject file tomllib reads is the model given (nothing added), the report json reads names
    the trials with their sample counts (as csv counts the rows), the figures read back."""
    whole = read_trial(TRIAL)
    half = whole.time.size // 2
    paths = []
    for name, part in (("first", slice(0, half)), ("second", slice(half, None))):
        trial = dataclasses.replace(whole, time=whole.time[part] - whole.time[part][0], hip_angle=whole.hip_angle[part],
                                    knee_angle=whole.knee_angle[part], levels=whole.levels[part],
                                    torques=whole.torques[part], name=name)
        paths.append(write_trial(trial, tmp_path / f"{name}.csv"))
    out, report_path, figures = tmp_path / "M2.toml", tmp_path / "R.json", tmp_path / "figures"
    _quiet_cli(["discover", *paths, "--candidates", "joint_friction", "--no-refit", "--out", out,
                "--report", report_path, "--figures", figures, "--quiet"], capsys)
    report = json.loads(report_path.read_text(encoding="utf-8"))
    written = tomllib.loads(out.read_text(encoding="utf-8"))
    assert written == tomllib.loads(dump_subject(load_subject(report["out"])))
    if not report["effects"]:  # nothing added: the residual is the noise (none) or it is not (unexplained)
        assert report["effect"] in ("none", "unexplained") and "effects" not in written
        assert written == tomllib.loads(dump_subject(load_subject("default")))
    else:
        assert report["effect"] == report["effects"][0] and set(written["effects"]) == set(report["effects"])
    rows = {}
    for path in paths:
        with path.open(newline="", encoding="utf-8") as handle:
            rows[path.stem] = sum(1 for _ in csv.DictReader(handle))
    assert {t["name"]: t["samples"] for t in report["trials"]} == rows
    assert report["out"] == str(out)
    assert sorted(Path(p).name for p in report["figures"]) == sorted(p.name for p in figures.iterdir())
    assert len(report["figures"]) >= 3
    for path in report["figures"]:
        _assert_figure(path)
