"""The recording as a flight recorder: a recorder killed, frozen or stopped in a real session
(`fesloop run`, four processes on loopback Zenoh), a disk that fills under it, a directory that
cannot take the recording, and `fesloop recover` read back by the standard mcap reader.

Real parts only: real processes and signals, a real tmpfs (or a real file-size limit) for the
write errors, real MCAP files read with `mcap.reader.make_reader` and `read_session`.
"""

from __future__ import annotations

import json
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

from bus_helpers import read_until_ticking
from conftest import cli
from fesloop.analysis.recording import read_session
from fesloop.msgs.codec import encode
from fesloop.msgs.types import Diagnostics, Joint, JointState, PeriodStats
from fesloop.nodes.bus import Inbound, ZenohSettings, free_port, zenoh_config
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recorder_watch import SILENT_REPORTS, STOPPED_S, RecorderWatch
from fesloop.nodes.recording import SessionWriter
from session_configs import write_config

MUSCLES = ("hip_flexor", "hip_extensor", "knee_flexor", "knee_extensor")
FLUSH_S = 0.5  # the default [recorder] flush_s: what a killed recorder may lose


# --- helpers ------------------------------------------------------------------------------------

def _start_session(config: Path, *extra) -> tuple[subprocess.Popen, list[str]]:
    process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "run", str(config), *map(str, extra)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return process, read_until_ticking(process)


def _recorder_pid(launcher: subprocess.Popen) -> int:
    """The recorder process the launcher started (its child running ``node recorder``)."""
    children = Path(f"/proc/{launcher.pid}/task/{launcher.pid}/children").read_text().split()
    for pid in children:
        if Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[3:5] == [b"node", b"recorder"]:
            return int(pid)
    raise AssertionError(f"no recorder among the launcher's children {children}")


def _finish(process: subprocess.Popen, before: list[str]) -> tuple[str, str]:
    try:
        rest, stderr = process.communicate(timeout=90)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    return "".join(before) + rest, stderr


def _recording_path(stdout: str) -> Path:
    return Path(re.search(r"^recording: (\S+\.mcap)", stdout, re.MULTILINE)[1])


class _Observer:
    """A Zenoh peer of the test connected to the session's nodes (from the launcher's ``nodes:``
    line): every leg/stim and leg/joint_state it hears, with its arrival time."""

    def __init__(self, nodes_line: str):
        endpoints = re.findall(r"(tcp/127\.0\.0\.1:\d+)", nodes_line)
        settings = ZenohSettings(listen=(f"tcp/127.0.0.1:{free_port()}",), connect=tuple(endpoints), gossip=False)
        self.session = zenoh.open(zenoh_config(settings))
        self.heard: list[tuple[str, dict, int]] = []
        self._lock = threading.Lock()
        self._subscribers = [self.session.declare_subscriber(f"leg/{topic}", self._on) for topic in
                             ("stim", "joint_state")]

    def _on(self, sample) -> None:
        with self._lock:
            self.heard.append((str(sample.key_expr), json.loads(sample.payload.to_bytes()), time.time_ns()))

    def close(self) -> list[tuple[str, dict, int]]:
        for subscriber in self._subscribers:
            subscriber.undeclare()
        self.session.close()
        with self._lock:
            return list(self.heard)


def _by_publisher(entries) -> dict:
    """seq per publisher (diagnostics and statuses: per node) in file order."""
    seqs: dict = {}
    for entry in entries:
        seqs.setdefault(entry.data.get("node"), []).append(entry.data["seq"])
    return seqs


# --- a recorder lost in a real session -------------------------------------------------------------

