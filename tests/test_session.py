"""Whole sessions over real Zenoh: `fesloop run` starts every node as its own process."""

from __future__ import annotations

import json
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from fesloop.analysis.recording import read_session
from fesloop.nodes.bus import free_ports
from fesloop.nodes.config import DEFAULT_REALTIME_PRIORITY, load_session
from fesloop.nodes.node import PORTS, START_ORDER, peers_of
from fesloop.nodes.scheduling import realtime_permitted
from fesloop.nodes.offline import run_offline
from bus_helpers import read_until_ticking
from session_configs import write_config


def run_session(config, tmp_path, timeout=180, prefix=()):
    summary_path = tmp_path / "summary.json"
    completed = subprocess.run([*prefix, sys.executable, "-m", "fesloop.cli", "run", str(config), "--json",
                                str(summary_path)], capture_output=True, text=True, timeout=timeout)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    return json.loads(summary_path.read_text()), completed


@pytest.mark.bus
def test_lockstep_session_equals_the_offline_loop(tmp_path):
    config = write_config(tmp_path, "lockstep", mode="lockstep", duration_s=5.0)
    summary, completed = run_session(config, tmp_path)
    session = read_session(summary["recording"])
    states = session.topic("joint_state")
    assert [e.data["tick"] for e in states] == list(range(501))
    recorded = np.array([[e.data["hip"]["angle"], e.data["knee"]["angle"]] for e in states])
    offline = run_offline(load_session(config))
    # bit for bit: the plant ran ahead of its answers by the muscles' delay (fesloop.nodes.plant)
    np.testing.assert_array_equal(recorded, offline.measured[:, :2])
    # the session moved the knee: equality of two motionless legs would prove nothing
    assert np.ptp(recorded[:, 1]) > np.radians(20)
    assert summary["ticks"] == 501 and summary["missed"] == 0
    assert "tracking RMS" in completed.stdout and summary["recording"] in completed.stdout
    # lockstep keeps no deadline: its nodes run under the normal scheduler (SessionConfig.loop_priority)
    assert summary["realtime_priority"] == 0
    assert "scheduling: normal (lockstep keeps no deadline" in completed.stdout
    assert_loop_priority(session, 0)


def assert_loop_priority(session, expected: int) -> None:
    """The controller's and the stimulator's diagnostics say they ran at `expected`."""
    diagnostics = [e.data for e in session.topic("diagnostics") if e.data["node"] in ("controller", "stimulator")]
    assert {d["node"] for d in diagnostics} == {"controller", "stimulator"}
    assert all(d["counters"]["realtime_priority"] == expected for d in diagnostics)


@pytest.mark.bus
def test_a_session_without_the_recorder_still_prints_its_summary(tmp_path):
    config = write_config(tmp_path, "unrecorded", mode="lockstep", duration_s=1.0, recorder=False,
                          stimulator="[stimulator.channels.knee_extensor]\nmax_level = 0.5")
    summary, completed = run_session(config, tmp_path)
    # each channel's most, as a stimulator's instructions for use state it (0.5 -> 250 us at 60 mA)
    assert ("  stimulation at most: hip_flexor 60 mA, 400 us, 24 uC, 30 Hz; hip_extensor 60 mA, 400 us, 24 uC, 30 Hz; "
            "knee_flexor 60 mA, 400 us, 24 uC, 30 Hz; knee_extensor 60 mA, 250 us, 15 uC, 30 Hz\n") in completed.stdout
    assert summary["ticks"] == 101 and summary["missed"] == 0 and summary["complete"]
    assert summary["recording"] is None and summary["rms_deg"] == {"hip": None, "knee": None}
    assert summary["latency_us"]["p50"] > 0
    assert "recording: none ([recorder] enabled = false" in completed.stdout
    assert not (tmp_path / "recordings").exists()


@pytest.mark.bus
def test_without_the_privilege_the_loop_runs_normally_and_says_so(tmp_path):
    # Where this process may use SCHED_FIFO (root), the session runs without CAP_SYS_NICE
    # (util-linux setpriv), as an ordinary user's would; elsewhere it is refused anyway.
    prefix = ()
    if realtime_permitted(20):
        if shutil.which("setpriv") is None:
            pytest.skip("SCHED_FIFO is permitted here and setpriv, to take the privilege away, is missing")
        prefix = ("setpriv", "--bounding-set=-sys_nice")
    config = write_config(tmp_path, "unprivileged", mode="realtime", duration_s=1.0, top="realtime_priority = 20")
    summary, completed = run_session(config, tmp_path, prefix=prefix)
    assert "SCHED_FIFO priority 20 is not permitted here" in completed.stdout
    assert "scheduling: normal" in completed.stdout
    assert summary["realtime_priority"] == 0 and summary["ticks"] == 101 and summary["missed"] == 0


