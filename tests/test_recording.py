"""Recordings: SessionWriter -> MCAP -> read_session round trip, crash safety under SIGKILL, the
recorder node in its own process over real Zenoh, and files that are not MCAP.

Real parts only: real files, real child processes, a real Zenoh session on 127.0.0.1.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

import fesloop
from fesloop.analysis.recording import read_session
from fesloop.errors import UserError
from fesloop.msgs.codec import decode, encode
from fesloop.msgs.schema import DIALECT, json_schema
from fesloop.msgs.types import (Activation, Diagnostics, EStop, Joint, JointState, PeriodStats)
from fesloop.nodes.bus import free_port
from fesloop.nodes.config import RecorderSettings, load_session
from fesloop.nodes.recording import SessionWriter, recording_path

REPO = Path(__file__).resolve().parent.parent


def _session_toml(tmp_path: Path, *, name="rectest", extra="") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(f"""\
        name = "{name}"
        rate_hz = 500
        mode = "realtime"
        duration_s = 5.0
        model = "default"
        namespace = "leg"

        [recorder]
        directory = "{(tmp_path / 'recordings').as_posix()}"
        flush_s = 0.2
        """) + extra, encoding="utf-8")
    return path


def _joint_state(seq: int, stamp_ns: int) -> JointState:
    return JointState(seq=seq, stamp_ns=stamp_ns, tick=seq, hip=Joint(angle=0.01 * seq, velocity=-0.5),
                      knee=Joint(angle=0.8 - 0.001 * seq, velocity=0.25))


def _activation(seq: int, stamp_ns: int) -> Activation:
    return Activation(seq=seq, stamp_ns=stamp_ns, tick=seq, controller="pid", hip_flexor=0.0, hip_extensor=0.1,
                      knee_flexor=0.2, knee_extensor=0.3, internals={"p": 0.5, "i": -0.25, "d": 0.0})


# --- (a) write, read back ---------------------------------------------------------------------

def test_round_trip_every_message_schema_metadata_and_attachments(tmp_path):
    config = load_session(_session_toml(tmp_path), check_parts=False)
    base = time.time_ns()
    sent: dict[str, list[tuple[int, int, int, bytes]]] = {}  # topic -> (log, publish, seq, payload)

    def add(writer, topic, payload, log_time, publish_time, seq):
        writer.add(topic, payload, log_time)
        sent.setdefault(topic, []).append((log_time, publish_time, seq, payload))

    with SessionWriter.for_session(config) as writer:
        for i in range(3000):
            stamp = base + i * 2_000_000
            add(writer, "leg/joint_state", encode(_joint_state(i, stamp)), stamp + 150_000, stamp, i)
            add(writer, "leg/activation", encode(_activation(i, stamp + 1)), stamp + 400_000, stamp + 1, i)
            if i % 500 == 0:
                diagnostics = Diagnostics(seq=i // 500, stamp_ns=stamp, node="plant",
                                          period=PeriodStats(mean_us=2000.0, p50_us=2000.0, p99_us=2100.0,
                                                             max_us=2500.0),
                                          late=0, missed=0, rejected=0, counters={"ticks": i})
                add(writer, "leg/diagnostics", encode(diagnostics), stamp + 500_000, stamp, i // 500)
        # a topic msgs does not know: a schemaless json channel
        add(writer, "leg/custom/trace", json.dumps({"seq": 7, "stamp_ns": base, "x": [1, 2, 3]}).encode(),
            base + 10, base, 7)
        # 2**32 + 5 does not fit MCAP's uint32 sequence: stored modulo 2**32
        add(writer, "leg/estop", encode(EStop(seq=2**32 + 5, stamp_ns=base + 3, reason="test", source="pytest")),
            base + 20, base + 3, 5)
        # not JSON: recorded raw on its channel, publish_time = log_time, counted
        writer.add("leg/joint_state", b"\xff\x00 not json", base + 99)
        writer.add("leg/joint_state", b"[1, 2, 3]", base + 100)
        assert writer.stats["leg/joint_state"].undecodable == 2
        assert writer.stats["leg/joint_state"].written == 3002
        path = writer.path
    assert writer.finish() == path  # idempotent
    assert path.parent == tmp_path / "recordings" and path.name.endswith("-rectest.mcap")

    session = read_session(path)
    assert session.complete and session.problem is None
    assert set(session.messages) == set(sent)
    for topic, expected in sent.items():
        entries = session.messages[topic]
        assert len(entries) == len(expected), topic
        for entry, (log_time, publish_time, seq, payload) in zip(entries, expected):
            assert entry.log_time_ns == log_time
            assert entry.publish_time_ns == publish_time
            assert entry.sequence == seq
            assert entry.data == json.loads(payload)
    assert session.topic("joint_state") is session.messages["leg/joint_state"]
    assert session.topic("estop")[0].data["seq"] == 2**32 + 5
    assert session.undecodable["leg/joint_state"] == [(base + 99, b"\xff\x00 not json"), (base + 100, b"[1, 2, 3]")]

    # what the file says, read with mcap itself: what Foxglove sees
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    assert all(c.message_encoding == "json" for c in channels.values())
    assert channels["leg/custom/trace"].schema_id == 0
    for topic, cls in (("leg/joint_state", JointState), ("leg/activation", Activation),
                       ("leg/diagnostics", Diagnostics), ("leg/estop", EStop)):
        schema = summary.schemas[channels[topic].schema_id]
        assert schema.encoding == "jsonschema" and schema.name == f"fesloop.msgs.{cls.__name__}"
        document = json.loads(schema.data)
        assert document == json_schema(cls) == session.schemas[topic][1]
        validate = _check_is_json_schema(document, topic)
        for entry in session.messages[topic][:200]:  # the recorded payloads are valid messages
            decode(cls, json.dumps(entry.data).encode())
            validate(entry.data)
    assert session.schemas["leg/custom/trace"] is None

    info = session.info
    assert info["fesloop_version"] == fesloop.__version__
    assert (info["config_name"], info["mode"], info["rate_hz"], info["namespace"]) == ("rectest", "realtime",
                                                                                      "500", "leg")
    assert abs(int(info["start_time_ns"]) - writer.start_ns) == 0 and info["start_time"].startswith("20")
    assert session.metadata["session_end"]["written"] == str(sum(len(v) for v in sent.values()) + 2)
    assert session.metadata["session_end"]["undecodable"] == "2"
    assert session.attachments["config/rectest.toml"] == config.text.encode()
    assert session.attachments["subject/default.toml"] == config.subject_files()[0].read_bytes()


def _check_is_json_schema(document, where="schema"):
    """Check a JSON Schema (draft 2020-12) document: with jsonschema's check_schema when that
    package is installed, and structurally in any case. Returns a validator of instances (a
    no-op without jsonschema)."""
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    validate = lambda instance: None  # noqa: E731
    if jsonschema is not None:
        jsonschema.Draft202012Validator.check_schema(document)
        validate = jsonschema.Draft202012Validator(document).validate
    assert document["$schema"] == DIALECT, where
    keywords = {"$schema", "title", "description", "type", "properties", "required", "additionalProperties",
                "minimum", "maximum", "enum", "items", "default"}
    types = {"object", "array", "string", "number", "integer", "boolean", "null"}

    def walk(node, path):
        assert isinstance(node, dict), path
        assert set(node) <= keywords, (path, set(node) - keywords)
        if "type" in node:
            assert node["type"] in types, path
        if node.get("type") == "object" and "properties" in node:
            assert set(node.get("required", [])) <= set(node["properties"]), path
            for name, child in node["properties"].items():
                walk(child, f"{path}.{name}")
        if isinstance(node.get("additionalProperties"), dict):
            walk(node["additionalProperties"], f"{path}.*")
        if "items" in node:
            walk(node["items"], f"{path}[]")
        for bound in ("minimum", "maximum"):
            if bound in node:
                assert isinstance(node[bound], (int, float)) and not isinstance(node[bound], bool), path

    walk(document, where)
    assert {"seq", "stamp_ns"} <= set(document["required"]), where
    return validate


def test_never_overwrites_an_existing_recording(tmp_path):
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=64 * 1024, flush_s=1.0)
    now = time.time_ns()
    taken = {recording_path(tmp_path, "same", now + k * 1_000_000_000) for k in range(3)}
    for path in taken:
        path.write_bytes(b"someone else's file")
    writer = SessionWriter(settings, "same")
    writer.finish()
    assert writer.path not in taken and writer.path.name.endswith("-same-2.mcap")
    assert all(p.read_bytes() == b"someone else's file" for p in taken)
    assert len(read_session(writer.path)) == 0


# --- (b) crash safety -------------------------------------------------------------------------

CRASH_CHILD = """
import sys, time
from pathlib import Path
from fesloop.msgs.codec import encode
from fesloop.msgs.types import Joint, JointState
from fesloop.nodes.config import RecorderSettings
from fesloop.nodes.recording import SessionWriter

