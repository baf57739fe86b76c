"""Sessions that drive a RehaStim 2: real processes, real Zenoh, the emulator on a real
pseudo-terminal. What the device logged against what the loop recorded (tick by tick, and through
`fesloop report`); every way out stops it."""

from __future__ import annotations

import contextlib
import csv
import json
import shutil
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import matplotlib.image
import pytest

from bus_helpers import open_peer, stimulator_and_controller, stop_node
from conftest import cli, run_cli
from session_configs import write_config

from fesloop.analysis.recording import read_session
from fesloop.msgs.codec import decode
from fesloop.msgs.types import StimulatorStatus
from fesloop.leg.layout import MUSCLES
from fesloop.nodes.stimulation import StimulatorCore, parse_stimulator_config

pytestmark = pytest.mark.bus

CHANNELS = """
[stimulator.channels.hip_flexor]
device_channel = 2
[stimulator.channels.hip_extensor]
device_channel = 1
current_ma = 41.4
[stimulator.channels.knee_flexor]
device_channel = 7
[stimulator.channels.knee_extensor]
device_channel = 4
threshold_pulse_width_us = 120.3
"""
DEVICE_OF = {"hip_flexor": 2, "hip_extensor": 1, "knee_flexor": 7, "knee_extensor": 4}


def pulse_trains(path: Path) -> list[dict]:
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def session_log(directory: Path) -> Path:
    """The pulse log of the emulator the session's stimulator node started."""
    (path,) = directory.glob("*-hil.rehastim2.csv")
    return path


def device_timeline(rows) -> list[tuple[str, dict[int, tuple[int, int]]]]:
    """What the device was told, in order: (event, {device channel: (current mA, pulse width
    us)}) per update, and per stop (any other event: zero on every channel)."""
    out, current, event = [], None, None
    for row in rows:
        channel = int(row["channel"])
        if current is None or channel in current or row["event"] != event:
            current, event = {}, row["event"]
            out.append((event, current))
        current[channel] = (int(row["current_ma"]), int(row["pulse_width_us"]))
    return out


def updates(rows) -> list[dict[int, tuple[int, int]]]:
    """The logged updates, each {device channel: (current mA, pulse width us)}."""
    return [trains for event, trains in device_timeline(rows) if event == "update"]


def collapsed(sequence: list) -> list:
    """`sequence` without its consecutive repeats."""
    return [item for index, item in enumerate(sequence) if index == 0 or item != sequence[index - 1]]


def trains_of(stim: dict) -> dict[int, tuple[int, int]]:
    """A recorded leg/stim as {device channel: (current mA, pulse width us)}."""
    return {DEVICE_OF[m]: (stim[m]["current_ma"], stim[m]["pulse_width_us"]) for m in MUSCLES}


def run_session(tmp_path, port="emulator", duration_s=2.0, mode="lockstep"):
    config = write_config(tmp_path, "hil", backend="rehastim2", mode=mode, duration_s=duration_s,
                          stimulator=f'port = "{port}"\n' + CHANNELS)
    summary = tmp_path / "summary.json"
    done = run_cli("run", config, "--json", summary, timeout=300)
    return config, done, json.loads(summary.read_text())


@contextlib.contextmanager
def emulator_port(log: Path, *faults: str):
    """An emulator logging to `log` with `faults` (``--fault`` values): its device path."""
    command = [sys.executable, "-m", "fesloop.cli", "emulate", "rehastim2", "--log", str(log)]
    emulator = subprocess.Popen(command + [a for fault in faults for a in ("--fault", fault)],
                                stdout=subprocess.PIPE, text=True)
    try:
        yield emulator.stdout.readline().strip()
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)


@pytest.fixture(scope="module")
def emulated(tmp_path_factory):
    """One lockstep session through an emulator that answers 3 ms late, so that the loop, faster
    than that, has updates replaced: the config, the summary, the recording read back, and the
    emulator's pulse log."""
    directory = tmp_path_factory.mktemp("emulated")
    log = directory / "device.rehastim2.csv"
    with emulator_port(log, "late@3") as port:
        config, done, summary = run_session(directory, port=port, duration_s=4.0)
    assert done.returncode == 0, done.stderr
    assert summary["complete"] and summary["ticks"] > 150
    return config, summary, read_session(summary["recording"]), log