@pytest.mark.bus
def test_a_killed_required_recorder_ends_the_session_stimulation_first_and_its_file_recovers(tmp_path):
    """SIGKILL, [recorder] required (the default): the launcher names the recorder and the
    truncated file, stops the controller and the stimulator (zero output) while the plant still
    runs, exits non-zero; the file reads up to about a second before the kill, and `fesloop
    recover` makes it complete and indexed for the standard mcap reader."""
    config = write_config(tmp_path, "killed", mode="realtime", rate_hz=100, duration_s=60.0)
    process, before = _start_session(config)
    observer = _Observer(next(line for line in before if "nodes:" in line))
    try:
        time.sleep(0.5)
        kill_ns = time.time_ns()
        os.kill(_recorder_pid(process), signal.SIGKILL)
        stdout, stderr = _finish(process, before)
    finally:
        heard = observer.close()
    assert process.returncode == 1, (stdout, stderr)
    assert "recorder lost at" in stdout and "killed by SIGKILL" in stdout and "ending the session" in stdout
    assert "the recorder was lost" in stderr and "killed by SIGKILL" in stderr
    path = _recording_path(stdout)
    line = next(line for line in stdout.splitlines() if line.startswith(f"recording: {path} is truncated"))
    readable = int(re.search(r"(\d+) messages readable", line)[1])
    assert f"`fesloop recover {path}`" in line

    session = read_session(path)
    assert not session.complete and len(session) == readable > 0
    states = session.topic("joint_state")
    assert [e.data["tick"] for e in states] == list(range(len(states)))  # every tick up to the loss, once
    lost_s = (kill_ns - states[-1].log_time_ns) / 1e9
    assert lost_s < FLUSH_S + 0.6, lost_s  # at most about a second
    assert len(states) < 1500  # the session ended at the loss, not after 60 s

    # stimulation went to zero while the plant still ran: a joint state came after the zero
    zero = [all(data[m]["level"] == 0.0 for m in MUSCLES) for key, data, when in heard if key == "leg/stim"]
    stim_times = [when for key, data, when in heard if key == "leg/stim"]
    assert zero and zero[-1], "the stimulator's last output was not zero"
    first_of_last_zeros = len(zero) - zero[::-1].index(False) if False in zero else 0
    zero_at = stim_times[first_of_last_zeros]
    assert zero_at > kill_ns and any(key == "leg/joint_state" and when > zero_at for key, _, when in heard)

    # recover: a complete, indexed copy beside it, read by the standard reader through its index
    result = cli("recover", path)
    assert result.returncode == 0, result.stderr
    recovered = path.with_name(f"{path.stem}-recovered.mcap")
    assert f"-> {recovered}: kept {readable} messages" in result.stdout
    with open(recovered, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes
        assert summary.statistics.message_count == readable
        counts: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        assert counts == {topic: len(entries) + len(session.undecodable.get(topic, []))
                          for topic, entries in session.messages.items()}
        assert {m.name for m in reader.iter_metadata()} == {"session", "recovered"}
        assert {a.name: a.data for a in reader.iter_attachments()} == session.attachments
    again = read_session(recovered)
    assert again.complete and [e.data for e in again.topic("joint_state")] == [e.data for e in states]
    assert read_session(path).messages.keys() == session.messages.keys() and path.stat().st_size > 0  # untouched


@pytest.mark.bus
def test_a_frozen_recorder_not_required_lets_the_session_go_on(tmp_path):
    """SIGSTOP, [recorder] required = false: the launcher says the recorder is lost and when,
    the session runs its whole duration, exits 0, and the file holds every tick up to about a
    second before the freeze."""
    config = write_config(tmp_path, "frozen", mode="realtime", rate_hz=100, duration_s=4.0, extra="required = false\n")
    summary_path = tmp_path / "summary.json"
    process, before = _start_session(config, "--json", summary_path)
    recorder = _recorder_pid(process)
    try:
        time.sleep(0.5)
        stop_ns = time.time_ns()
        os.kill(recorder, signal.SIGSTOP)
        stdout, stderr = _finish(process, before)
    finally:
        try:
            os.kill(recorder, signal.SIGKILL)  # gone already unless the launcher failed
        except ProcessLookupError:
            pass
    assert process.returncode == 0, (stdout, stderr)
    assert re.search(r"recorder lost at [\d.]+ s: frozen \(stopped by a signal, SIGSTOP\).*the session goes on", stdout)
    summary = json.loads(summary_path.read_text())
    lost = summary["recorder_lost"]
    assert lost["reason"].startswith("frozen") and not lost["ended_session"] and summary["recorder_required"] is False
    assert 1.0 < lost["at_s"] < 4.0
    assert summary["ticks"] == 401 and summary["complete"]  # the plant ran the whole session

    states = read_session(_recording_path(stdout)).topic("joint_state")
    ticks = [e.data["tick"] for e in states]
    assert ticks == sorted(set(ticks))  # what came after the thaw may have a gap, never a repeat
    unbroken = next((i for i, tick in enumerate(ticks) if tick != i), len(ticks))  # ticks 0, 1, ... without a gap
    assert unbroken > 0 and (stop_ns - states[unbroken - 1].log_time_ns) / 1e9 < FLUSH_S + 0.6


@pytest.mark.bus
def test_sigterm_to_the_recorder_loses_nothing_published_before_it(tmp_path):
    """SIGTERM to the recorder mid-session: it keeps receiving until its linger ends and
    finishes the file; every message on every topic from tick 0 up to after the stop is there,
    each publisher's seq unbroken; the session then ends ([recorder] required)."""
    config = write_config(tmp_path, "termed", mode="realtime", rate_hz=100, duration_s=60.0)
    process, before = _start_session(config)
    time.sleep(0.5)
    stop_ns = time.time_ns()
    os.kill(_recorder_pid(process), signal.SIGTERM)
    stdout, stderr = _finish(process, before)
    assert process.returncode == 1, (stdout, stderr)
    assert "recorder lost at" in stdout and "stopped (exit status 0)" in stdout
    session = read_session(_recording_path(stdout))
    assert session.complete
    for topic in ("joint_state", "reference", "activation", "stim"):
        entries = session.topic(topic)
        assert [e.data["seq"] for e in entries] == list(range(len(entries))), topic
        assert entries[-1].publish_time_ns > stop_ns, topic  # the recorder heard it after the stop
    for topic in ("diagnostics", "stimulator/status"):
        for node, seqs in _by_publisher(session.topic(topic)).items():
            assert seqs == list(range(len(seqs))), (topic, node)


# --- a disk that fills, a directory that cannot take the recording ------------------------------------

@contextmanager
def _tmpfs(path: Path, size: str, *options: str, required: bool = True):
    """A real tmpfs of `size` at `path` (yields True); if this machine does not let us mount
    (not root, no mount), skips the test, or yields False if not `required`."""
    path.mkdir(parents=True, exist_ok=True)
    done = None
    if os.geteuid() == 0 and shutil.which("mount") is not None:
        done = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join((f"size={size}", *options)), "tmpfs",
                               str(path)], capture_output=True, text=True)
    if done is None or done.returncode != 0:
        if required:
            pytest.skip("cannot mount a tmpfs here (it needs root)")
        yield False
        return
    try:
        yield True
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def _fill(directory: Path) -> None:
    """Write a file in `directory` until the file system refuses (ENOSPC)."""
    with open(directory / "filler", "wb", buffering=0) as filler:
        block = b"\0" * 65536
        try:
            while True:
                filler.write(block)
        except OSError as error:
            assert error.errno == 28, error  # ENOSPC
        try:
            while True:
                filler.write(b"\0" * 512)
        except OSError:
            pass


