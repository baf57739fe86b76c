"""How many messages per second the recorder writes with no loss, against baselines measured
in the same run.

    python benchmarks/bench_recorder.py [--seconds 3] [--rates 20000,30000,...] [--json]

Baseline: the raw mcap ``Writer.add_message`` of the same payloads (zstd chunks of the same
size, channels registered beforehand, times and sequence numbers precomputed): what writing
MCAP costs in Python before our layer.

1. SessionWriter alone: `SessionWriter.add` of the same payloads (finding the channel, reading
   seq and stamp_ns, counting gaps, the flush clock) then `finish`. The two run interleaved,
   round after round, so a busy machine slows both alike; best of the rounds. Then reading the
   file back: `read_session` against mcap's own ``iter_messages`` (no decoding) of the file.
2. End to end over Zenoh: a publisher process (its own Zenoh session with the nodes' settings,
   listening on loopback) sends JointState, Activation and Stimulation round robin; the
   recorder process (``python -m fesloop.nodes.recorder``) connects to it and is stopped with
   SIGTERM once the publisher is done; messages are counted by seq in the file.
   a. capacity: N messages as fast as the publisher can, CongestionControl.BLOCK (nothing can
      drop; the recorder's inbox absorbs what it cannot write yet): the rate at which all of
      them were in the file, from the first receive to the finish (less the final quiet wait).
   b. paced, CongestionControl.DROP like the control topics, at rising target rates: a rate is
      sustained if every seq of every topic is in the file exactly once and the recorder never
      fell behind by more than 0.25 s of messages (its inbox backlog, from its own diagnostics
      in the file). The steps stop at the first rate that is not sustained or that the
      publisher cannot reach.

The floor is 20,000 messages/s end to end. The figures depend on what else runs on the
machine (the load average is printed). Exit 0 (the verdict is printed).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

FLOOR = 20_000
TOPICS = ("joint_state", "activation", "stim")


def payload_templates() -> dict[str, bytes]:
    """Encoded messages of the three control topics with %d slots for seq, stamp_ns and tick."""
    from fesloop.msgs import Activation, Channel, Joint, JointState, Stimulation, encode

    ch = Channel(level=0.4321, pulse_width_us=250.0, current_ma=42.5, frequency_hz=40.0)
    marks = dict(seq=111_111_111_111, stamp_ns=222_222_222_222, tick=333_333_333_333)
    messages = {
        "joint_state": JointState(**marks, hip=Joint(angle=0.3141592653589793, velocity=-1.2345678),
                                  knee=Joint(angle=0.7853981633974483, velocity=0.25)),
        "activation": Activation(**marks, controller="pid", hip_flexor=0.123, hip_extensor=0.0, knee_flexor=0.05,
                                 knee_extensor=0.987, internals={"p": 0.1, "i": 0.02, "d": -0.003}),
        "stim": Stimulation(**marks, hip_flexor=ch, hip_extensor=ch, knee_flexor=ch, knee_extensor=ch,
                            limited=False),
    }
    templates = {}
    for topic, message in messages.items():
        text = encode(message).replace(b"%", b"%%")
        for value in marks.values():
            text = text.replace(str(value).encode(), b"%d", 1)
        templates[topic] = text
    return templates


# --- 1. the writer alone ----------------------------------------------------------------------

def make_messages(count: int) -> list[tuple[str, bytes, int, int, int]]:
    """(topic, payload, log_time, publish_time, seq), round robin over the topics."""
    templates = payload_templates()
    base = time.time_ns()
    out = []
    for i in range(count):
        topic = TOPICS[i % 3]
        seq = i // 3
        stamp = base + i * 20_000
        out.append((f"leg/{topic}", templates[topic] % (seq, stamp, seq), stamp + 100_000, stamp, seq))
    return out


def run_raw(messages, directory: Path, chunk_size: int) -> float:
    from mcap.writer import CompressionType, Writer

    from fesloop.nodes.recording import topic_schema

    path = directory / f"raw-{time.monotonic_ns()}.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        writer.start()
        channels = {}
        for topic in {m[0] for m in messages}:
            schema = topic_schema(topic)
            schema_id = writer.register_schema(schema.name, schema.encoding, schema.data)
            channels[topic] = writer.register_channel(topic, "json", schema_id)
        prepared = [(channels[t], log, data, pub, seq) for t, data, log, pub, seq in messages]
        add = writer.add_message
        start = time.perf_counter()
        for channel, log, data, pub, seq in prepared:
            add(channel, log, data, pub, seq)
        writer.finish()
        elapsed = time.perf_counter() - start
    path.unlink()
    return len(messages) / elapsed


def run_session_writer(messages, directory: Path, chunk_size: int) -> float:
    from fesloop.nodes.config import RecorderSettings
    from fesloop.nodes.recording import SessionWriter

    settings = RecorderSettings(enabled=True, directory=directory, chunk_size_bytes=chunk_size, flush_s=1.0)
    writer = SessionWriter(settings, "bench")
    add = writer.add
    start = time.perf_counter()
    for topic, data, log, _pub, _seq in messages:
        add(topic, data, log)
    writer.finish()
    elapsed = time.perf_counter() - start
    assert writer.written == len(messages) and not any(s.missing or s.undecodable for s in writer.stats.values())
    writer.path.unlink()
    return len(messages) / elapsed


def run_read(messages, directory: Path, chunk_size: int, rounds: int) -> tuple[float, float]:
    """Messages/s of read_session and of mcap's own iteration (no decoding) of one file."""
    from mcap.reader import make_reader

    from fesloop.analysis.recording import read_session
    from fesloop.nodes.config import RecorderSettings
    from fesloop.nodes.recording import SessionWriter

    settings = RecorderSettings(enabled=True, directory=directory, chunk_size_bytes=chunk_size, flush_s=1.0)
    with SessionWriter(settings, "bench-read") as writer:
        for topic, data, log, _pub, _seq in messages:
            writer.add(topic, data, log)
    ours, theirs = [], []
    for _ in range(rounds):
        start = time.perf_counter()
        assert len(read_session(writer.path)) == len(messages)
        ours.append(len(messages) / (time.perf_counter() - start))
        start = time.perf_counter()
        with open(writer.path, "rb") as stream:
            count = sum(1 for _ in make_reader(stream).iter_messages(log_time_order=False))
        theirs.append(count / (time.perf_counter() - start))
    writer.path.unlink()
    return max(ours), max(theirs)