def limited_trains(config: Path, session) -> dict[int, dict[int, tuple[int, int]]]:
    """tick -> what the core limits its recorded activation to, through the device's quantisation."""
    core = StimulatorCore(parse_stimulator_config(tomllib.loads(config.read_text())["stimulator"]))
    core.arm()
    expected = {}
    for entry in session.topic("activation"):
        a = entry.data
        limited = core.apply([a[m] for m in MUSCLES], a["tick"] * 0.01)
        expected[a["tick"]] = {DEVICE_OF[m]: (round(c.current_ma), round(c.pulse_width_us)) if c.level > 0 else (0, 0)
                               for m, c in zip(MUSCLES, limited.channels)}
    return expected


def test_logged_pulse_trains_are_the_limited_levels_through_the_calibration(emulated):
    config, summary, session, log = emulated
    expected = limited_trains(config, session)
    told = {}
    for entry in session.topic("stim"):
        trains = trains_of(entry.data)
        assert all(float(v).is_integer() for channel in trains.values() for v in channel)   # whole mA, whole us
        told.setdefault(entry.data["tick"], trains)   # the answer to that tick's activation comes first
    # each tick is answered with its own activation's trains, or (the device had not answered
    # yet) with those of an earlier tick's, never going back
    assert len(expected) > 150
    earliest = 0
    for tick in sorted(expected):
        earliest = next((j for j in range(earliest, tick + 1) if expected.get(j) == told[tick]), None)
        assert earliest is not None, (tick, told[tick], expected[tick])
    logged = updates(pulse_trains(log))
    assert len(logged) > 20
    # the device got the newest of them at each answer: the logged trains are a subsequence of what was told
    remaining = iter(expected.values())
    assert all(any(train == candidate for candidate in remaining) for train in logged)
    diagnostics = [e.data["counters"] for e in session.topic("diagnostics") if e.data["node"] == "stimulator"]
    assert any(c.get("ack_latency_p99_us", 0) > 0 for c in diagnostics)
    status = [e.data for e in session.topic("stimulator/status")][-1]
    assert status["state"] == "stopped" and "the device is stopped" in status["faults"][0]
    assert pulse_trains(log)[-1]["event"] == "stop"


def test_leg_stim_carries_only_what_the_device_was_told(emulated):
    config, summary, session, log = emulated
    diagnostics = [e.data["counters"] for e in session.topic("diagnostics") if e.data["node"] == "stimulator"]
    assert max(c.get("updates_replaced", 0) for c in diagnostics) > 20   # updates were replaced
    stims = session.topic("stim")
    expected = limited_trains(config, session)
    answers = {}
    for entry in stims:
        answers.setdefault(entry.data["tick"], trains_of(entry.data))
    stale = sum(answers[tick] != trains for tick, trains in expected.items())
    assert stale > 20   # ticks answered with what the device was last told, not with what was asked
    recorded = collapsed([trains_of(entry.data) for entry in stims])
    told = collapsed([trains for event, trains in device_timeline(pulse_trains(log))])
    # tick by tick, in order: every recorded leg/stim is a train the device got, and every train it
    # got (the final stop's zero too: the recorder is stopped after the stimulator) is recorded
    assert recorded == told, \
        next(((i, r, t) for i, (r, t) in enumerate(zip(recorded, told)) if r != t), (len(recorded), len(told)))


def channel_numbers(rows: list[dict]) -> dict[str, dict]:
    """The report's device numbers per channel, from the pulse log read with csv."""
    out = {}
    for channel in sorted({int(r["channel"]) for r in rows}):
        mine = [r for r in rows if int(r["channel"]) == channel]
        updated = [r for r in mine if r["event"] == "update"]
        trains = [(int(r["current_ma"]), int(r["pulse_width_us"])) for r in updated
                  if int(r["current_ma"]) > 0 and int(r["pulse_width_us"]) > 0]
        currents, widths = [c for c, _ in trains], [w for _, w in trains]
        out[str(channel)] = {"updates": len(updated), "pulse_trains": len(trains), "stops": len(mine) - len(updated),
                             "current_ma": max(currents, default=None), "pulse_width_us": max(widths, default=None),
                             "current_mean": sum(currents) / len(trains) if trains else None,
                             "width_mean": sum(widths) / len(trains) if trains else None,
                             "interval_ms": float(updated[-1]["interval_ms"]),
                             "charge_uC": max((c * w / 1000 for c, w in trains), default=None)}
    return out


