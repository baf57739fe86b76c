"""The replayer: a recorded session back on Zenoh, at its recorded timing.

    fesloop replay FILE.mcap [--rate R|max] [--loop] [--start S] [--end S] [--topics a,b]
                             [--prefix replay/] [--listen EP | --connect EP] [--wait-for NODE]

Three steps, each usable alone:

- `load_recording(path)` reads every message of an MCAP session as it was recorded: channel
  topic (``leg/joint_state``), log time (ns since the epoch: when the recorder received it) and
  the raw payload bytes, sorted by log time (stable: file order for equal times). A file whose
  writer was killed is scanned up to its first incomplete record. A missing file or one that is
  not MCAP is a `UserError` naming it.
- `plan_replay(recording, ...)` picks the messages to send: those of the chosen ``topics``
  (relative to the session's namespace, ``joint_state``) whose log time lies in
  [first + start_s, first + end_s] (``first``: the recording's first message of any topic), and
  their offsets (ns) from the window's start. Each is published on ``prefix + topic``: with the
  default prefix ``replay/`` a message recorded on ``leg/joint_state`` goes to
  ``replay/leg/joint_state``, so replayed data never reaches a live session's nodes; prefix
  ``""`` feeds live nodes on purpose.
- `Replayer.run()` publishes them, payloads byte for byte, message i at ``t0 + offset_i / rate``
  on the monotonic clock: it sleeps until `SPIN_S` before the deadline, then busy-spins (Python's
  sleep alone overshoots by 0.1-1 ms, with stalls of several ms; spinning with ``sleep(0)``
  gave the CPU away and measured a p99 of 2-3 ms on a busy 2-CPU machine, a pure spin 0.03-1.2
  ms). The cost: up to `SPIN_S` of one CPU before each message. ``rate = inf`` sends as fast
  as possible. With ``loop`` it starts again after each pass (period: the window, ``end_s -
  start_s``, when given; else the last offset plus the median interval between messages) until
  stopped; the payloads repeat unchanged, so a live receiver sees the same ``seq`` again.

Timing error of a message: the monotonic time just before its ``put`` minus its deadline
(never negative: a message is never sent early). `ReplayStats` keeps p50, p99 and max.

Zenoh: the replayer is a node named ``replayer`` in the namespace ``prefix + namespace``
(``replay/leg``; its liveliness token is ``replay/leg/@node/replayer``), and ``wait_for`` names
nodes of that namespace it waits for before sending anything (a recorder started with
``namespace = "replay/leg"``). Publishers keep the session's priorities (the control topics
express, real-time priority) but not its DROP congestion control: a replay sends every message
of the recording, so a receiver that falls behind makes the next ones late (the timing error
says by how much), never lost. With DROP, a replay at the recorded rate beside a test suite on
two cores lost 3 of 500 joint states into a fresh recorder.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, NamedTuple

import numpy as np

from fesloop.errors import UserError
from fesloop.nodes.scene import FRAMES_TOPIC, SCENE_TOPIC

__all__ = ["Recorded", "Recording", "ReplayPlan", "ReplayStats", "Replayer", "load_recording", "plan_replay",
           "output_key", "normalise_prefix", "NODE_NAME", "SPIN_S", "DEFAULT_PREFIX"]

NODE_NAME = "replayer"
DEFAULT_PREFIX = "replay/"
SPIN_S = 0.002  # the last 2 ms before a deadline are spun, not slept
_SLEEP_SLICE_S = 0.05  # longest single sleep, so a stop request is seen within 50 ms
_LINGER_S = 0.3  # after the last put: let Zenoh's transmit queues empty before the session closes
CONTROL_TOPICS = ("joint_state", "activation", "stim", "estop", "reference")  # as `NodeBus.control_topics`


class Recorded(NamedTuple):
    """One recorded message: channel topic (as on the bus), log time (ns), raw payload."""

    topic: str
    log_time_ns: int
    payload: bytes


@dataclass
class Recording:
    """Every message of a recording in log-time order, and its session's namespace."""

    path: Path
    messages: list[Recorded]
    namespace: str = "leg"
    complete: bool = True  # False: the file ends inside a record (its writer was killed)

    @property
    def topics(self) -> list[str]:
        """Channel topics, in order of first appearance."""
        return list(dict.fromkeys(message.topic for message in self.messages))

    def relative(self, topic: str) -> str:
        """``leg/joint_state`` -> ``joint_state`` (a topic outside the namespace stays whole)."""
        prefix = self.namespace + "/"
        return topic[len(prefix):] if topic.startswith(prefix) else topic