# --- 2. end to end over Zenoh -----------------------------------------------------------------

PUBLISHER = r"""
import json, sys, time, zenoh
port, rate, seconds, templates = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), json.loads(sys.argv[4])
total = int(sys.argv[5])  # > 0: publish this many as fast as possible with BLOCK; else pace `rate` with DROP
templates = {topic: text.encode() for topic, text in templates.items()}
from fesloop.nodes.bus import ZenohSettings, zenoh_config  # the nodes' own Zenoh settings (queues, lease)
with zenoh.open(zenoh_config(ZenohSettings(listen=(f"tcp/127.0.0.1:{port}",)))) as session:
    deadline = time.monotonic() + 60
    while not any(r.ok is not None for r in session.liveliness().get("leg/@node/recorder", timeout=0.5)):
        if time.monotonic() > deadline:
            sys.exit("the recorder never appeared")
        time.sleep(0.05)
    time.sleep(0.2)
    order = list(templates)
    congestion = zenoh.CongestionControl.BLOCK if total > 0 else zenoh.CongestionControl.DROP
    pubs = [session.declare_publisher(f"leg/{t}", congestion_control=congestion) for t in order]
    puts = [p.put for p in pubs]
    temps = [templates[t] for t in order]
    sent = 0
    now_ns = time.time_ns
    t0 = time.perf_counter()
    if total > 0:
        while sent < total:
            k = sent % 3
            seq = sent // 3
            puts[k](temps[k] % (seq, now_ns(), seq))
            sent += 1
    total = total if total > 0 else int(rate * seconds)
    burst = max(1, int(rate * 0.002))
    while sent < total:
        due = min(total, int((time.perf_counter() - t0) * rate) + 1)
        if sent >= due:
            time.sleep(0.0005)  # ahead of the pace: leave the CPU to the recorder
            continue
        end = min(due, sent + burst)
        while sent < end:
            k = sent % 3
            seq = sent // 3
            puts[k](temps[k] % (seq, now_ns(), seq))
            sent += 1
    elapsed = time.perf_counter() - t0
    print(json.dumps({"count": sent, "seconds": elapsed, "topics": order}), flush=True)
    sys.stdin.read()  # stay connected until the recorder has stopped
    for p in pubs:
        p.undeclare()
"""