def test_report_reads_the_pulse_log_beside_the_recording(emulated, tmp_path):
    config, summary, session, log = emulated
    # the log under another session stamp than the recording's (the stimulator node named it at
    # its own start), beside a decoy an hour older: found by the time its rows cover
    directory = tmp_path / "recordings"
    directory.mkdir()
    recording = Path(shutil.copy(summary["recording"], directory / "20260101-120000-hil.mcap"))
    found = Path(shutil.copy(log, directory / "20260101-120001-hil.rehastim2.csv"))
    rows = pulse_trains(log)
    with open(directory / "20260101-110000-hil.rehastim2.csv", "w", newline="") as handle:
        decoy = csv.DictWriter(handle, fieldnames=list(rows[0]))
        decoy.writeheader()
        decoy.writerows({**r, "time_s": f"{float(r['time_s']) - 3600:.6f}", "current_ma": "1"} for r in rows)
    out = tmp_path / "report"
    done = cli("report", recording, "--out", out)
    assert done.returncode == 0, done.stderr
    report = json.loads((out / "report.json").read_text())
    assert report["device"]["pulse_log"] == str(found)
    expected = channel_numbers(rows)
    assert sorted(report["device"]["channels"]) == sorted(str(c) for c in DEVICE_OF.values()) == sorted(expected)
    for channel, numbers in expected.items():
        got = report["device"]["channels"][channel]
        assert (got["updates"], got["pulse_trains"], got["stops"]) == (numbers["updates"], numbers["pulse_trains"],
                                                                      numbers["stops"])
        assert numbers["updates"] > 20 and numbers["stops"] >= 1
        assert got["current_ma"]["max"] == numbers["current_ma"]
        assert got["pulse_width_us"]["max"] == numbers["pulse_width_us"]
        assert got["current_ma"]["mean"] == pytest.approx(numbers["current_mean"])
        assert got["pulse_width_us"]["mean"] == pytest.approx(numbers["width_mean"])
        assert got["interval_ms"] == numbers["interval_ms"] > 0
        assert got["charge_per_pulse_uC_max"] == pytest.approx(numbers["charge_uC"])
    assert sum(numbers["pulse_trains"] > 20 for numbers in expected.values()) >= 2   # channels that stimulated
    assert f"device channel {DEVICE_OF['knee_extensor']}: " in done.stdout
    image = matplotlib.image.imread(report["figures"]["pulses"])
    assert Path(report["figures"]["pulses"]).parent == out and image.shape[0] > 300
    drawn = (image[..., :3] < 0.9).any(axis=-1).mean()   # not blank: lines, axes and labels on white
    assert drawn > 0.01 and len({tuple(p) for p in image[..., :3].reshape(-1, 3)[::7]}) > 20
    # given with --pulses, the decoy is read instead
    done = cli("report", recording, "--out", out, "--pulses", directory / "20260101-110000-hil.rehastim2.csv")
    assert done.returncode == 0, done.stderr
    channels = json.loads((out / "report.json").read_text())["device"]["channels"]
    assert all(c["current_ma"]["max"] == 1 for c in channels.values() if c["pulse_trains"])


def test_a_pulse_log_that_is_not_one_is_exit_2_naming_the_file(emulated, tmp_path):
    config, summary, session, log = emulated
    bad = tmp_path / "bad.rehastim2.csv"
    bad.write_text("time_s,event,channel\n1,update,1\n")
    done = cli("report", summary["recording"], "--out", tmp_path / "out", "--pulses", bad)
    assert done.returncode == 2 and str(bad) in done.stderr and "not a RehaStim 2 pulse log" in done.stderr
    assert "Traceback" not in done.stderr


@pytest.mark.parametrize("fault, reason", [("error@5", "rehastim2: stimulator error: electrode error"),
                                           ("close@5", "rehastim2: the port /dev/pts/")])