@pytest.mark.parametrize("problem", ["read-only", "full", "too-small", "not-a-directory"])
def test_a_directory_that_cannot_take_the_recording_is_one_line_before_anything_starts(tmp_path, problem):
    directory = tmp_path / "recordings"
    if problem == "not-a-directory":
        (tmp_path / "recordings").write_text("a file where the directory should be")
        directory = tmp_path / "recordings" / "sub"
        context, expected = _nothing(), "Not a directory"
    elif problem == "read-only":
        context, expected = _tmpfs(tmp_path / "recordings", "1m", "ro"), "Read-only file system"
    elif problem == "full":
        context, expected = _tmpfs(tmp_path / "recordings", "256k"), "No space left on device"
    else:  # room for a little, not for this session's recording
        context, expected = _tmpfs(tmp_path / "recordings", "512k"), "free, the recording needs about 1.6 MB"
    with context:
        if problem == "full":
            _fill(directory)
        config = write_config(tmp_path, "nospace", mode="realtime", duration_s=5.0)
        config.write_text(config.read_text().replace(f'directory = "{tmp_path / "recordings"}"',
                                                     f'directory = "{directory}"'))
        result = cli("run", config)
        assert result.returncode == 2, (result.stdout, result.stderr)
        assert result.stderr.count("\n") == 1 and str(directory) in result.stderr and expected in result.stderr
        assert result.stdout == ""  # no session line: nothing started
        if directory.is_dir():
            assert not list(directory.glob("*.mcap"))


@contextmanager
def _nothing():
    yield


RECORDER_ALONE = """\
name = "filling"
rate_hz = 100
mode = "realtime"
duration_s = 1.0
[recorder]
directory = "{directory}"
flush_s = 0.1
[zenoh]
connect = ["{endpoint}"]
"""


