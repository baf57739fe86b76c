"""One MCAP file per session: `SessionWriter` (pure: no Zenoh, no threads).

The file (DESIGN.md, "Recordings") is ``<directory>/YYYYmmdd-HHMMSS-<name>.mcap``; an existing
file is never overwritten (``-2``, ``-3``, ... is added). Inside:

- one channel per topic, named as on the bus (``leg/joint_state``), message encoding ``json``
  and a ``jsonschema`` schema from `fesloop.msgs` when the topic is a known one (Foxglove opens
  the file as is); other topics get a schemaless ``json`` channel;
- every message with ``log_time`` = receive time (ns since the epoch, ``time.time_ns``),
  ``publish_time`` = the sender's ``stamp_ns`` and ``sequence`` = the sender's ``seq`` (MCAP
  stores it as uint32: taken modulo 2**32; the payload keeps the full value). A payload that is
  not a JSON object is still recorded, raw, on its topic's channel, with publish_time =
  log_time and sequence 0, and counted (``undecodable``). On the busy single-publisher topics
  only the ``{"seq":N,"stamp_ns":M`` prefix that `fesloop.msgs` writes is read, not the whole
  JSON (see `SessionWriter.add`);
- a metadata record ``session`` (fesloop version, config name and path, mode, rate, duration,
  namespace, start time), and the session config file and the subject model files as
  attachments (``config/<file>``, ``subject/<file>``), all written first so that a crashed
  session still has them; a metadata record ``session_end`` (counts) when finished cleanly;
- zstd chunks of at most ``chunk_size_bytes`` (uncompressed), and `Writer.flush` (finish the
  chunk in progress) at least every ``flush_s`` seconds while messages arrive: a writer that is
  killed loses at most the last ``flush_s`` of messages (the file then has no summary;
  `fesloop.analysis.recording.read_session` recovers every complete chunk by a linear scan,
  and ``fesloop recover`` rewrites it as a complete, indexed file).
  Data reaches the operating system at each flush; it is not fsync'ed (a killed process loses
  nothing the kernel has; a power cut may).

Before a session, `check_recording_space` says, in one line, why a directory cannot take the
recording (cannot be made, not writable, too little free space for the session's estimated
size). A write error during the session (ENOSPC, EIO, a file size limit) surfaces from `add`,
`flush` or `poll` as `RecordingWriteError`; `abort` then closes the file as it is: every
chunk completed before the error stays readable.

The writer checks the flush clock on every `add`; a caller whose messages may stop (the
recorder node) calls `poll` from its loop so the last chunk does not wait for the next message.
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterable, Mapping

from mcap.writer import CompressionType, Writer

from fesloop.errors import UserError

if TYPE_CHECKING:  # config.py imports the Zenoh bus; this module stays importable without it
    from fesloop.nodes.config import RecorderSettings, SessionConfig

__all__ = ["SessionWriter", "TopicSchema", "TopicStats", "topic_schema", "recording_path",
           "SEQUENCE_MODULUS", "RecordingWriteError", "check_recording_space", "estimated_size_bytes"]

SEQUENCE_MODULUS = 2**32  # MCAP's Message.sequence is a uint32
_UINT64 = 2**64
# What a tick costs on disk: measured 1.4 kB uncompressed and 0.35 kB in zstd chunks (a 100 Hz
# PID session: joint state, reference, activation, stimulation); 1 kB keeps a margin for
# signals that compress worse, for the 1 Hz diagnostics and statuses, and for short chunks.
BYTES_PER_TICK = 1024
FIXED_BYTES = 1 << 20  # attachments, schemas, summary: a few tens of kB; 1 MiB to spare


class RecordingWriteError(Exception):
    """Writing the recording failed (disk full, I/O error, file size limit): str() is one line
    naming the file and the operating system's reason."""

    def __init__(self, path: Path, error: OSError):
        self.path = path
        self.errno = error.errno
        reason = error.strerror or (errno.errorcode.get(error.errno) if error.errno else None) or str(error)
        super().__init__(f"{path}: cannot write the recording ({reason})")


