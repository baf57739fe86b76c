"""The recorder node: every sample under ``<namespace>/**`` into the session's MCAP file.

    python -m fesloop.nodes.recorder --config SESSION.toml     (or: fesloop node recorder ...)

It subscribes to ``<namespace>/**`` and writes each sample, in arrival order, on the channel
``<namespace>/<topic>`` (`fesloop.nodes.recording.SessionWriter`: log_time = receive time, as
Zenoh stamped the sample on arrival; publish_time = the sender's stamp_ns, sequence = its seq). Liveliness tokens
(``<namespace>/@node/...``) are not samples and are never recorded. It publishes
``diagnostics`` once a second, which it records too: node "recorder"; ``missed`` = messages
that never arrived, from the senders' seq gaps; ``rejected`` = 0 (an undecodable payload is
recorded raw, never dropped); ``period`` = time between the loop's wake-ups (a stall shows as
``max_us``); ``counters``: ``written``, ``undecodable``, ``unstamped``, ``missing``,
``out_of_order`` in total and per topic (``written/joint_state``, ...), ``max_backlog`` (the
most samples found waiting at one look, at most `BATCH`), ``flushes`` and ``realtime_priority``
(the SCHED_FIFO priority it receives at, 0: normal; see Scheduling below). From the joint states,
the stimulation and the reference it also records the leg for Foxglove's 3D panel (`scene_taps`).

Scheduling, whatever it was started with (a SCHED_FIFO parent hands its policy down): it
receives at SCHED_FIFO ``realtime_priority`` - 1, where permitted (its Zenoh threads, so that
senders never wait for a recorder that fell behind), and writes under the normal scheduler (its
loop: decoding, compressing and writing a chunk take a CPU for milliseconds, which must never
be the loop's, nor count toward Linux's real-time throttling). In realtime that is one priority
below the loop's nodes, which preempt it; in lockstep, whose nodes run under the normal
scheduler, above them: a loop that keeps no deadline can wait, the recording must keep up with
it, and the receive threads only queue what arrives. What it receives waits in its channel
(`BATCH_CAPACITY` samples) until the writer gets a CPU.

Stopping (SIGINT/SIGTERM, or `stop` set by an in-process caller) loses nothing that reached
the recorder: it keeps receiving until the bus has been quiet for ``LINGER_QUIET_S`` (at most
``LINGER_MAX_S``) so that what other nodes sent on their way out (the stimulator's last zero
output, the final diagnostics) still arrives, writes everything that arrived, undeclares its
subscription, finishes the file and prints ``recording: <path>`` as the last line of its
standard output. It prints ``recording to: <path>`` as soon as the file exists, so that whoever
started it knows the file even if it is killed.

Before it opens the file it checks that the directory takes it (`check_recording_space`). A
write error during the session (disk full, I/O error) ends the recorder at once with exit
status `EXIT_WRITE_ERROR` and one line on standard error naming the file and the reason; the
file keeps every chunk written before the error (``fesloop recover`` makes it complete).
"""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
import threading
import time

from fesloop.errors import EXIT_USER_ERROR, UserError
from fesloop.nodes.bus import NodeBus
from fesloop.nodes.config import RecorderSettings, SessionConfig, load_session
from fesloop.nodes.lifecycle import freeze_startup_heap
from fesloop.nodes.recording import RecordingWriteError, SessionWriter, check_recording_space, estimated_size_bytes
from fesloop.nodes.scheduling import schedule_below_loop, use_normal_scheduler

__all__ = ["run_recorder", "Recorder", "NODE_NAME", "LINGER_QUIET_S", "LINGER_MAX_S", "DIAGNOSTICS_PERIOD_S",
           "DRAIN_PERIOD_S", "RECORDING_TO", "RECORDING_DONE", "EXIT_WRITE_ERROR"]

NODE_NAME = "recorder"
RECORDING_TO = "recording to: "  # the first line of standard output: the file, as soon as it exists
RECORDING_DONE = "recording: "  # the last line: the file, finished
EXIT_WRITE_ERROR = 1
DIAGNOSTICS_PERIOD_S = 1.0
LINGER_QUIET_S = 0.25  # after a stop request: keep receiving until nothing new arrived for this long
LINGER_MAX_S = 2.0  # ... but no longer than this
# The recorder takes what arrived this often, all at once, from Zenoh's own FIFO channel. Waking
# for every sample (a Python callback thread, the GIL, a queue, the loop) cost the recorder
# about 60 us of CPU per message, on a 2-core machine that the closed loop needs; a batch costs
# about 15 us a message and no wake-up. Receive times are Zenoh's arrival stamps, so the wait
# does not move them.
DRAIN_PERIOD_S = 0.005
BATCH = 1000  # samples written between two looks at the clock (flush, diagnostics, stop)