def run_end_to_end(rate: float, seconds: float, directory: Path, *, count: int = 0) -> dict:
    """One recorder session fed by one publisher process. count > 0: `count` messages as fast
    as possible with CongestionControl.BLOCK (nothing can drop: the capacity); else `rate`
    messages/s for `seconds` with DROP (the control topics' QoS)."""
    from fesloop.analysis.recording import read_session
    from fesloop.nodes.bus import free_port

    port = free_port()
    config = directory / f"e2e-{int(rate)}-{count}.toml"
    config.write_text(textwrap.dedent(f"""\
        name = "bench-{int(rate)}"
        rate_hz = 500
        mode = "realtime"
        model = "default"
        [recorder]
        directory = "{(directory / 'recordings').as_posix()}"
        [zenoh]
        connect = ["tcp/127.0.0.1:{port}"]
        """), encoding="utf-8")
    templates = {topic: text.decode() for topic, text in payload_templates().items()}
    publisher = subprocess.Popen([sys.executable, "-c", PUBLISHER, str(port), str(rate), str(seconds),
                                  json.dumps(templates), str(count)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 text=True)
    recorder = subprocess.Popen([sys.executable, "-m", "fesloop.nodes.recorder", "--config", str(config)],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = publisher.stdout.readline()
        if not line:
            raise RuntimeError(f"publisher failed (exit {publisher.wait()})")
        published = json.loads(line)
        recorder.send_signal(signal.SIGTERM)
        out, err = recorder.communicate(timeout=120)
        if recorder.returncode != 0:
            raise RuntimeError(f"recorder exit {recorder.returncode}: {err.strip()}")
        path = Path(out.strip().splitlines()[-1].removeprefix("recording: "))
    finally:
        if publisher.poll() is None:
            publisher.stdin.close()  # it undeclares and leaves
            try:
                publisher.wait(timeout=20)
            except subprocess.TimeoutExpired:
                pass
        for process in (recorder, publisher):
            if process.poll() is None:
                process.kill()
                process.wait()
    session = read_session(path)
    per_topic = published["count"] // 3
    received = 0
    exact = True
    first = last = None
    for topic in TOPICS:
        entries = session.topic(topic)
        expected = per_topic + (1 if TOPICS.index(topic) < published["count"] % 3 else 0)
        sequences = [e.data["seq"] for e in entries]
        exact &= sequences == list(range(expected))
        received += len(set(sequences))
        if entries:
            first = entries[0].log_time_ns if first is None else min(first, entries[0].log_time_ns)
            last = entries[-1].log_time_ns if last is None else max(last, entries[-1].log_time_ns)
    own = [e.data for e in session.topic("diagnostics") if e.data.get("node") == "recorder"]
    backlog = max((d["counters"].get("max_backlog", 0) for d in own), default=0)
    # all written: the file was finished LINGER_QUIET_S after the last sample was written
    from fesloop.nodes.recorder import LINGER_QUIET_S

    written_s = (int(session.metadata["session_end"]["end_time_ns"]) - first) / 1e9 - LINGER_QUIET_S
    path.unlink()
    publish_rate = published["count"] / published["seconds"]
    return {"target": rate, "published": published["count"], "publish_rate": publish_rate,
            "received": received, "lost": published["count"] - received, "exact": exact,
            "receive_rate": (received - 1) / ((last - first) / 1e9) if last and last > first else 0.0,
            "write_rate": received / written_s if written_s > 0 else 0.0,
            "max_backlog": backlog, "behind_s": backlog / max(rate, publish_rate),
            "sustained": exact and backlog <= 0.25 * max(rate, publish_rate)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="publishing time per end-to-end rate")
    parser.add_argument("--rates", default="20000,30000,40000,50000,70000,100000",
                        help="target rates (messages/s, all topics together), tried in order")
    parser.add_argument("--messages", type=int, default=60_000, help="messages per writer-alone round")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--capacity-messages", type=int, default=150_000,
                        help="messages of the unpaced (BLOCK) end-to-end run")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON too")
    args = parser.parse_args()
    chunk_size = 256 * 1024

    print(f"python {platform.python_version()} on {platform.machine()}, {os.cpu_count()} CPUs; "
          f"load average {os.getloadavg()[0]:.1f}")
    results: dict = {"floor": FLOOR}
    with tempfile.TemporaryDirectory(prefix="bench-recorder-") as tmp:
        directory = Path(tmp)
        messages = make_messages(args.messages)
        raw, ours = [], []
        for _ in range(args.rounds):
            raw.append(run_raw(messages, directory, chunk_size))
            ours.append(run_session_writer(messages, directory, chunk_size))
        baseline = max(raw)
        writer_rate = max(ours)
        results["baseline_raw_mcap_per_s"] = baseline
        results["session_writer_per_s"] = writer_rate
        print(f"\n1. writer alone, {args.messages} messages (JointState/Activation/Stimulation, "
              f"{sum(len(m[1]) for m in messages) / len(messages):.0f} B mean), best of {args.rounds} rounds")
        print(f"   baseline raw mcap Writer.add_message : {baseline:10,.0f} messages/s")
        print(f"   SessionWriter.add                    : {writer_rate:10,.0f} messages/s  "
              f"(ratio to baseline {writer_rate / baseline:.2f})")

        reading, iterating = run_read(messages, directory, chunk_size, args.rounds)
        results["read_session_per_s"] = reading
        results["baseline_mcap_iter_messages_per_s"] = iterating
        print(f"\n   reading it back, best of {args.rounds} rounds:")
        print(f"   baseline mcap make_reader().iter_messages: {iterating:10,.0f} messages/s")
        print(f"   read_session (+ JSON decoding, grouping)  : {reading:10,.0f} messages/s  "
              f"(ratio to baseline {reading / iterating:.2f}; a 60 s session at 500 Hz, 150k messages: "
              f"{150_000 / reading:.1f} s)")

        capacity = run_end_to_end(0.0, 0.0, directory, count=args.capacity_messages)
        results["end_to_end_capacity"] = capacity
        print("\n2. end to end: publisher process -> Zenoh (loopback) -> recorder process -> MCAP")
        print(f"   a. unpaced, {args.capacity_messages:,} messages as fast as the publisher can with BLOCK "
              f"(it then takes a CPU of its own):")
        print(f"      published {capacity['publish_rate']:,.0f}/s, all in the file at {capacity['write_rate']:,.0f}/s "
              f"({'every seq exactly once' if capacity['exact'] else 'NOT EXACT: ' + str(capacity['lost']) + ' lost'}"
              f"; ratio to baseline {capacity['write_rate'] / baseline:.2f}; "
              f"at most {capacity['max_backlog']:,} waiting)")
        print(f"   b. paced with DROP (the control topics' QoS), {args.seconds:g} s per rate:")
        print(f"   {'target/s':>9} {'published/s':>11} {'received/s':>10} {'lost':>6} {'behind':>7}  sustained")
        steps = []
        best = 0.0
        for rate in (float(r) for r in args.rates.split(",")):
            step = run_end_to_end(rate, args.seconds, directory)
            steps.append(step)
            print(f"   {rate:9,.0f} {step['publish_rate']:11,.0f} {step['receive_rate']:10,.0f} {step['lost']:6d} "
                  f"{step['behind_s'] * 1e3:5.0f}ms  {'yes' if step['sustained'] else 'NO'}")
            if not step["sustained"]:
                break
            best = max(best, step["publish_rate"])
            if step["publish_rate"] < 0.95 * rate:
                print("   (the publisher cannot go faster: the figure is a lower bound of the recorder's)")
                break
        results["end_to_end"] = steps
        results["end_to_end_sustained_per_s"] = best
    print(f"\n   sustained with no loss, paced with DROP: {best:,.0f} messages/s end to end "
          f"(ratio to the raw-writer baseline {best / baseline:.2f}); floor {FLOOR:,}/s "
          f"{'met' if best >= FLOOR else 'NOT MET'}")
    print(f"   load average now {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (others' work slows every figure)")
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