def estimated_size_bytes(ticks: int) -> int:
    """About how many bytes a session of `ticks` ticks records (an upper estimate)."""
    return FIXED_BYTES + BYTES_PER_TICK * max(0, int(ticks))


def check_recording_space(directory: Path, needed_bytes: int) -> None:
    """Raise a one-line UserError unless `directory` (made if missing) takes a new file and has
    `needed_bytes` free. A probe file is created, written, synced and removed: permission bits
    do not tell root (or a read-only mount, or a full disk) the truth."""
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise UserError(f"{directory}: cannot make the recordings directory ({error.strerror or error})") from None
    probe = None
    try:
        descriptor, probe = tempfile.mkstemp(prefix=".fesloop-probe-", dir=directory)
        try:
            os.write(descriptor, b"\0" * 4096)
            os.fsync(descriptor)
        finally:
            os.close(descriptor)
    except OSError as error:
        raise UserError(f"{directory}: cannot write a recording there ({error.strerror or error})") from None
    finally:
        if probe is not None:
            try:
                os.unlink(probe)
            except OSError:
                pass
    stats = os.statvfs(directory)
    free = stats.f_bavail * stats.f_frsize
    if free < needed_bytes:
        raise UserError(f"{directory}: {_megabytes(free)} free, the recording needs about {_megabytes(needed_bytes)} "
                        "(free some space, or set [recorder] directory elsewhere)")


def _megabytes(count: int) -> str:
    return f"{count / 1e6:.1f} MB"


@dataclass(frozen=True)
class TopicSchema:
    """What a channel's schema record holds: the message type's name and its JSON Schema.

    single_publisher: the message type has no ``node`` or ``source`` field, so one publisher's
    ``seq`` counts the topic (the writer then reads only the payload's stamp prefix)."""

    name: str
    data: bytes  # the JSON Schema, UTF-8 JSON text
    encoding: str = "jsonschema"
    single_publisher: bool = False


def topic_schema(topic: str, namespace: str = "leg") -> TopicSchema | None:
    """The schema of a topic (as on the bus, e.g. "leg/joint_state") from `fesloop.msgs` (or
    Foxglove's, for the scene topics of `fesloop.nodes.scene`), or None for a topic that carries
    no known message type."""
    from fesloop.msgs.schema import SCHEMA_ENCODING, schema_bytes, schema_name
    from fesloop.msgs.topics import message_type
    from fesloop.nodes.scene import foxglove_schema

    foxglove = foxglove_schema(topic.removeprefix(namespace + "/")) if topic.startswith(namespace + "/") else None
    if foxglove is not None:  # the leg in Foxglove's 3D panel (fesloop.nodes.scene): Foxglove's own schemas
        return TopicSchema(*foxglove, SCHEMA_ENCODING, single_publisher=True)
    try:
        cls = message_type(topic, namespace)
    except (KeyError, ValueError):
        return None
    fields = set(cls.__struct_fields__)
    return TopicSchema(schema_name(cls), schema_bytes(cls), SCHEMA_ENCODING,
                       single_publisher=not fields & {"node", "source"})


@dataclass
class TopicStats:
    """Counts for one topic since the file was opened.

    written: messages recorded; undecodable: payloads that were not a JSON object (recorded
    raw); unstamped: JSON objects without a valid ``seq`` or ``stamp_ns`` (recorded, with
    publish_time = log_time); missing: messages that never arrived, from the gaps in ``seq``
    (counted per publisher: per value of the payload's ``node`` or else ``source`` field);
    out_of_order: messages whose ``seq`` was not above the last one of their publisher (a
    duplicate, a reordering or a publisher restart).
    """

    written: int = 0
    undecodable: int = 0
    unstamped: int = 0
    missing: int = 0
    out_of_order: int = 0