@pytest.mark.bus
def test_realtime_session_records_every_tick_once_in_order(tmp_path):
    config = write_config(tmp_path, "realtime", mode="realtime", rate_hz=100, duration_s=5.0)
    summary, _ = run_session(config, tmp_path)
    session = read_session(summary["recording"])
    assert session.complete
    ticks = [e.data["tick"] for e in session.topic("joint_state")]
    assert ticks == list(range(501))
    for topic in session.topics:
        publishers = {}  # seq counts per publisher: diagnostics has one per node
        for entry in session.topic(topic):
            publishers.setdefault(entry.data.get("node", ""), []).append(entry.data["seq"])
        for publisher, sequences in publishers.items():
            assert sequences == list(range(len(sequences))), f"gap or repeat in {topic} from {publisher!r}"
    assert len(session.topic("activation")) >= 500
    assert summary["latency_us"]["p50"] is not None and summary["latency_us"]["p50"] > 0
    # the loop's nodes run at the default SCHED_FIFO priority where this machine permits it
    expected = DEFAULT_REALTIME_PRIORITY if realtime_permitted(DEFAULT_REALTIME_PRIORITY) else 0
    assert summary["realtime_priority"] == expected
    assert_loop_priority(session, expected)


@pytest.mark.bus
def test_sigterm_finishes_the_recording_and_prints_the_summary(tmp_path):
    config = write_config(tmp_path, "stopped", mode="realtime", duration_s=60.0)
    process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config)], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    # not from when the recording exists: on a loaded CI machine that was two seconds before the first tick
    before = read_until_ticking(process)
    time.sleep(1.5)
    process.send_signal(signal.SIGTERM)
    rest, stderr = process.communicate(timeout=60)
    stdout = "".join(before) + rest
    assert process.returncode == 0, stderr
    assert "tracking RMS" in stdout and "recording:" in stdout and "interrupted" in stdout
    path = stdout.split("recording:")[-1].split()[0]
    session = read_session(path)
    assert session.complete
    ticks = [e.data["tick"] for e in session.topic("joint_state")]
    assert ticks == list(range(len(ticks)))
    # one second of ticks before the progress line, 1.5 s after it; far fewer than the 6001 asked for
    assert 200 < len(ticks) < 1500
    # nothing lost on the way out: every publisher's seq unbroken to its last message, which is
    # there: the plant's final diagnostics and the stimulator's zero after the loop stopped
    for topic in ("joint_state", "reference", "activation", "stim", "diagnostics", "stimulator/status"):
        seqs: dict = {}
        for entry in session.topic(topic):
            seqs.setdefault(entry.data.get("node"), []).append(entry.data["seq"])
        assert seqs and all(s == list(range(len(s))) for s in seqs.values()), topic
    plant_final = [e for e in session.topic("diagnostics") if e.data["node"] == "plant" and e.data["counters"]["final"]]
    assert len(plant_final) == 1 and plant_final[0].data["counters"]["ticks"] == len(ticks)
    last_stim = session.topic("stim")[-1].data
    assert all(last_stim[m]["level"] == 0.0 for m in ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor"))


BAD_CONFIGS = [
    ("rate_hz = 'fast'", "rate_hz: expected a number in [1, 5000] (Hz), got 'fast'"),
    ("mode = 'sometimes'", "mode: expected one of 'lockstep', 'realtime', got 'sometimes'"),
    ("duration_s = -1", "duration_s"),
    ("realtime_priority = 100", "realtime_priority"),
    ("colour = 'blue'", "colour: expected one of name, rate_hz,"),
    ("[plant]\nnoise_deg = -1", "plant.noise_deg: expected a number in [0, 20] (deg), got -1"),
    ("[plant]\nnoise = 1", "plant.noise: expected one of model, max_step_s,"),
    ("[recorder]\nenabled = 'yes'", "recorder.enabled: expected true or false, got 'yes'"),
    ("[zenoh]\nlisten = 7447", "zenoh.listen"),
    ("[zenoh]\nconnect = ['7447']", "zenoh.connect[0]: expected a Zenoh endpoint"),
    ("[reference.knee]\ntype = 'zigzag'", "reference.knee.type"),
    ("[reference.knee]\ntype = 'sine'\nmin_deg = 5\nmax_deg = 40", "reference.knee.frequency_hz"),
    ("[controller]\ntype = 'no.such.module:Thing'", "controller.type: expected a module that imports"),
    ("[controller]\ntype = 'pid'\n[controller.knee]\nkp = -1", "controller.knee.kp: expected a number >= 0"),
    ("[stimulator]\nwatchdog_ms = 0", "stimulator.watchdog_ms"),
    ("[plant]\nstate_timeout_ms = 15", "plant.state_timeout_ms: expected at least two periods (20 ms at 100 Hz), "
                                      "got 15"),
    ("rejoin_s = -1", "rejoin_s: expected a number in [0, 3600] (s), got -1"),
]


@pytest.mark.parametrize("text, key", BAD_CONFIGS)
def test_bad_config_is_exit_2_naming_the_key(tmp_path, capsys, text, key):
    """`fesloop run` in-process: one line `<file>: <key>: expected ...`, and nothing started."""
    from fesloop.cli import main

    path = tmp_path / "bad.toml"
    controller = "" if "[controller]" in text else "[controller]\ntype = 'pid'\n"
    path.write_text(f'model = "default"\n{text}\n{controller}', encoding="utf-8")
    code = main(["run", str(path)])
    out, err = capsys.readouterr()
    assert code == 2, err
    assert "Traceback" not in err + out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"{path}: {key}" in lines[0], lines
    assert not (tmp_path / "recordings").exists()  # nothing started


def test_a_bad_config_through_the_console_script_is_exit_2(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('model = "default"\n[plant]\nnoise = 1\n', encoding="utf-8")
    completed = subprocess.run([sys.executable, "-m", "fesloop.cli", "run", str(path)], capture_output=True,
                               text=True, timeout=120)
    assert completed.returncode == 2, completed.stderr
    assert completed.stderr.strip() == (f"fesloop run: error: {path}: plant.noise: expected one of model, max_step_s, "
                                        "initial_hip_deg, initial_knee_deg, noise_deg, quantisation_deg, seed, "
                                        "stim_timeout_ms, state_timeout_ms, start_timeout_s, got an unknown key (did you mean "
                                        "noise_deg?)")


@pytest.mark.bus
def test_a_node_on_a_taken_port_is_exit_2_naming_the_node_and_the_endpoint(tmp_path):
    config = write_config(tmp_path, "taken")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        endpoint = f"tcp/127.0.0.1:{holder.getsockname()[1]}"
        completed = subprocess.run([sys.executable, "-m", "fesloop.cli", "node", "stimulator", "--config", str(config),
                                    "--listen", endpoint], capture_output=True, text=True, timeout=120)
    assert completed.returncode == 2, completed.stderr
    assert "Traceback" not in completed.stderr
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    assert "node stimulator" in lines[0] and endpoint in lines[0] and "already in use" in lines[0], lines[0]
    assert ".rs:" not in lines[0]  # Zenoh's Rust source lines are noise to a user


def test_launcher_ports_are_distinct_free_and_outside_the_ephemeral_range():
    # outgoing connections take their source port from the ephemeral range: a port chosen
    # there could be taken by another node's connect() before the node listening on it binds
    first, last = (int(n) for n in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    ports = free_ports(200)
    assert len(set(ports)) == 200
    assert not [port for port in ports if first <= port <= last]
    for port in ports[:20]:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.bind(("127.0.0.1", port))


def test_whom_a_node_waits_for_follows_from_its_ports_and_the_start_order():
    # each node reaches, before it says it is alive, the earlier-started nodes that read what it
    # publishes; the plant (last) closes the ring: it waits for everyone and nobody waits for it
    assert START_ORDER == ("recorder", "stimulator", "controller", "plant")  # as `fesloop run` starts them
    assert peers_of("recorder") == ()
    assert peers_of("stimulator") == ("recorder",)
    assert peers_of("controller") == ("recorder", "stimulator")
    assert peers_of("plant") == ("recorder", "stimulator", "controller")
    assert peers_of("plant", recorder=False) == ("stimulator", "controller")
    assert PORTS["controller"].topics == ("activation", "reference", "diagnostics", "controller/event")