class Recorder:
    """The recorder's loop around a `SessionWriter` and a `NodeBus` (both opened by the caller;
    the bus reads ``**`` as a batched subscription).

    `service` writes what has arrived and does what is due (flush, diagnostics), then waits a
    moment if there was nothing more; `drain` writes everything that has arrived. Split from
    `run_recorder` so a test or a launcher can drive it.
    """

    def __init__(self, writer: SessionWriter, bus: NodeBus, taps: dict | None = None):
        self.writer = writer
        self.bus = bus
        # topic (relative) -> called with (topic, payload, receive_ns) after each sample of it is
        # written: the leg drawn for Foxglove (`scene_taps`)
        self.taps = taps or {}
        self.skipped = 0  # samples on liveliness keys, never recorded
        self.taken = 0  # samples taken from the bus
        self.max_backlog = 0  # the most samples found waiting at one look
        self._names: dict[str, str | None] = {}
        self._prefix = bus.namespace + "/"
        self._seq = 0
        self._next_diagnostics = time.monotonic() + DIAGNOSTICS_PERIOD_S
        self._periods: list[int] = []
        self._last_wake_ns = time.monotonic_ns()
        self.realtime_priority = 0  # what its Zenoh threads receive at (set by whoever scheduled them)

    def _name(self, topic: str) -> str | None:
        """The MCAP topic of a bus topic (relative to the namespace); None for liveliness keys."""
        if topic.startswith("@") or "/@" in topic:  # @-chunks are Zenoh's (liveliness, admin space)
            name = None
        else:
            name = self._prefix + topic
        self._names[topic] = name
        return name

    def write_available(self, limit: int = BATCH) -> int:
        """Write what has arrived, at most `limit` samples; returns the count taken."""
        batch = self.bus.drain(limit)
        if len(batch) > self.max_backlog:
            self.max_backlog = len(batch)
        names = self._names
        add = self.writer.add
        taps = self.taps
        for topic, payload, receive_ns in batch:
            name = names.get(topic, "")
            if name == "":
                name = self._name(topic)
            if name is None:
                self.skipped += 1
            else:
                add(name, payload, receive_ns)
                tap = taps.get(topic)
                if tap is not None:
                    tap(topic, payload, receive_ns)
        self.taken += len(batch)
        return len(batch)

    def service(self, wait_s: float = DRAIN_PERIOD_S) -> int:
        """Write what has arrived, flush and publish diagnostics when due, then, unless more is
        waiting, sleep at most `wait_s` (and never past a flush or diagnostics time). Returns
        the number of samples taken."""
        now_ns = time.monotonic_ns()
        self._periods.append(now_ns - self._last_wake_ns)
        self._last_wake_ns = now_ns
        taken = self.write_available()
        self.writer.poll()
        if time.monotonic() >= self._next_diagnostics:
            self.publish_diagnostics()
        if taken < BATCH:
            pause = min(wait_s, self.writer.seconds_to_flush, self._next_diagnostics - time.monotonic())
            if pause > 0:
                time.sleep(pause)
        return taken

    def publish_diagnostics(self) -> None:
        from fesloop.msgs.codec import encode
        from fesloop.msgs.types import Diagnostics, PeriodStats

        self._next_diagnostics = max(self._next_diagnostics + DIAGNOSTICS_PERIOD_S,
                                     time.monotonic() + 0.5 * DIAGNOSTICS_PERIOD_S)
        periods, self._periods = sorted(self._periods), []
        if periods:
            n = len(periods)
            stats = PeriodStats(mean_us=sum(periods) / n / 1e3, p50_us=periods[n // 2] / 1e3,
                                p99_us=periods[min(n - 1, (99 * n) // 100)] / 1e3, max_us=periods[-1] / 1e3)
        else:
            stats = PeriodStats(mean_us=0.0, p50_us=0.0, p99_us=0.0, max_us=0.0)
        kinds = ("written", "undecodable", "unstamped", "missing", "out_of_order")
        counters = dict.fromkeys(kinds, 0)
        cut = len(self._prefix)
        for topic, topic_stats in self.writer.stats.items():
            relative = topic[cut:]
            for key in kinds:
                value = getattr(topic_stats, key)
                counters[key] += value
                if value or key == "written":
                    counters[f"{key}/{relative}"] = value
        counters["max_backlog"] = self.max_backlog
        counters["realtime_priority"] = self.realtime_priority
        counters["flushes"] = self.writer.flushes
        message = Diagnostics(seq=self._seq, stamp_ns=time.time_ns(), node=NODE_NAME, period=stats, late=0,
                              missed=counters["missing"], rejected=0, counters=counters)
        self._seq += 1
        self.bus.put("diagnostics", encode(message))

    def drain(self) -> int:
        """Write everything that has arrived; returns the count taken."""
        total = 0
        while taken := self.write_available():
            total += taken
        return total


def run_recorder(config: SessionConfig, settings_override: RecorderSettings | None = None, *,
                 stop: threading.Event | None = None, out=None) -> int:
    """Record the session on the bus until SIGINT/SIGTERM (or `stop` is set); returns 0.

    settings_override: replaces ``config.recorder`` (directory, chunk size, flush period).
    Prints ``recording: <path>`` as the last line on `out` (default: standard output).
    """
    out = out if out is not None else sys.stdout
    settings = settings_override or config.recorder
    if not settings.enabled:
        print("recorder: disabled ([recorder] enabled = false); nothing recorded", file=out, flush=True)
        return 0
    stop = stop if stop is not None else threading.Event()
    return _record(config, settings, stop, out)


def _record(config: SessionConfig, settings: RecorderSettings, stop: threading.Event, out) -> int:
    check_recording_space(settings.directory, estimated_size_bytes(config.ticks))
    with SessionWriter.for_session(config, settings) as writer:
        print(f"{RECORDING_TO}{writer.path}", file=out, flush=True)
        bus = NodeBus(name=NODE_NAME, settings=config.zenoh, namespace=config.namespace, batched=("**",),
                      publishes=("diagnostics",))
        # built before the bus opens (its liveliness tells the plant to start): the subject file
        # and the leg model take the best part of a second to load, which the first joint state
        # would otherwise wait for
        taps = scene_taps(writer, config, out)
        previous = _install_signal_handlers(stop)
        # before our liveliness token tells the plant to start: a full collection takes 20-80 ms
        freeze_startup_heap()
        # receiving below the loop's nodes: set before the session opens, so that its threads
        # inherit it; then this thread, the writer, under the normal scheduler (see above)
        receive_priority = schedule_below_loop(config.realtime_priority)
        try:
            with bus:
                use_normal_scheduler()
                recorder = Recorder(writer, bus, taps)
                recorder.realtime_priority = receive_priority
                while not stop.is_set():
                    recorder.service()
                # Linger: what the other nodes sent on their way out is still arriving. Quiet
                # means nothing new arrived for LINGER_QUIET_S.
                deadline = time.monotonic() + LINGER_MAX_S
                quiet_until = time.monotonic() + LINGER_QUIET_S
                while (now := time.monotonic()) < min(deadline, quiet_until):
                    if recorder.service(min(DRAIN_PERIOD_S, min(deadline, quiet_until) - now)):
                        quiet_until = time.monotonic() + LINGER_QUIET_S
                recorder.publish_diagnostics()
                # Undeclaring the subscription drops what its channel still holds: take it all first.
                recorder.drain()
            path = writer.finish()
        except RecordingWriteError as error:
            writer.abort()
            print(f"recorder: error: {error}, after taking {writer.written} messages; the file keeps every chunk "
                  f"written before the error (`fesloop recover {writer.path}` makes it complete and indexed)",
                  file=sys.stderr, flush=True)
            return EXIT_WRITE_ERROR
        finally:
            _restore_signal_handlers(previous)
    stats = writer.stats
    total = sum(s.written for s in stats.values())
    undecodable = sum(s.undecodable for s in stats.values())
    missing = sum(s.missing for s in stats.values())
    print(f"recorder: {total} messages on {len(stats)} topics ({undecodable} undecodable, {missing} missing by seq)",
          file=out)
    print(f"{RECORDING_DONE}{path}", file=out, flush=True)
    return 0


def scene_taps(writer: SessionWriter, config: SessionConfig, out=None) -> dict:
    """The taps that also record the leg for Foxglove's 3D panel (`fesloop.nodes.scene`: the
    ``frames`` and ``scene`` topics, at most 30 Hz of receive time, stamped with the receive time
    of the joint state drawn). No taps if the plant's subject does not load."""
    from fesloop.nodes.scene import LegScene

    try:
        scene = LegScene(config.plant_subject())
    except UserError as error:
        print(f"recorder: no 3D scene recorded ({error})", file=out or sys.stdout, flush=True)
        return {}
    prefix = config.namespace + "/"

    def tap(topic, payload, receive_ns):
        for name, data in scene.take(topic, payload, receive_ns):
            writer.add(prefix + name, data, receive_ns)

    return dict.fromkeys(LegScene.INPUTS, tap)


def _install_signal_handlers(stop: threading.Event) -> dict:
    """SIGINT/SIGTERM set `stop` (only possible in the main thread); the loop sees it within
    DRAIN_PERIOD_S."""
    if threading.current_thread() is not threading.main_thread():
        return {}

    def request_stop(signum, frame):
        stop.set()

    return {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}


def _restore_signal_handlers(previous: dict) -> None:
    for sig, handler in previous.items():
        signal.signal(sig, handler)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m fesloop.nodes.recorder",
                                     description="Record every sample of a session to MCAP until SIGINT/SIGTERM.")
    parser.add_argument("--config", required=True, help="session config (TOML)")
    parser.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to connect to (repeatable); overrides [zenoh] connect")
    parser.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                        help="Zenoh endpoint to listen on (repeatable); overrides [zenoh] listen")
    args = parser.parse_args(argv)
    try:
        # The recorder needs no controller or stimulator: do not build them to check the file.
        config = load_session(args.config, check_parts=False)
        zenoh_settings = config.zenoh
        if args.connect is not None:
            zenoh_settings = dataclasses.replace(zenoh_settings, connect=tuple(args.connect))
        if args.listen is not None:
            zenoh_settings = dataclasses.replace(zenoh_settings, listen=tuple(args.listen))
        return run_recorder(dataclasses.replace(config, zenoh=zenoh_settings))
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_USER_ERROR


if __name__ == "__main__":
    sys.exit(main())