# How fesloop.msgs encodes every message: compact JSON, fields in definition order, seq and
# stamp_ns first. Anchored at the start, so both are keys of the top-level object.
_STAMP_PREFIX = re.compile(rb'\{"seq":(0|[1-9][0-9]{0,18}),"stamp_ns":(0|[1-9][0-9]{0,18})[,}]').match
_scan_once = json.JSONDecoder().scan_once  # the C scanner: no encoding sniffing, no whitespace regex


def parse_json(payload: bytes):
    """The JSON value of `payload`, or None if it is not UTF-8 JSON (a JSON null is None too;
    either way it is not the object a message is)."""
    try:
        text = payload.decode("utf-8")
        value, end = _scan_once(text, 0)
        if end == len(text):
            return value
    except (StopIteration, ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        pass
    try:  # whitespace around the value, or not JSON at all
        return json.loads(payload)
    except (ValueError, RecursionError):
        return None


_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]+")


def recording_path(directory: Path, name: str, start_ns: int) -> Path:
    """``directory/YYYYmmdd-HHMMSS-<name>.mcap`` (local time), before de-duplication."""
    safe = _SAFE_NAME.sub("_", name).strip("._") or "session"
    stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(start_ns / 1e9))
    return Path(directory) / f"{stamp}-{safe}.mcap"


def _open_new(path: Path):
    """Create `path` (or path-2, path-3, ... if it exists) exclusively; never overwrite."""
    candidate = path
    for index in range(2, 10_000):
        try:
            return candidate, open(candidate, "xb")
        except FileExistsError:
            candidate = path.with_name(f"{path.stem}-{index}{path.suffix}")
    raise UserError(f"{path}: too many recordings with this name in {path.parent}")


class _Channel:
    __slots__ = ("id", "stats", "last_seq", "prefix_only")

    def __init__(self, channel_id: int):
        self.id = channel_id
        self.stats = TopicStats()
        self.last_seq: dict = {}  # publisher (None, or its node/source field) -> last seq
        self.prefix_only = False