def load_recording(path: str | os.PathLike) -> Recording:
    """Read the raw messages of an MCAP file; see the module docstring."""
    from mcap.records import Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    from fesloop.analysis.recording import open_recording

    path = Path(path)
    stream = open_recording(path)
    channels: dict[int, str] = {}
    messages: list[Recorded] = []
    namespace = "leg"
    complete = True
    with stream:
        try:
            for record in StreamReader(stream).records:
                if isinstance(record, Message):
                    messages.append(Recorded(channels.get(record.channel_id, f"channel{record.channel_id}"),
                                             record.log_time, record.data))
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Metadata) and record.name == "session":
                    namespace = record.metadata.get("namespace", namespace)
        except Exception:  # noqa: BLE001 - a killed writer's file ends inside a record: keep what came before
            complete = False
    if not messages:
        raise UserError(f"{path}: the recording holds no messages")
    messages.sort(key=lambda m: m.log_time_ns)  # stable: file (= arrival) order for equal times
    return Recording(path=path, messages=messages, namespace=namespace, complete=complete)


def normalise_prefix(prefix: str) -> str:
    """"replay" -> "replay/"; "" stays "" (publish on the recorded keys, into a live session).
    A prefix with Zenoh wildcards or reserved characters (* $ ? # @), a leading '/' or an empty
    chunk is a `UserError`."""
    if prefix == "":
        return ""
    stripped = prefix.rstrip("/")
    chunks = stripped.split("/") if stripped else []
    if (not chunks or prefix.startswith("/") or any(not c or c != c.strip() or any(x in c for x in "*$?#@")
                                                    for c in chunks)):
        raise UserError(f"--prefix {prefix!r}: expected key chunks separated by '/', e.g. 'replay/', without "
                        "* $ ? # @, a leading '/' or empty chunks (or '' for the recorded keys)")
    return stripped + "/"


def output_key(prefix: str, topic: str) -> str:
    """The key a message recorded on `topic` is published on: ``replay/`` + ``leg/stim``."""
    return normalise_prefix(prefix) + topic


@dataclass(frozen=True)
class ReplayPlan:
    """What one pass sends. offsets_ns: from the window start (recorded time, before the rate)."""

    recording: Recording
    messages: tuple[Recorded, ...]
    offsets_ns: np.ndarray  # int64, one per message, non-decreasing
    window_ns: int  # the loop period (recorded time)
    start_s: float
    end_s: float | None

    @property
    def span_s(self) -> float:
        """Recorded time from the window start to the last message (s)."""
        return float(self.offsets_ns[-1]) / 1e9 if len(self.offsets_ns) else 0.0


def plan_replay(recording: Recording, *, topics: Iterable[str] | None = None, start_s: float = 0.0,
                end_s: float | None = None) -> ReplayPlan:
    """Select the messages of `topics` (relative names, or full ones; None: all but the drawn
    scene, which a recorder of the replay draws again from the joint states) recorded in
    [first + start_s, first + end_s] (s from the recording's first message; end None: to the end)."""
    if not (math.isfinite(start_s) and start_s >= 0):
        raise UserError(f"--start {start_s!r}: expected a time >= 0 s from the first message")
    if end_s is not None and not (math.isfinite(end_s) and end_s > start_s):
        raise UserError(f"--end {end_s!r}: expected a time after --start ({start_s:g} s)")
    available = {recording.relative(topic): topic for topic in recording.topics}
    if topics is None:
        wanted = {full for relative, full in available.items() if relative not in (FRAMES_TOPIC, SCENE_TOPIC)}
    else:
        wanted = set()
        for name in topics:
            full = available.get(name) or (name if name in available.values() else None)
            if full is None:
                raise UserError(f"--topics {name!r}: not in {recording.path} "
                                f"(it has {', '.join(sorted(available)) or 'no topics'})")
            wanted.add(full)
    first = recording.messages[0].log_time_ns
    low = first + int(round(start_s * 1e9))
    high = first + int(round(end_s * 1e9)) if end_s is not None else None
    chosen = tuple(m for m in recording.messages
                   if m.topic in wanted and m.log_time_ns >= low and (high is None or m.log_time_ns <= high))
    if not chosen:
        raise UserError(f"{recording.path}: nothing to replay between {start_s:g} s and "
                        f"{'the end' if end_s is None else f'{end_s:g} s'} on the chosen topics")
    offsets = np.fromiter((m.log_time_ns - low for m in chosen), dtype=np.int64, count=len(chosen))
    if end_s is not None:
        window = high - low
    else:
        gaps = np.diff(offsets)
        positive = gaps[gaps > 0]
        window = int(offsets[-1] + (np.median(positive) if positive.size else 1_000_000))
    return ReplayPlan(recording=recording, messages=chosen, offsets_ns=offsets, window_ns=max(int(window), 1),
                      start_s=start_s, end_s=end_s)


@dataclass
class ReplayStats:
    """What a replay did. Timing errors in ns (send time minus deadline, one per message)."""

    sent: int = 0
    passes: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    errors_ns: list[int] = field(default_factory=list)
    wall_s: float = 0.0
    interrupted: bool = False

    def timing_us(self) -> dict[str, float | None]:
        """p50, p99, max and mean of the timing error (us); None when nothing was paced."""
        if not self.errors_ns:
            return {"p50": None, "p99": None, "max": None, "mean": None}
        values = np.asarray(self.errors_ns, dtype=float) / 1e3
        return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
                "max": float(values.max()), "mean": float(values.mean())}


