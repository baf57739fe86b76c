"""`fesloop replay`: a real lockstep session, recorded, published back over real Zenoh.

Real parts only: `fesloop run` records the session; the replayer runs as its own process; a
fresh recorder process (namespace "replay/leg") or the test's own Zenoh peer receives. The
recordings are read with the mcap library directly, not through our reader.
"""

from __future__ import annotations

import json
import queue
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from bus_helpers import Peer, stop_node
from conftest import cli
from fesloop.nodes.bus import free_port
from session_configs import write_config

pytestmark = pytest.mark.bus

# Generous bounds: other test suites may share the 2 CPUs. Measured idle: the replayer's own
# send-time error p50 100-200 us, p99 80-320 us; recorded intervals vs the original p99 330-460 us.
# The send error is each message's lateness against its recorded time, so one stall of the
# machine makes every message behind it late until the replayer has caught up: in a clean-clone
# run (two test workers) a 21 ms stall put the p99 at 20.2 ms, with p50 171 us and the recorded
# intervals' p99 at 3.8 ms. The typical error (p50) is the replayer's own; the p99 bound is a
# gross failure's (ten 100 Hz periods), not the figure, which the test prints; the interval check
# shows the replay caught up, the span check catches a replay at the wrong pace.
REPLAY_TIMING_P50_US = 2000.0  # the replayer's own send-time error (design target: 1 ms)
REPLAY_TIMING_P99_US = 100000.0
END_TO_END_P99_US = 5000.0  # recorded inter-message intervals, replay vs original (bus + recorder)


def _read(path):
    """[(topic, log_time_ns, payload)] in file order, straight from mcap."""
    with open(path, "rb") as handle:
        return [(channel.topic, message.log_time, message.data)
                for _, channel, message in make_reader(handle).iter_messages(log_time_order=False)]


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    directory = tmp_path_factory.mktemp("session")
    config = write_config(directory, "original", mode="lockstep", duration_s=2.0)
    summary_path = directory / "summary.json"
    completed = subprocess.run([sys.executable, "-m", "fesloop.cli", "run", str(config), "--json", str(summary_path)],
                               capture_output=True, text=True, timeout=240)
    assert completed.returncode == 0, completed.stderr + completed.stdout
    return json.loads(summary_path.read_text())["recording"]


def _replay(*args) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fesloop.cli", "replay", *map(str, args)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _endpoint(process: subprocess.Popen) -> str:
    line = process.stdout.readline()
    match = re.search(r"listening on (tcp/[0-9.]+:[0-9]+)", line)
    assert match, f"no endpoint in {line!r}; stderr: {process.stderr.read() if process.poll() is not None else ''}"
    return match.group(1)


