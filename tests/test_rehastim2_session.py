"""Sessions that drive a RehaStim 2: real processes, real Zenoh, the emulator on a real
pseudo-terminal. What the device logged against what the loop recorded; every way out stops it."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from bus_helpers import open_peer, stimulator_and_controller, stop_node
from conftest import run_cli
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


def updates(rows) -> list[dict[int, tuple[int, int]]]:
    """The logged updates, each {device channel: (current mA, pulse width us)}."""
    out, current = [], None
    for row in rows:
        if row["event"] != "update":
            current = None
            continue
        if current is None or int(row["channel"]) in current:
            current = {}
            out.append(current)
        current[int(row["channel"])] = (int(row["current_ma"]), int(row["pulse_width_us"]))
    return out


def run_session(tmp_path, port="emulator", duration_s=2.0, mode="lockstep"):
    config = write_config(tmp_path, "hil", backend="rehastim2", mode=mode, duration_s=duration_s,
                          stimulator=f'port = "{port}"\n' + CHANNELS)
    summary = tmp_path / "summary.json"
    done = run_cli("run", config, "--json", summary, timeout=300)
    return config, done, json.loads(summary.read_text())


def test_logged_pulse_trains_are_the_limited_levels_through_the_calibration(tmp_path):
    config, done, summary = run_session(tmp_path)
    assert done.returncode == 0, done.stderr
    assert summary["complete"] and summary["ticks"] > 150
    session = read_session(summary["recording"])
    table = tomllib.loads(config.read_text())["stimulator"]
    core = StimulatorCore(parse_stimulator_config(table))
    core.arm()
    expected = {}   # tick -> what the core limits its recorded activation to, through the device's quantisation
    for entry in session.topic("activation"):
        a = entry.data
        limited = core.apply([a[m] for m in MUSCLES], a["tick"] * 0.01)
        expected[a["tick"]] = {DEVICE_OF[m]: (round(c.current_ma), round(c.pulse_width_us)) if c.level > 0 else (0, 0)
                               for m, c in zip(MUSCLES, limited.channels)}
    told = {}
    for entry in session.topic("stim"):
        s = entry.data
        trains = {DEVICE_OF[m]: (s[m]["current_ma"], s[m]["pulse_width_us"]) for m in MUSCLES}
        assert all(float(v).is_integer() for channel in trains.values() for v in channel)   # whole mA, whole us
        told.setdefault(s["tick"], trains)   # the answer to that tick's activation comes first
    assert len(expected) > 150 and all(told[tick] == trains for tick, trains in expected.items())
    logged = updates(pulse_trains(session_log(config.parent / "recordings")))
    assert len(logged) > 20
    # the device got the newest of them at each answer: the logged trains are a subsequence of what was told
    remaining = iter(expected.values())
    assert all(any(train == candidate for candidate in remaining) for train in logged)
    diagnostics = [e.data["counters"] for e in session.topic("diagnostics") if e.data["node"] == "stimulator"]
    assert any(c.get("ack_latency_p99_us", 0) > 0 for c in diagnostics)
    status = [e.data for e in session.topic("stimulator/status")][-1]
    assert status["state"] == "stopped" and "the device is stopped" in status["faults"][0]
    assert pulse_trains(session_log(config.parent / "recordings"))[-1]["event"] == "stop"


@pytest.mark.parametrize("fault, reason", [("error@10", "rehastim2: stimulator error: electrode error"),
                                           ("close@10", "rehastim2: the port /dev/pts/")])
def test_error_answer_and_port_closing_end_in_fault_with_zero_out(tmp_path, fault, reason):
    log = tmp_path / "device.csv"
    emulator = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "emulate", "rehastim2", "--log", str(log),
                                 "--fault", fault], stdout=subprocess.PIPE, text=True)
    try:
        port = emulator.stdout.readline().strip()
        config, done, summary = run_session(tmp_path, port=port, duration_s=2.0)
    finally:
        emulator.terminate()
        emulator.wait(timeout=10)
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