class SessionWriter:
    """Write one session to a new MCAP file. Use as a context manager, or call `finish`.

    settings: the session's `RecorderSettings` (directory, chunk_size_bytes, flush_s; the
    ``enabled`` flag is the caller's business). name: the session name, in the file name.
    namespace: the topic prefix (``<namespace>/joint_state`` gets the JointState schema).
    session: extra string values for the ``session`` metadata record. attachments: (name,
    bytes, media type) written as MCAP attachments. schemas: (topic, namespace) ->
    `TopicSchema` or None (default: `topic_schema`, from the `fesloop.msgs` topic registry).
    """

    def __init__(self, settings: "RecorderSettings", name: str, *, namespace: str = "leg",
                 session: Mapping[str, str] | None = None,
                 attachments: Iterable[tuple[str, bytes, str]] = (),
                 schemas: Callable[[str, str], TopicSchema | None] = topic_schema):
        if settings.flush_s <= 0 or not math.isfinite(settings.flush_s):
            raise ValueError(f"flush_s must be a positive number of seconds, got {settings.flush_s!r}")
        from fesloop import __version__

        self.name = name
        self.namespace = namespace
        self.start_ns = time.time_ns()
        self._schemas = schemas
        self._flush_period_ns = int(settings.flush_s * 1e9)
        directory = Path(settings.directory)
        try:
            directory.mkdir(parents=True, exist_ok=True)
            self.path, self._stream = _open_new(recording_path(directory, name, self.start_ns))
        except OSError as error:
            raise UserError(f"{directory}: cannot create the recording there ({error.strerror or error})") from None
        self._writer = Writer(self._stream, chunk_size=int(settings.chunk_size_bytes),
                              compression=CompressionType.ZSTD)
        self._channels: dict[str, _Channel] = {}
        self._schema_ids: dict[str, int] = {}
        self._finished = False
        self.flushes = 0
        try:
            self._writer.start(profile="", library=f"fesloop {__version__}")
            start_iso = time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(self.start_ns / 1e9))
            record = {"fesloop_version": __version__, "config_name": name, "namespace": namespace,
                      "start_time_ns": str(self.start_ns), "start_time": start_iso}
            record.update({key: str(value) for key, value in (session or {}).items()})
            self._writer.add_metadata("session", record)
            for attachment_name, data, media_type in attachments:
                self._writer.add_attachment(create_time=self.start_ns, log_time=self.start_ns,
                                            name=attachment_name, media_type=media_type, data=bytes(data))
            self._writer.flush()
        except OSError as error:  # a disk that filled between the check and now
            self._close_stream()
            raise UserError(str(RecordingWriteError(self.path, error))) from None
        except BaseException:
            self._close_stream()
            raise
        self._flush_due_ns = time.monotonic_ns() + self._flush_period_ns

    @classmethod
    def for_session(cls, config: "SessionConfig", settings: "RecorderSettings | None" = None) -> "SessionWriter":
        """A writer for a loaded session config: metadata from it, the config file and the
        subject model files attached. settings: replaces ``config.recorder``."""
        session = {"config_path": str(config.path), "mode": config.mode,
                   "rate_hz": f"{config.rate_hz:g}", "duration_s": f"{config.duration_s:g}",
                   "model": str(config.model), "plant_model": str(config.plant.model)}
        attachments = [(f"config/{config.path.name}", config.text.encode("utf-8"), "application/toml")]
        used = {attachments[0][0]}
        for path in config.subject_files():
            try:
                data = Path(path).read_bytes()
            except OSError as error:
                print(f"recorder: {path}: subject file not attached ({error.strerror or error})", file=sys.stderr)
                continue
            attachment_name, index = f"subject/{Path(path).name}", 2
            while attachment_name in used:
                attachment_name, index = f"subject/{Path(path).stem}-{index}{Path(path).suffix}", index + 1
            used.add(attachment_name)
            attachments.append((attachment_name, data, "application/toml"))
        return cls(settings or config.recorder, config.name, namespace=config.namespace, session=session,
                   attachments=attachments)

    # --- writing ----------------------------------------------------------------------------

    def add(self, topic: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None,
            sequence: int | None = None) -> None:
        """Record one message on `topic` (as on the bus, e.g. "leg/joint_state").

        log_time_ns: when it was received (``time.time_ns``). publish_time_ns and sequence
        default to the payload's ``stamp_ns`` and ``seq``; a payload that is not a JSON object
        is recorded as is with publish_time = log_time and counted.

        Reading seq and stamp_ns: on the topics of single-publisher message types (joint_state,
        activation, stim, ...) a payload as `fesloop.msgs` encodes it starts with
        ``{"seq":N,"stamp_ns":M`` and only that prefix is read (about 5x cheaper than parsing
        the whole JSON; the reader parses everything and sets aside what is not JSON). Any
        other payload, and every payload on other topics (diagnostics and estop, which many
        nodes publish and whose ``node``/``source`` field tells the publishers apart for the
        gap count, and topics without a schema), is parsed in full.
        """
        if self._finished:
            raise ValueError(f"{self.path}: the recording is finished")
        channel = self._channels.get(topic)
        if channel is None:
            channel = self._open_channel(topic)
        if type(payload) is not bytes:
            payload = bytes(payload)
        stats = channel.stats
        seq = stamp = source = None
        prefix = _STAMP_PREFIX(payload) if channel.prefix_only else None
        if prefix is not None:
            seq, stamp = int(prefix[1]), int(prefix[2])
        else:
            message = parse_json(payload)
            if type(message) is dict:
                seq, stamp = message.get("seq"), message.get("stamp_ns")
                if type(seq) is not int or seq < 0:
                    seq = None
                if type(stamp) is not int or not 0 <= stamp < _UINT64:
                    stamp = None
                if seq is None or stamp is None:
                    stats.unstamped += 1
                source = message.get("node", message.get("source"))
                if type(source) is not str:
                    source = None
            else:
                stats.undecodable += 1
        if seq is not None:
            last = channel.last_seq.get(source)
            if last is not None:
                if seq > last + 1:
                    stats.missing += seq - last - 1
                elif seq <= last:
                    stats.out_of_order += 1
            channel.last_seq[source] = seq
            if sequence is None:
                sequence = seq
        if publish_time_ns is None:
            publish_time_ns = log_time_ns if stamp is None else stamp
        try:
            self._writer.add_message(channel.id, log_time_ns, payload, publish_time_ns,
                                     0 if sequence is None else sequence % SEQUENCE_MODULUS)
        except OSError as error:  # a full chunk went to the disk and failed
            raise RecordingWriteError(self.path, error) from error
        stats.written += 1
        if time.monotonic_ns() >= self._flush_due_ns:
            self.flush()

    def _open_channel(self, topic: str) -> _Channel:
        schema = self._schemas(topic, self.namespace)
        try:  # a schema or channel record can complete a chunk, which goes to the disk
            if schema is None:
                schema_id = 0
            else:
                schema_id = self._schema_ids.get(schema.name)
                if schema_id is None:
                    schema_id = self._writer.register_schema(schema.name, schema.encoding, schema.data)
                    self._schema_ids[schema.name] = schema_id
            channel = _Channel(self._writer.register_channel(topic, "json", schema_id))
        except OSError as error:
            raise RecordingWriteError(self.path, error) from error
        channel.prefix_only = schema is not None and schema.single_publisher
        self._channels[topic] = channel
        return channel

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the operating system."""
        try:
            self._writer.flush()
        except OSError as error:
            raise RecordingWriteError(self.path, error) from error
        self.flushes += 1
        self._flush_due_ns = time.monotonic_ns() + self._flush_period_ns

    def poll(self) -> bool:
        """Flush if ``flush_s`` has passed since the last flush; True if it did."""
        if not self._finished and time.monotonic_ns() >= self._flush_due_ns:
            self.flush()
            return True
        return False

    @property
    def seconds_to_flush(self) -> float:
        return max(0.0, (self._flush_due_ns - time.monotonic_ns()) / 1e9)

    # --- counts -----------------------------------------------------------------------------

    @property
    def stats(self) -> dict[str, TopicStats]:
        """Counts per topic (as on the bus), in the order the topics first appeared."""
        return {topic: channel.stats for topic, channel in self._channels.items()}

    @property
    def written(self) -> int:
        return sum(channel.stats.written for channel in self._channels.values())

    @property
    def finished(self) -> bool:
        return self._finished

    # --- end --------------------------------------------------------------------------------

    def finish(self) -> Path:
        """Write the ``session_end`` record and the summary and close the file (idempotent)."""
        if self._finished:
            return self.path
        self._finished = True
        try:
            end_ns = time.time_ns()
            totals = {name: sum(getattr(s.stats, name) for s in self._channels.values())
                      for name in ("written", "undecodable", "unstamped", "missing", "out_of_order")}
            record = {"end_time_ns": str(end_ns), "duration_s": f"{(end_ns - self.start_ns) / 1e9:.3f}"}
            record.update({name: str(value) for name, value in totals.items()})
            record["topics"] = json.dumps({topic: vars(c.stats) for topic, c in self._channels.items()},
                                          separators=(",", ":"))
            self._writer.add_metadata("session_end", record)
            self._writer.finish()
        except OSError as error:
            raise RecordingWriteError(self.path, error) from error
        finally:
            self._close_stream()
        return self.path

    def abort(self) -> Path:
        """Close the file as it is, without the summary (after a `RecordingWriteError`): what
        the writer still holds is given up, every chunk already written stays readable."""
        self._finished = True
        self._close_stream()
        return self.path

    def _close_stream(self) -> None:
        try:
            self._stream.close()
        except OSError:  # the buffered tail could not be written either: the fd is closed anyway
            pass

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if isinstance(value, RecordingWriteError):
            self.abort()  # writing more would fail the same way and hide the first error
        else:
            self.finish()

    def __repr__(self) -> str:
        state = "finished" if self._finished else "open"
        return f"SessionWriter({str(self.path)!r}, {self.written} messages, {state})"