def test_replay_into_a_fresh_recorder_reproduces_every_message_at_its_timing(recording, tmp_path):
    recorded = _read(recording)
    # the drawn scene is not replayed: the new recorder draws its own from the replayed joint states
    drawn = {"leg/scene", "leg/frames"}
    original = [message for message in recorded if message[0] not in drawn]
    assert len(original) < len(recorded)
    # the recorder's session: the same test config, recording everything under replay/leg
    text = write_config(tmp_path, "replayed", mode="lockstep").read_text()
    recorder_config = tmp_path / "replayed.toml"
    recorder_config.write_text('namespace = "replay/leg"\n' + text, encoding="utf-8")
    summary_path = tmp_path / "replay.json"
    replayer = _replay(recording, "--rate", "1", "--wait-for", "recorder", "--json", summary_path)
    recorder = None
    rec_out = rec_err = ""
    try:
        endpoint = _endpoint(replayer)
        recorder = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "node", "recorder", "--config",
                                     str(recorder_config), "--connect", endpoint], stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
        out, err = replayer.communicate(timeout=180)
        assert replayer.returncode == 0, err + out
    finally:
        if replayer.poll() is None:
            replayer.kill()
            replayer.communicate()
        if recorder is not None:
            rec_out, rec_err = stop_node(recorder)
    assert recorder.returncode == 0, rec_err
    replayed_path = rec_out.split("recording:")[-1].strip()
    summary = json.loads(summary_path.read_text())
    assert summary["messages"] == len(original) and summary["passes"] == 1
    assert "timing error" in out and "p99" in out

    replayed = _read(replayed_path)
    original_payloads = {payload for _, _, payload in original}
    pairs = []
    for topic in dict.fromkeys(t for t, _, _ in original):
        sent = [(log, payload) for t, log, payload in original if t == topic]
        received = [(log, payload) for t, log, payload in replayed if t == f"replay/{topic}"]
        # the new recorder records its own diagnostics too (new stamps): set those apart
        own = [payload for _, payload in received if payload not in original_payloads]
        assert all(json.loads(p)["node"] == "recorder" for p in own), topic
        received = [(log, payload) for log, payload in received if payload in original_payloads]
        assert [p for _, p in received] == [p for _, p in sent], f"{topic}: payloads differ (byte for byte, in order)"
        pairs += [(a[0], b[0]) for a, b in zip(sent, received)]
    assert len(pairs) == len(original)
    assert not any(t.startswith("leg/") for t, _, _ in replayed)  # nothing leaked onto the live keys
    assert {t for t, _, _ in replayed} >= {f"replay/{topic}" for topic in drawn}  # drawn anew, once

    pairs.sort()
    sent_times = np.array([p[0] for p in pairs], dtype=float)
    received_times = np.array([p[1] for p in pairs], dtype=float)
    interval_error_us = np.abs(np.diff(received_times) - np.diff(sent_times)) / 1e3
    p50, p99 = np.percentile(interval_error_us, [50, 99])
    own = summary["timing_error_us"]
    print(f"\nreplay timing, replayer's own send error: p50 {own['p50']:.0f} us, p99 {own['p99']:.0f} us, "
          f"max {own['max']:.0f} us; recorded intervals vs original: p50 {p50:.0f} us, p99 {p99:.0f} us, "
          f"max {interval_error_us.max():.0f} us over {len(pairs)} messages")
    assert own["p50"] < REPLAY_TIMING_P50_US and own["p99"] < REPLAY_TIMING_P99_US
    assert p99 < END_TO_END_P99_US
    # the replay took the recording's time, not less (paced) and not much more
    span = (sent_times[-1] - sent_times[0]) / 1e9
    assert abs((received_times[-1] - received_times[0]) / 1e9 - span) < 0.25


def _probe(namespace: str) -> tuple[Peer, object]:
    peer = Peer(free_port(), namespace=namespace)
    token = peer.session.liveliness().declare_token(f"{namespace}/@node/probe")
    return peer, token


def _drain(peer: Peer, quiet_s: float = 0.5, max_s: float = 10.0) -> list[tuple[str, bytes]]:
    """Samples that arrive until none came for quiet_s (or max_s passed), liveliness left out."""
    out = []
    end = time.monotonic() + max_s
    deadline = min(end, time.monotonic() + quiet_s)
    while time.monotonic() < deadline:
        try:
            topic, payload, _ = peer.inbox.get(timeout=0.05)
        except queue.Empty:
            continue
        if "@" not in topic:
            out.append((topic, payload))
            deadline = min(end, time.monotonic() + quiet_s)
    return out


def _window(original, fraction=(0.3, 0.7)):
    """A window (s from the first message) over a fraction of the joint-state ticks (by count:
    lockstep ticks are not evenly spread in time), its ends halfway between two messages."""
    first = original[0][1]
    times = sorted(log for _, log, _ in original)
    states = [log for topic, log, _ in original if topic == "leg/joint_state"]

    def between(log):
        index = times.index(log)
        return (times[index - 1] + log) / 2 - first

    return between(states[int(fraction[0] * len(states))]) / 1e9, between(states[int(fraction[1] * len(states))]) / 1e9