def test_error_answer_and_port_closing_end_in_fault_with_zero_out(tmp_path, fault, reason):
    log = tmp_path / "device.csv"
    # realtime: the device gets an update every tick it has answered the last, however loaded the
    # machine (in lockstep a starved emulator saw fewer than 10 updates of 201 ticks: no fault)
    with emulator_port(log, fault) as port:
        config, done, summary = run_session(tmp_path, port=port, duration_s=2.0, mode="realtime")
    assert done.returncode == 0, done.stderr
    assert summary["complete"]
    assert any(f.startswith(reason) for f in summary["stimulator_faults"]), summary["stimulator_faults"]
    (line,) = [line for line in done.stdout.splitlines() if line.strip().startswith("stimulator faults: ")]
    assert reason in line
    session = read_session(summary["recording"])
    statuses = [e for e in session.topic("stimulator/status")]
    failed_at = next(e.log_time_ns for e in statuses if e.data["state"] == "fault")
    after = [e.data for e in session.topic("stim") if e.log_time_ns > failed_at]
    assert after and all(s[m]["level"] == 0 and s[m]["pulse_width_us"] == 0 for s in after for m in MUSCLES)
    assert statuses[-1].data["state"] == "fault"
    rows = pulse_trains(log)
    assert rows[-1]["event"] == ("error" if fault.startswith("error") else "closed")


def _stimulating(peer, directory, timeout_s=30.0):
    deadline = time.monotonic() + timeout_s
    tick = 0
    while time.monotonic() < deadline:
        peer.put("joint_state", json.dumps({"seq": tick, "stamp_ns": time.time_ns(), "tick": tick,
                                            "hip": {"angle": 0.0, "velocity": 0.0},
                                            "knee": {"angle": 1.2, "velocity": 0.0}}).encode())
        tick += 1
        peer.collect("stim", 0.01)
        logs = list(directory.glob("*.rehastim2.csv"))
        if logs and any(r["event"] == "update" and int(r["pulse_width_us"]) > 0 for r in pulse_trains(logs[0])):
            return tick
    pytest.fail("the loop never stimulated through the device")


def realtime_hil(tmp_path, stimulator: str = "") -> tuple[Path, Path]:
    """A realtime session config on an emulator the stimulator node starts, and where it logs."""
    config = write_config(tmp_path, "hil", backend="rehastim2", mode="realtime", recorder=False,
                          stimulator='port = "emulator"\n' + stimulator + CHANNELS)
    return config, tmp_path / "recordings"


def test_killed_controller_stops_the_device_within_watchdog_tick_and_answer(tmp_path):
    config, directory = realtime_hil(tmp_path, "watchdog_ms = 100\n")
    with open_peer() as peer, stimulator_and_controller(config, peer) as (stimulator, controller):
        _stimulating(peer, directory)
        stop_node(controller, signal.SIGKILL)
        killed = time.time()
        time.sleep(0.6)
        rows = pulse_trains(session_log(directory))
    stops = [r for r in rows if r["event"] == "stop"]
    assert stops, rows[-5:]
    # watchdog 100 ms + one 10 ms tick + one device answer (the emulator's, well under 30 ms)
    assert float(stops[0]["time_s"]) - killed <= 0.100 + 0.010 + 0.030


def test_frozen_stimulator_node_lets_the_device_watchdog_stop_stimulation(tmp_path):
    config, directory = realtime_hil(tmp_path)
    with open_peer() as peer, stimulator_and_controller(config, peer) as (stimulator, controller):
        _stimulating(peer, directory)
        stimulator.send_signal(signal.SIGSTOP)
        frozen = time.time()
        try:
            time.sleep(2.0)
            rows = pulse_trains(session_log(directory))
        finally:
            stimulator.send_signal(signal.SIGCONT)
    events = [r for r in rows if r["event"] != "update"]
    assert events and events[0]["event"] == "watchdog", rows[-5:]
    assert 1.2 - 0.05 <= float(events[0]["time_s"]) - frozen <= 1.2 + 0.3


def test_estop_stops_the_device_and_latches_stopped(tmp_path):
    config, directory = realtime_hil(tmp_path)
    with open_peer() as peer, stimulator_and_controller(config, peer) as (stimulator, controller):
        _stimulating(peer, directory)
        peer.drain()
        peer.put("estop", json.dumps({"seq": 0, "stamp_ns": time.time_ns(), "reason": "operator",
                                      "source": "pytest", "reset": False}).encode())
        sent = time.time()
        statuses = [decode(StimulatorStatus, p) for p, _ in peer.collect("stimulator/status", 0.5)]
        rows = pulse_trains(session_log(directory))
    assert any(s.state == "stopped" and "estop: pytest: operator" in s.faults for s in statuses)
    stops = [r for r in rows if r["event"] != "update"]
    assert stops and stops[0]["event"] == "stop" and float(stops[0]["time_s"]) - sent < 0.1
