"""`fesloop report`: the numbers of a real recorded session, checked against values computed
here from the same MCAP read with the mcap library directly (not through our reader); a CSV
trial; events from a recording written with the recorder's own writer; open-loop
re-evaluation of a controller; bad files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from PIL import Image

from fesloop.leg.layout import MUSCLES
from fesloop.msgs.codec import encode
from fesloop.msgs.types import ControllerSwap, Joint, JointState, StimulatorStatus
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recording import SessionWriter
from conftest import cli, run_cli
from session_configs import write_config


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    directory = tmp_path_factory.mktemp("report")
    config = write_config(directory, "reported", mode="lockstep", duration_s=2.0)
    summary_path = directory / "summary.json"
    completed = run_cli("run", config, "--json", summary_path, timeout=240)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    return config, Path(json.loads(summary_path.read_text())["recording"])


def _messages(path) -> dict[str, list[tuple[int, int, dict]]]:
    """topic -> [(log_time, publish_time, decoded payload)], with mcap itself."""
    out: dict[str, list] = {}
    with open(path, "rb") as handle:
        for _, channel, message in make_reader(handle).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, message.publish_time,
                                                      json.loads(message.data)))
    return out


def _close(a, b, rel=1e-9, abs_=1e-9):
    return a is not None and b is not None and math.isclose(a, b, rel_tol=rel, abs_tol=abs_)


@pytest.mark.bus
def test_report_numbers_match_an_independent_computation(session, tmp_path):
    config, recording = session
    out = tmp_path / "out"
    completed = cli("report", recording, "--out", out)
    assert completed.returncode == 0, completed.stderr
    assert "tracking RMS" in completed.stdout and str(out / "report.json") in completed.stdout
    report = json.loads((out / "report.json").read_text())
    assert "device" not in report and "pulses" not in report["figures"]   # the sim backend: no pulse log
    messages = _messages(recording)
    rate = 100.0

    states = {d["tick"]: (log, pub, d) for log, pub, d in messages["leg/joint_state"]}
    references = {d["tick"]: d for _, _, d in messages["leg/reference"]}
    stims = {}  # the first stimulation of each tick answers it (the stimulator's zero output on
    for log, _, d in messages["leg/stim"]:  # its way out repeats the last tick)
        stims.setdefault(d["tick"], (log, d))
    assert len(messages["leg/stim"]) >= len(stims) == 201
    assert report["samples"] == len(states) == 201 and report["rate_hz"] == rate

    # tracking: measured - reference per tick
    ticks = sorted(set(states) & set(references))
    for joint in ("hip", "knee"):
        errors = np.array([states[t][2][joint]["angle"] - references[t][joint]["angle"] for t in ticks])
        assert _close(report["tracking"][joint]["rms_deg"], math.degrees(math.sqrt(np.mean(errors ** 2))))
        assert _close(report["tracking"][joint]["max_deg"], math.degrees(np.max(np.abs(errors))))
    assert report["tracking"]["knee"]["rms_deg"] > 1.0  # a real session, not a trivial one

    # latency: stim log time - joint state publish stamp, same tick
    latency_us = np.array([stims[t][0] - states[t][1] for t in sorted(set(states) & set(stims))]) / 1e3
    recorded = report["latency_us"]["recording"]
    assert recorded["count"] == latency_us.size == 201
    for key, value in (("p50", np.percentile(latency_us, 50)), ("p99", np.percentile(latency_us, 99)),
                       ("max", latency_us.max())):
        assert _close(recorded[key], value, rel=1e-9, abs_=1e-6), key
    assert 0 < recorded["p50"] < 1e6

    # the plant's own counts and latency: its last diagnostics
    plant = [d for _, _, d in messages["leg/diagnostics"] if d["node"] == "plant"][-1]
    assert (report["counts"]["late"], report["counts"]["missed"], report["counts"]["rejected"]) == \
        (plant["late"], plant["missed"], plant["rejected"])
    assert report["latency_us"]["plant"]["p99"] == plant["counters"]["latency_p99_us"]
    assert set(report["counts"]["by_node"]) == {d["node"] for _, _, d in messages["leg/diagnostics"]}

    # tick period from the joint-state stamps
    stamps = np.array([states[t][1] for t in sorted(states)], dtype=np.int64)  # ns: float64 would round
    periods_us = np.diff(stamps) / 1e3
    period = report["tick_period_us"]
    assert _close(period["nominal"], 1e6 / rate)
    assert _close(period["mean"], periods_us.mean()) and _close(period["std"], periods_us.std(), abs_=1e-6)
    assert _close(period["deviation"]["p99"], np.percentile(np.abs(periods_us - 1e4), 99), abs_=1e-6)

    # stimulation: each tick's output held until the next tick
    stim_ticks = sorted(stims)
    times = np.array(stim_ticks) / rate
    dt = np.append(np.diff(times), 0.0)
    for muscle in MUSCLES:
        rows = [stims[t][1][muscle] for t in stim_ticks]
        level = np.array([r["level"] for r in rows])
        charge_uC = sum(r["current_ma"] * r["pulse_width_us"] * r["frequency_hz"] * d for r, d in zip(rows, dt)) / 1e3
        got = report["stimulation"][muscle]
        assert _close(got["time_above_threshold_s"], dt[level > 0].sum()), muscle
        assert _close(got["mean_level"], (level * dt).sum() / dt.sum()), muscle
        assert _close(got["charge_uC"], charge_uC, abs_=1e-9), muscle
        assert _close(got["max_level"], level.max()), muscle
    assert max(report["stimulation"][m]["charge_uC"] for m in MUSCLES) > 10.0  # something was delivered

    for name in ("angles", "errors", "stimulation", "latency"):
        with Image.open(report["figures"][name]) as image:
            assert image.format == "PNG" and image.size[0] > 300, name


@pytest.mark.bus
def test_default_out_dir_is_beside_the_file(session, tmp_path):
    _, recording = session
    copy = tmp_path / "copied.mcap"
    copy.write_bytes(recording.read_bytes())
    completed = cli("report", copy)
    assert completed.returncode == 0, completed.stderr
    assert (tmp_path / "copied-report" / "report.json").is_file()
    assert (tmp_path / "copied-report" / "angles.png").is_file()


@pytest.mark.bus
def test_reevaluating_the_session_s_own_controller_gives_its_recorded_activations(session, tmp_path):
    config, recording = session
    completed = cli("report", recording, "--out", tmp_path / "same", "--controller", config)
    assert completed.returncode == 0, completed.stderr
    same = json.loads((tmp_path / "same" / "report.json").read_text())["reevaluation"]
    assert same["samples"] == 201 and same["controller"] == "pid"
    # lockstep is deterministic: the same controller on the same states answers the same
    assert all(value is not None and value < 1e-9 for value in same["rms_difference"].values()), same
    assert Path(json.loads((tmp_path / "same" / "report.json").read_text())["figures"]["reevaluation"]).is_file()

    stiffer = tmp_path / "stiffer.toml"
    stiffer.write_text(config.read_text().replace('type = "pid"', 'type = "pid"\n[controller.knee]\nkp = 6.0\n'
                                                  'ki = 0.0\nkd = 0.0'), encoding="utf-8")
    completed = cli("report", recording, "--out", tmp_path / "other", "--controller", stiffer)
    assert completed.returncode == 0, completed.stderr
    other = json.loads((tmp_path / "other" / "report.json").read_text())["reevaluation"]
    assert max(other["rms_difference"][m] for m in ("knee_flexor", "knee_extensor")) > 0.01, other


def test_a_csv_trial_has_no_tracking_section_and_its_stimulation_counted(tmp_path):
    time = np.round(np.arange(0, 301) * 0.01, 10)
    knee = 0.5 * np.sin(time)
    levels = {"u_knee_extensor": np.where((time >= 0.5) & (time < 1.25), 0.4, 0.0),
              "u_hip_flexor": np.where(time >= 2.0, 0.2, 0.0)}
    path = tmp_path / "trial.csv"
    with path.open("w") as handle:
        handle.write("time,hip_angle,knee_angle,u_hip_flexor,u_knee_extensor\n")
        for i, t in enumerate(time):
            handle.write(f"{t},0.0,{knee[i]},{levels['u_hip_flexor'][i]},{levels['u_knee_extensor'][i]}\n")
    completed = cli("report", path, "--out", tmp_path / "out")
    assert completed.returncode == 0, completed.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert "tracking" not in report and report["kind"] == "csv" and report["samples"] == 301
    assert report["latency_us"] == {"recording": None, "plant": None}
    stimulation = report["stimulation"]
    assert math.isclose(stimulation["knee_extensor"]["time_above_threshold_s"], 0.75, abs_tol=1e-9)
    assert math.isclose(stimulation["knee_extensor"]["mean_level"], 0.4 * 0.75 / 3.0, abs_tol=1e-9)
    assert math.isclose(stimulation["hip_flexor"]["time_above_threshold_s"], 1.0, abs_tol=1e-9)  # last sample: 0 s
    assert stimulation["knee_flexor"]["time_above_threshold_s"] == 0.0
    assert all(stimulation[m]["charge_uC"] is None for m in MUSCLES)
    assert set(report["figures"]) == {"angles", "stimulation"}
    assert math.isclose(report["tick_period_us"]["mean"], 1e4, rel_tol=1e-6)


def test_controller_swaps_and_stimulator_faults_are_events_on_the_time_axis(tmp_path):
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=64 * 1024, flush_s=1.0)
    base = 1_700_000_000_000_000_000
    period = 10_000_000
    with SessionWriter(settings, "events", session={"mode": "realtime", "rate_hz": "100"}) as writer:
        status = 0
        for tick in range(100):
            stamp = base + tick * period
            writer.add("leg/joint_state", encode(JointState(seq=tick, stamp_ns=stamp, tick=tick,
                                                            hip=Joint(angle=0.0, velocity=0.0),
                                                            knee=Joint(angle=0.1, velocity=0.0))), stamp + 1000)
            if tick == 30:
                writer.add("leg/controller/event", encode(ControllerSwap(
                    seq=0, stamp_ns=stamp, tick=30, from_controller="pid", to_controller="feedforward",
                    accepted=True, reason="")), stamp + 2000)
            if tick in (10, 50, 51, 70):  # a fault from tick 50 (repeated at 51), cleared at 70
                faults = ("watchdog: no activation for 120 ms",) if tick in (50, 51) else ()
                writer.add("leg/stimulator/status", encode(StimulatorStatus(
                    seq=status, stamp_ns=stamp, state="fault" if faults else "stimulating", faults=faults,
                    counters={})), stamp + 3000)
                status += 1
        path = writer.path
    completed = cli("report", path, "--out", tmp_path / "out")
    assert completed.returncode == 0, completed.stderr
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    events = report["events"]
    assert [e["kind"] for e in events] == ["controller_swap", "stimulator_fault"], events
    assert events[0]["t_s"] == pytest.approx(0.30) and events[0]["to"] == "feedforward" and events[0]["accepted"]
    assert events[1]["t_s"] == pytest.approx(0.50) and events[1]["faults"] == ["watchdog: no activation for 120 ms"]
    assert events[1]["after_session"] is False
    assert "controller pid -> feedforward" in completed.stdout and "watchdog" in completed.stdout


@pytest.mark.parametrize("name, content, expected", [
    ("missing.mcap", None, "no such file"),
    ("garbage.mcap", b"this is not an mcap file", "not an MCAP file"),
    ("notes.txt", b"hello", "neither an MCAP recording"),
    ("broken.csv", b"time,hip_angle\n0,0\n", "knee_angle"),
])
def test_bad_files_are_exit_2_naming_the_file(tmp_path, name, content, expected):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    completed = cli("report", path, "--out", tmp_path / "out")
    assert completed.returncode == 2, completed.stderr
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and expected in lines[0], lines
    assert "Traceback" not in completed.stderr