def test_topics_window_prefix_connect_and_max_rate(recording):
    original = _read(recording)
    start, end = _window(original)
    first = original[0][1]
    expected = [(topic[len("leg/"):], payload) for topic, log, payload in sorted(original, key=lambda m: m[1])
                if topic in ("leg/joint_state", "leg/stim") and start * 1e9 <= log - first <= end * 1e9]
    assert 20 < len(expected) < len([m for m in original if m[0] in ("leg/joint_state", "leg/stim")])
    peer, token = _probe("check/leg")
    replayer = None
    try:
        replayer = _replay(recording, "--rate", "max", "--topics", "joint_state,stim", "--start", start, "--end", end,
                           "--prefix", "check", "--connect", peer.endpoint, "--wait-for", "probe")
        out, err = replayer.communicate(timeout=120)
        assert replayer.returncode == 0, err + out
        received = _drain(peer)
    finally:
        if replayer is not None and replayer.poll() is None:
            replayer.kill()
            replayer.communicate()
        token.undeclare()
        peer.close()
    for topic in ("joint_state", "stim"):
        assert [p for t, p in received if t == topic] == [p for t, p in expected if t == topic], topic
    assert {t for t, _ in received} == {"joint_state", "stim"}
    assert "not paced (--rate max)" in out


def test_loop_repeats_until_interrupted(recording):
    original = _read(recording)
    start, end = _window(original, (0.4, 0.5))
    first = original[0][1]
    one_pass = [payload for topic, log, payload in original
                if topic == "leg/joint_state" and start * 1e9 <= log - first <= end * 1e9]
    assert len(one_pass) >= 5
    peer, token = _probe("loop/leg")
    replayer = None
    try:
        replayer = _replay(recording, "--loop", "--rate", "0.5", "--topics", "joint_state", "--start", start,
                           "--end", end, "--prefix", "loop/", "--connect", peer.endpoint, "--wait-for", "probe")
        received = []
        deadline = time.monotonic() + 60
        while len(received) < 2 * len(one_pass) + 2 and time.monotonic() < deadline:
            received += [p for t, p in _drain(peer, 0.2, max_s=1.0) if t == "joint_state"]
        replayer.send_signal(signal.SIGINT)
        out, err = replayer.communicate(timeout=30)
    finally:
        if replayer is not None and replayer.poll() is None:
            replayer.kill()
            replayer.communicate()
        token.undeclare()
        peer.close()
    assert replayer.returncode == 0, err
    assert received[:2 * len(one_pass)] == one_pass * 2  # the same bytes again, pass after pass
    assert "(interrupted)" in out


@pytest.mark.parametrize("args, named", [
    (["--rate", "0"], "--rate"),
    (["--rate", "fast"], "--rate"),
    (["--topics", "joint_state,no_such_topic"], "no_such_topic"),
    (["--start", "1e6"], "nothing to replay"),
    (["--start", "2", "--end", "1"], "--end"),
    (["--prefix", "bad*prefix"], "--prefix"),
    (["--listen", "foo/bar"], "--listen foo/bar"),
])
def test_bad_arguments_are_exit_2_naming_them(recording, args, named):
    completed = cli("replay", recording, *args)  # in this process: argparse's exit and ours, no interpreter start
    assert completed.returncode == 2, completed.stderr
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and named in lines[0] and "Traceback" not in completed.stderr, lines


@pytest.mark.parametrize("content", [None, b"time,hip_angle\n0,0\n", b"\x89MCAP0\r\n" + b"\x00" * 3])
def test_bad_files_are_exit_2_naming_the_file(tmp_path, content):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    if content is None:  # the commonest mistake through the console script itself, as a user meets it
        completed = subprocess.run([sys.executable, "-m", "fesloop.cli", "replay", str(path)], capture_output=True,
                                   text=True, timeout=60)
    else:
        completed = cli("replay", path)
    assert completed.returncode == 2, completed.stderr
    lines = completed.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0] and "Traceback" not in completed.stderr, lines