flush_s = float(sys.argv[2])
settings = RecorderSettings(enabled=True, directory=Path(sys.argv[1]), chunk_size_bytes=256 * 1024, flush_s=flush_s)
writer = SessionWriter(settings, "crash", session={"mode": "realtime"},
                       attachments=[("config/crash.toml", b"name = 'crash'", "application/toml")])
print(writer.path, flush=True)
seq = flushes = 0
while True:  # about 2 kHz, two topics, until SIGKILL
    now = time.time_ns()
    state = JointState(seq=seq, stamp_ns=now, tick=seq, hip=Joint(angle=0.1, velocity=0.0),
                       knee=Joint(angle=0.2, velocity=0.0))
    writer.add("leg/joint_state", encode(state), time.time_ns())
    writer.add("leg/diagnostics_like", b'{"seq": %d, "stamp_ns": %d}' % (seq, now), time.time_ns())
    if writer.flushes != flushes:  # report what is on disk now: at least messages 0..seq-1 of both topics
        flushes = writer.flushes
        print("flushed", seq, flush=True)
    seq += 1
    time.sleep(0.0005)
"""


def test_sigkill_loses_at_most_the_last_flush_period(tmp_path):
    flush_s = 0.1
    child = subprocess.Popen([sys.executable, "-c", CRASH_CHILD, str(tmp_path), str(flush_s)],
                             stdout=subprocess.PIPE, text=True)
    reports: list[int] = []  # seq of the last message of each flush the child reported
    try:
        path = Path(child.stdout.readline().strip())
        reader = threading.Thread(target=lambda: reports.extend(int(line.split()[1]) for line in child.stdout
                                                                if line.startswith("flushed")), daemon=True)
        reader.start()
        deadline = time.monotonic() + 60
        while len(reports) < 10 and time.monotonic() < deadline:  # a second or so of writing
            time.sleep(0.01)
        flushed_before_kill = reports[-1] if reports else -1
        kill_ns = time.time_ns()
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        reader.join(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
            child.wait()
    assert child.returncode == -signal.SIGKILL
    assert flushed_before_kill > 0, "the child never flushed"

    session = read_session(path)
    assert not session.complete  # no summary: recovered by the linear scan
    assert session.info["config_name"] == "crash" and session.info["mode"] == "realtime"
    assert session.attachments["config/crash.toml"] == b"name = 'crash'"
    for topic in ("leg/joint_state", "leg/diagnostics_like"):
        entries = session.messages[topic]
        sequences = [entry.sequence for entry in entries]
        assert sequences == list(range(len(sequences))), topic  # a prefix of what was written, no holes
        assert [entry.data["seq"] for entry in entries] == sequences
        # everything the child had flushed when it was killed is there ...
        assert len(entries) >= flushed_before_kill, topic
        # ... which is everything written more than about flush_s before the kill (plus the
        # time to the next message and the flush itself, and scheduling stalls on a busy machine)
        lost_s = (kill_ns - entries[-1].log_time_ns) / 1e9
        assert lost_s < flush_s + 0.5, (topic, lost_s)
    print(f"\nrecovered {len(session.messages['leg/joint_state'])} joint states (the child had reported "
          f"at least {flushed_before_kill} flushed); the last written "
          f"{(kill_ns - session.messages['leg/joint_state'][-1].log_time_ns) / 1e6:.0f} ms before the kill")


# --- (c) the recorder node over Zenoh ---------------------------------------------------------

def _hub(port: int) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(config)


def _wait_alive(session: zenoh.Session, key: str, timeout_s: float, child: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if child.poll() is not None:
            raise AssertionError(f"the recorder exited early ({child.returncode}): {child.communicate()}")
        if any(reply.ok is not None for reply in session.liveliness().get(key, timeout=0.5)):
            return
        time.sleep(0.05)
    raise AssertionError(f"{key} never appeared")


@pytest.mark.bus
@pytest.mark.parametrize("stop_signal, count", [(signal.SIGTERM, 2000), (signal.SIGINT, 200)])
def test_recorder_process_records_every_sample_exactly_once(tmp_path, stop_signal, count):
    port = free_port()
    config_path = _session_toml(tmp_path, extra=f'\n[zenoh]\nconnect = ["tcp/127.0.0.1:{port}"]\n')
    with _hub(port) as session:
        child = subprocess.Popen([sys.executable, "-m", "fesloop.nodes.recorder", "--config", str(config_path)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        token = publishers = None
        try:
            _wait_alive(session, "leg/@node/recorder", 30.0, child)
            token = session.liveliness().declare_token("leg/@node/tester")  # not a sample: never recorded
            block = zenoh.CongestionControl.BLOCK  # this test publisher never drops; the recorder must not
            publishers = {name: session.declare_publisher(f"leg/{name}", congestion_control=block)
                          for name in ("joint_state", "activation", "custom/trace")}
            for i in range(count):
                stamp = time.time_ns()
                publishers["joint_state"].put(encode(_joint_state(i, stamp)))
                publishers["activation"].put(encode(_activation(i, stamp)))
                publishers["custom/trace"].put(json.dumps({"seq": i, "stamp_ns": stamp}).encode())
            publishers["custom/trace"].put(b"\x00garbage")
            child.send_signal(stop_signal)  # at once: what is in flight must still be recorded
            stdout, stderr = child.communicate(timeout=60)
        finally:
            if child.poll() is None:
                child.kill()
                child.communicate()
            for publisher in (publishers or {}).values():
                publisher.undeclare()
            if token is not None:
                token.undeclare()
    assert child.returncode == 0, stderr
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("recording: "), stdout
    path = Path(last.removeprefix("recording: "))
    assert path.parent == tmp_path / "recordings"

    recording = read_session(path)
    assert recording.complete
    assert not [topic for topic in recording.messages if "@" in topic]
    for name in ("joint_state", "activation", "custom/trace"):
        entries = recording.messages[f"leg/{name}"]
        assert [e.sequence for e in entries] == list(range(count)), name  # every seq, once, in order
        assert [e.data["seq"] for e in entries] == list(range(count)), name
        assert all(e.publish_time_ns == e.data["stamp_ns"] <= e.log_time_ns for e in entries), name
    assert recording.undecodable["leg/custom/trace"][0][1] == b"\x00garbage"
    assert recording.info["config_name"] == "rectest"
    assert "config/rectest.toml" in recording.attachments and "subject/default.toml" in recording.attachments
    # the recorder's own diagnostics are recorded; the last one counts everything before it
    own = [e.data for e in recording.topic("diagnostics") if e.data["node"] == "recorder"]
    assert own, "no diagnostics from the recorder"
    decode(Diagnostics, json.dumps(own[-1]).encode())
    assert own[-1]["counters"]["written/joint_state"] == count
    assert own[-1]["counters"]["written/custom/trace"] == count + 1
    assert own[-1]["counters"]["undecodable"] == 1 and own[-1]["missed"] == 0


# --- (d) not MCAP -----------------------------------------------------------------------------

def test_a_file_that_is_not_mcap_is_a_user_error_naming_it(tmp_path):
    for name, content in (("notes.mcap", b"this is a text file, not a recording\n"), ("empty.mcap", b""),
                          ("almost.mcap", b"\x89MCAP1\r\n" + bytes(100))):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(UserError, match=name):
            read_session(path)
    with pytest.raises(UserError, match="missing.mcap"):
        read_session(tmp_path / "missing.mcap")
    with pytest.raises(UserError, match=tmp_path.name):
        read_session(tmp_path)


def test_a_file_cut_anywhere_still_reads(tmp_path):
    """Truncation at every kind of boundary (inside the header, a chunk, the summary)."""
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=4096, flush_s=10.0)
    with SessionWriter(settings, "cut", attachments=[("config/a.toml", b"a = 1", "application/toml")]) as writer:
        for i in range(400):
            writer.add("leg/joint_state", encode(_joint_state(i, 1_000 + i)), 2_000 + i)
    data = writer.path.read_bytes()
    previous = 0
    for size in sorted({8, 20, 100, len(data) // 3, len(data) // 2, len(data) - 300, len(data) - 1}):
        cut = tmp_path / f"cut-{size}.mcap"
        cut.write_bytes(data[:size])
        session = read_session(cut)
        sequences = [e.sequence for e in session.topic("joint_state")]
        assert sequences == list(range(len(sequences)))
        assert len(sequences) >= previous
        previous = len(sequences)
    assert previous == 400  # cut inside the summary: every message is still there


def test_the_summary_names_the_messages_that_never_reached_the_recorder(tmp_path):
    """A realtime publisher drops rather than waits when its link's queue is full: the summary
    `fesloop run` prints says so, from the seq gaps the recorder counted, per topic."""
    from fesloop.analysis.summary import format_summary, session_summary

    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=64 * 1024, flush_s=1.0)
    with SessionWriter(settings, "gaps", session={"mode": "realtime", "rate_hz": "100"}) as writer:
        for seq in (0, 1, 2, 5, 6, 9):  # 3, 4, 7 and 8 lost on the way
            writer.add("leg/joint_state", encode(_joint_state(seq, 1_000 + seq)), 5_000 + seq)
        for seq in range(6):
            writer.add("leg/activation", encode(Activation(seq=seq, stamp_ns=2_000 + seq, tick=seq, controller="pid",
                                                           hip_flexor=0.0, hip_extensor=0.0, knee_flexor=0.0,
                                                           knee_extensor=0.1)), 6_000 + seq)
    summary = session_summary(read_session(writer.path))
    assert summary["missing_by_seq"] == {"joint_state": 4}  # the activations all came
    assert "  4 messages never reached the recorder (gaps in seq): joint_state 4" in format_summary(summary)
    # a recording without them says nothing of the kind
    with SessionWriter(settings, "whole", session={"mode": "realtime", "rate_hz": "100"}) as writer:
        for seq in range(3):
            writer.add("leg/joint_state", encode(_joint_state(seq, 1_000 + seq)), 5_000 + seq)
    whole = session_summary(read_session(writer.path))
    assert whole["missing_by_seq"] == {} and "never reached" not in format_summary(whole)


def test_counts_gaps_per_publisher_and_reads_stamps_cheaply_but_safely(tmp_path):
    settings = RecorderSettings(enabled=True, directory=tmp_path, chunk_size_bytes=64 * 1024, flush_s=1.0)
    period = PeriodStats(mean_us=1.0, p50_us=1.0, p99_us=1.0, max_us=1.0)
    with SessionWriter(settings, "counts") as writer:
        for seq in (0, 1, 2, 5, 6, 6, 7):  # 3 and 4 lost, 6 twice
            writer.add("leg/joint_state", encode(_joint_state(seq, 1_000 + seq)), 5_000 + seq)
        for seq in range(4):  # two nodes on one topic, each counting from 0: no gap
            for node in ("plant", "controller"):
                writer.add("leg/diagnostics", encode(Diagnostics(seq=seq, stamp_ns=9, node=node, period=period, late=0,
                                                                 missed=0, rejected=0, counters={})), 6_000)
        # the stamp prefix is read without parsing the rest: a broken tail is not the writer's count
        writer.add("leg/joint_state", b'{"seq":8,"stamp_ns":1008,"tick":', 5_008)
        # ... but nothing else passes as a stamp: whitespace, leading zeros, a nested seq
        writer.add("leg/activation", b'{"seq": 3, "stamp_ns": 44}', 7_000)
        writer.add("leg/activation", b'{"seq":03,"stamp_ns":44}', 7_001)
        writer.add("leg/activation", b'{"x":{"seq":9,"stamp_ns":45}}', 7_002)
        stats = writer.stats
    assert (stats["leg/joint_state"].missing, stats["leg/joint_state"].out_of_order) == (2, 1)
    assert (stats["leg/diagnostics"].missing, stats["leg/diagnostics"].out_of_order) == (0, 0)
    assert stats["leg/activation"].undecodable == 1 and stats["leg/activation"].unstamped == 1
    session = read_session(writer.path)
    assert [e.sequence for e in session.topic("joint_state")] == [0, 1, 2, 5, 6, 6, 7]
    assert session.undecodable["leg/joint_state"] == [(5_008, b'{"seq":8,"stamp_ns":1008,"tick":')]
    with open(writer.path, "rb") as f:
        broken = [m for _, c, m in make_reader(f).iter_messages() if m.log_time == 5_008]
    assert (broken[0].publish_time, broken[0].sequence) == (1008, 8)
    with open(writer.path, "rb") as f:
        stamps = [(m.publish_time, m.sequence) for _, c, m in make_reader(f).iter_messages()
                  if c.topic == "leg/activation" and m.log_time in (7_000, 7_002)]
    assert stamps == [(44, 3), (7_002, 0)]
    # none of them is an Activation: the reader keeps them apart, raw
    assert session.topic("activation") == [] and [t for t, _ in session.undecodable["leg/activation"]] == [
        7_000, 7_001, 7_002]