class Replayer:
    """Publishes a `ReplayPlan` on an open Zenoh session.

    session: a `zenoh.Session` (e.g. ``NodeBus.session``); prefix: as `output_key`; rate: > 0
    (math.inf: as fast as possible); loop: repeat until `stop` is set; progress(text): called
    about every `progress_s` seconds of wall time between messages.
    """

    def __init__(self, plan: ReplayPlan, session, *, prefix: str = DEFAULT_PREFIX, rate: float = 1.0,
                 loop: bool = False, stop: threading.Event | None = None,
                 progress: Callable[[str], None] | None = None, progress_s: float = 1.0):
        if not (rate > 0):
            raise UserError(f"--rate {rate!r}: expected a factor > 0 or 'max'")
        self.plan = plan
        self.session = session
        self.prefix = normalise_prefix(prefix)
        self.rate = float(rate)
        self.loop = loop
        self.stop = stop if stop is not None else threading.Event()
        self.progress = progress
        self.progress_s = progress_s
        self.stats = ReplayStats()
        self._publishers: dict[str, object] = {}

    def _declare(self) -> list:
        import zenoh

        congestion = zenoh.CongestionControl.BLOCK  # every message (see the module docstring)
        publishers = []
        for message in self.plan.messages:
            publisher = self._publishers.get(message.topic)
            if publisher is None:
                key = self.prefix + message.topic
                relative = self.plan.recording.relative(message.topic)
                if relative in CONTROL_TOPICS:
                    publisher = self.session.declare_publisher(key, congestion_control=congestion,
                                                               priority=zenoh.Priority.REAL_TIME, express=True)
                else:
                    publisher = self.session.declare_publisher(key, congestion_control=congestion)
                self._publishers[message.topic] = publisher
            publishers.append(publisher)
        return publishers

    def run(self) -> ReplayStats:
        """Send the plan (once, or until stopped with `loop`); returns the statistics."""
        publishers = self._declare()
        try:
            self._play(publishers)
        finally:
            time.sleep(_LINGER_S)
            for publisher in self._publishers.values():
                publisher.undeclare()
            self._publishers.clear()
        return self.stats

    def _play(self, publishers: list) -> None:
        plan, stats, stop = self.plan, self.stats, self.stop
        paced = not math.isinf(self.rate)
        deadlines = [int(d) for d in (plan.offsets_ns / self.rate)] if paced else None
        period_ns = int(plan.window_ns / self.rate) if paced else 0
        payloads = [message.payload for message in plan.messages]
        relative = [plan.recording.relative(message.topic) for message in plan.messages]
        count = len(payloads)
        errors = stats.errors_ns
        clock = time.monotonic_ns
        started = clock()
        next_progress = started + int(self.progress_s * 1e9)
        t0 = started
        try:
            while True:
                for index in range(count):
                    if paced:
                        deadline = t0 + deadlines[index]
                        if not _wait_until(deadline, stop):
                            stats.interrupted = True
                            return
                        now = clock()
                        publishers[index].put(payloads[index])
                        errors.append(now - deadline)
                    else:
                        if stop.is_set():
                            stats.interrupted = True
                            return
                        publishers[index].put(payloads[index])
                    stats.sent += 1
                    stats.per_topic[relative[index]] = stats.per_topic.get(relative[index], 0) + 1
                    if self.progress is not None and clock() >= next_progress:
                        # print where it delays nothing: the next message is not due within the
                        # spin window (or the line is 2 s overdue)
                        slack = t0 + deadlines[index + 1] - clock() if paced and index + 1 < count else None
                        if slack is None or slack > SPIN_S * 1e9 or clock() >= next_progress + 2_000_000_000:
                            self.progress(self._progress_line(index + 1, clock() - started))
                            next_progress = clock() + int(self.progress_s * 1e9)
                stats.passes += 1
                if not self.loop:
                    return
                if stop.is_set():
                    stats.interrupted = True
                    return
                t0 += period_ns
        finally:
            stats.wall_s = (clock() - started) / 1e9

    def _progress_line(self, in_pass: int, elapsed_ns: int) -> str:
        total = len(self.plan.messages)
        pass_text = f" (pass {self.stats.passes + 1})" if self.loop else ""
        # ends in "(k/n)": fesloop.progress draws it as a bar on a terminal
        return f"{self.stats.sent} messages sent{pass_text} in {elapsed_ns / 1e9:.1f} s ({in_pass}/{total})"


def _wait_until(deadline_ns: int, stop: threading.Event) -> bool:
    """Sleep, then spin, until monotonic time `deadline_ns`; False if `stop` was set meanwhile.
    The spin never yields: this process has no Zenoh callbacks that would need the GIL."""
    spin_ns = int(SPIN_S * 1e9)
    clock = time.monotonic_ns
    while True:
        remaining = deadline_ns - clock()
        if remaining <= 0:
            return True
        if remaining > spin_ns:
            if stop.is_set():
                return False
            time.sleep(min(remaining - spin_ns, _SLEEP_SLICE_S * 1e9) / 1e9)
        # else: spin (no Zenoh callback in this process needs the GIL)