@pytest.mark.bus
def test_a_write_error_mid_session_ends_the_recorder_with_one_line_and_keeps_what_was_written(tmp_path):
    """The disk fills under a running recorder (a real tmpfs filled by another file; without
    root, a real file-size limit, EFBIG): it exits 1 with one line naming the file and the
    reason, and every message written before is readable."""
    port = free_port()
    hub = zenoh.open(zenoh_config(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",), gossip=False)))
    mount = tmp_path / "disk"
    limit = 256 * 1024
    with _tmpfs(mount, "2m", required=False) as use_tmpfs:
        config = tmp_path / "filling.toml"
        config.write_text(RECORDER_ALONE.format(directory=mount, endpoint=f"tcp/127.0.0.1:{port}"))

        def limit_file_size():  # Python ignores SIGXFSZ: a write past the limit fails with EFBIG
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

        child = subprocess.Popen([sys.executable, "-m", "fesloop.nodes.recorder", "--config", str(config)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 preexec_fn=None if use_tmpfs else limit_file_size)
        try:
            path = Path(child.stdout.readline().removeprefix("recording to: ").strip())
            deadline = time.monotonic() + 30
            while not any(r.ok for r in hub.liveliness().get("leg/@node/recorder", timeout=0.5)):
                assert time.monotonic() < deadline and child.poll() is None, child.communicate()
            publisher = hub.declare_publisher("leg/joint_state", congestion_control=zenoh.CongestionControl.BLOCK)
            seq = 0

            def publish(count):
                nonlocal seq
                for _ in range(count):
                    stamp = time.time_ns()
                    publisher.put(encode(JointState(seq=seq, stamp_ns=stamp, tick=seq, hip=Joint(angle=0.1 * seq,
                                  velocity=0.0), knee=Joint(angle=stamp % 1000 / 1e3, velocity=0.0))))
                    seq += 1

            publish(300)
            time.sleep(0.3)  # flushed (flush_s = 0.1)
            before_error = seq
            if use_tmpfs:
                _fill(mount)
            while child.poll() is None and time.monotonic() < deadline + 30:
                publish(200)
                time.sleep(0.02)
            publisher.undeclare()
            stdout, stderr = child.communicate(timeout=30)
        finally:
            if child.poll() is None:
                child.kill()
                child.communicate()
            hub.close()
        assert child.returncode == 1, (stdout, stderr)
        reason = "No space left on device" if use_tmpfs else "File too large"
        assert stderr.count("\n") == 1 and str(path) in stderr and reason in stderr, stderr
        session = read_session(path)
        assert not session.complete
        seqs = [e.data["seq"] for e in session.topic("joint_state")]
        assert seqs == list(range(len(seqs))) and len(seqs) >= before_error


# --- fesloop recover without a session ------------------------------------------------------------

def _written(tmp_path: Path, count: int) -> Path:
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=16 * 1024, flush_s=10.0)
    writer = SessionWriter(settings, "cut", session={"mode": "realtime"},
                           attachments=[("config/cut.toml", b"name = 'cut'", "application/toml")])
    for i in range(count):
        writer.add("leg/joint_state", encode(JointState(seq=i, stamp_ns=1000 + i, tick=i, hip=Joint(angle=i * 1e-3,
                   velocity=0.0), knee=Joint(angle=(i * 7919) % 1000 / 1e3, velocity=0.0))), 2000 + i)
    writer.add("leg/custom", b"\xffnot json", 10**9)
    return writer.finish()


def test_recover_keeps_every_whole_chunk_of_a_cut_file_skips_a_damaged_one_and_never_overwrites(tmp_path):
    complete = _written(tmp_path, 3000)
    data = complete.read_bytes()
    with open(complete, "rb") as stream:
        chunks = make_reader(stream).get_summary().chunk_indexes
    assert len(chunks) >= 4
    middle = chunks[len(chunks) * 2 // 3]
    end = middle.chunk_start_offset + middle.chunk_length // 2  # as a writer killed while writing a chunk leaves it
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:end])
    expected = read_session(cut)  # what the linear scan reads
    assert not expected.complete and 0 < len(expected.topic("joint_state")) < 3000
    (tmp_path / "cut-recovered.mcap").write_bytes(b"someone's file")

    result = cli("recover", cut)
    assert result.returncode == 0, result.stderr
    out = tmp_path / "cut-recovered-2.mcap"
    assert (tmp_path / "cut-recovered.mcap").read_bytes() == b"someone's file"
    assert cut.read_bytes() == data[:end]
    kept = len(expected.topic("joint_state"))
    assert f"kept {kept} messages on 1 channels" in result.stdout and "ends inside a chunk record" in result.stdout
    with open(out, "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_summary().statistics.message_count == kept
        assert [m.sequence for _, _, m in reader.iter_messages()] == list(range(kept))
    assert read_session(out).attachments == {"config/cut.toml": b"name = 'cut'"}

    # a flipped byte inside the second chunk: that chunk is skipped, the ones after it kept
    damaged = bytearray(data)
    second = chunks[1]
    damaged[second.chunk_start_offset + second.chunk_length - 100] ^= 0xFF
    (tmp_path / "damaged.mcap").write_bytes(damaged[: chunks[-1].chunk_start_offset + chunks[-1].chunk_length])
    result = cli("recover", tmp_path / "damaged.mcap", "--out", tmp_path / "fixed.mcap")
    assert result.returncode == 0, result.stderr
    assert "left out: 1 damaged records" in result.stdout
    fixed = read_session(tmp_path / "fixed.mcap")
    seqs = [e.data["seq"] for e in fixed.topic("joint_state")]
    assert 0 < len(seqs) < 3000 and seqs[-1] == 2999 and seqs == sorted(seqs)

    # already complete and indexed: nothing written
    result = cli("recover", complete)
    assert result.returncode == 0 and "already complete and indexed (3001 messages" in result.stdout
    assert not complete.with_name(f"{complete.stem}-recovered.mcap").exists()


@pytest.mark.parametrize("name, content, expected", [
    ("missing.mcap", None, "no such recording"),
    ("empty.mcap", b"", "is empty (0 bytes), not an MCAP file"),
    ("text.mcap", b"name = 'not a recording'\n", "not an MCAP file"),
    ("magic-only.mcap", b"\x89MCAP0\r\n", None),
])
def test_recover_bad_input_is_one_line_exit_2(tmp_path, name, content, expected):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    result = cli("recover", path)
    if expected is None:  # the magic and nothing else: a valid, empty recovery
        assert result.returncode == 0 and "kept 0 messages" in result.stdout
        assert make_reader(open(tmp_path / "magic-only-recovered.mcap", "rb")).get_summary() is not None
        return
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.count("\n") == 1 and str(path) in result.stderr and expected in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ([name] if content is not None else [])


def test_recover_into_a_directory_that_cannot_take_it_is_one_line_and_leaves_no_partial_file(tmp_path):
    cut = tmp_path / "cut.mcap"
    data = _written(tmp_path, 3000).read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    (tmp_path / "file").write_text("not a directory")
    result = cli("recover", cut, "--out", tmp_path / "file" / "x.mcap")
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "Not a directory" in result.stderr
    with _tmpfs(tmp_path / "small", "16k") as mounted:  # room for the start of the copy, not all of it
        assert mounted
        result = cli("recover", cut, "--out", tmp_path / "small")
        assert result.returncode == 2, result.stdout
        assert result.stderr.count("\n") == 1 and "No space left on device" in result.stderr
        assert list((tmp_path / "small").iterdir()) == []  # no half-written file under any name
    assert cut.read_bytes() == data[: len(data) // 2]


# --- the launcher's watch, on a real process and real diagnostics payloads -------------------------

def _diagnostics(node: str, ticks: int) -> Inbound:
    message = Diagnostics(seq=0, stamp_ns=time.time_ns(), node=node, late=0, missed=0, rejected=0,
                          period=PeriodStats(mean_us=0.0, p50_us=0.0, p99_us=0.0, max_us=0.0),
                          counters={"ticks": ticks})
    return Inbound(topic="diagnostics", payload=encode(message), receive_ns=time.time_ns(),
                   receive_monotonic_ns=time.monotonic_ns())


def test_the_watch_calls_a_recorder_lost_when_stopped_silent_or_gone_and_not_before():
    process = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        watch = RecorderWatch(process, rate_hz=100)
        for second in range(1, SILENT_REPORTS):  # the recorder reports late, the launcher stalled: all in the inbox
            watch.heard(_diagnostics("plant", 100 * second))
        watch.heard(_diagnostics("recorder", 0))
        watch.heard(_diagnostics("stimulator", 0))
        watch.heard(Inbound("diagnostics", b"\x00 not a message", 0, 0))
        assert watch.check() is None
        for second in range(SILENT_REPORTS - 1):
            watch.heard(_diagnostics("plant", 500 + 100 * second))
        assert watch.check() is None  # four plant reports since the recorder's: not yet
        watch.heard(_diagnostics("plant", 1000))
        loss = watch.check()
        assert loss.reason.startswith("silent") and loss.at_s is not None and watch.check() is None  # said once

        frozen = RecorderWatch(process, rate_hz=100)
        os.kill(process.pid, signal.SIGSTOP)
        stopped = time.monotonic()
        while (loss := frozen.check()) is None and time.monotonic() < stopped + 5:
            time.sleep(0.02)  # as the launcher's loop looks
        assert time.monotonic() - stopped >= STOPPED_S  # a moment's stop is not a loss
        assert loss.reason.startswith("frozen") and loss.at_s is None  # no plant report yet: before the loop
        os.kill(process.pid, signal.SIGCONT)

        gone = RecorderWatch(process, rate_hz=100)
        process.kill()
        process.wait()
        assert gone.check().reason == "killed by SIGKILL"
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
