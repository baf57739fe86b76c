"""Read a session recording (MCAP, as written by `fesloop.nodes.recording.SessionWriter`).

    session = read_session("recordings/20250101-120000-demo.mcap")
    for log_time_ns, publish_time_ns, sequence, message in session.topic("joint_state"):
        ...message["knee"]["angle"]...                     # rad

`read_session` returns every message of every topic, in file order (= receive order: the
recorder writes in arrival order, so log_time never goes back within a topic except across
clock steps), each as an `Entry` (log_time_ns, publish_time_ns, sequence, data): log_time =
when the recorder received it, publish_time = the sender's ``stamp_ns``, sequence = the
sender's ``seq`` modulo 2**32 (``data["seq"]`` has the full value), data = the decoded JSON
object. Payloads that are not a valid message of their topic (not JSON, or not its message
type: a damaged file, a stranger on the bus) are kept apart, raw, in `Session.undecodable`.

A file with a summary (finished cleanly) is read through it (``make_reader``). A file without
one (its writer was killed) is scanned linearly (``NonSeekingReader``): every complete chunk
is recovered, the scan stops at the first incomplete record, and `Session.complete` is False
with the reason in `Session.problem`. A file that is not MCAP at all is a `UserError` naming it.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
from mcap.reader import NonSeekingReader, make_reader
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Attachment, Metadata

from fesloop.errors import UserError
from fesloop.msgs.topics import TOPICS
from fesloop.nodes.recording import parse_json
from fesloop.progress import step

__all__ = ["Entry", "Session", "read_session", "open_recording", "MCAP_MAGIC"]

MCAP_MAGIC = b"\x89MCAP0\r\n"


class Entry(NamedTuple):
    """One recorded message. Times in ns since the epoch."""

    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: dict[str, Any]


@dataclass
class Session:
    """Everything in one recording.

    messages: topic (as on the bus, "leg/joint_state") -> entries in file order.
    schemas: topic -> (schema name, decoded JSON Schema), or None for a schemaless channel.
    metadata: record name ("session", "session_end") -> its string values.
    attachments: name ("config/demo.toml", "subject/default.toml") -> bytes.
    undecodable: topic -> [(log_time_ns, raw payload)] for payloads that were not JSON objects.
    complete: the file was finished cleanly (it has a summary); problem: why a linear scan
    stopped before the end of the file (None if it reached the end).
    """

    path: Path
    messages: dict[str, list[Entry]] = field(default_factory=dict)
    schemas: dict[str, tuple[str, Any] | None] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    undecodable: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    complete: bool = True
    problem: str | None = None

    @property
    def info(self) -> dict[str, str]:
        """The ``session`` metadata record (fesloop version, config name, mode, rate, ...)."""
        return self.metadata.get("session", {})

    @property
    def namespace(self) -> str:
        return self.info.get("namespace", "leg")

    @property
    def topics(self) -> list[str]:
        return list(self.messages)

    def topic(self, name: str) -> list[Entry]:
        """Entries of a topic, by its full name ("leg/joint_state") or relative to the
        session's namespace ("joint_state"); [] if the recording has none."""
        if name in self.messages:
            return self.messages[name]
        return self.messages.get(f"{self.namespace}/{name}", [])

    def __len__(self) -> int:
        return sum(len(entries) for entries in self.messages.values())

    def __repr__(self) -> str:
        state = "complete" if self.complete else f"incomplete: {self.problem or 'no summary'}"
        return f"Session({str(self.path)!r}, {len(self)} messages on {len(self.messages)} topics, {state})"


def open_recording(path: Path):
    """The file at `path` opened for reading, positioned at 0, after checking that it is MCAP;
    a UserError naming it otherwise."""
    try:
        stream = open(path, "rb")
    except FileNotFoundError:
        raise UserError(f"{path}: no such recording") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a directory, not an MCAP recording") from None
    except OSError as error:
        raise UserError(f"{path}: cannot read ({error.strerror or error})") from None
    start = stream.read(len(MCAP_MAGIC))
    if start != MCAP_MAGIC:
        stream.close()
        if not start:
            raise UserError(f"{path}: is empty (0 bytes), not an MCAP file")
        raise UserError(f"{path}: not an MCAP file (it does not start with the MCAP magic bytes)")
    stream.seek(0)
    return stream


def read_session(path: str | os.PathLike) -> Session:
    """Read a whole recording; see the module docstring."""
    path = Path(path)
    with open_recording(path) as stream:
        session = Session(path=path)
        has_footer = _has_footer(stream)
        stream.seek(0)
        if has_footer and _read_indexed(stream, session):
            return session
        session.complete = False
        _read_linear(stream, session)
    return session


def _has_footer(stream) -> bool:
    """True if the file ends with the MCAP magic (a writer that finished); a killed writer's
    file ends in the middle of its data."""
    try:
        stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
    except OSError:
        return False
    return stream.read(len(MCAP_MAGIC)) == MCAP_MAGIC


_TOPIC_TYPES = {name: cls for cls, name in TOPICS.items()}  # "joint_state" -> JointState


class _Sinks:
    """Per-channel append targets, set up at the first message of each channel."""

    def __init__(self, session: Session):
        self.session = session
        self.by_channel: dict[int, tuple[list, str]] = {}

    def open(self, schema, channel) -> tuple[list, str]:
        session = self.session
        topic = channel.topic
        entries = session.messages.setdefault(topic, [])
        if topic not in session.schemas:
            decoded = None
            if schema is not None and schema.encoding == "jsonschema":
                try:
                    decoded = (schema.name, json.loads(schema.data))
                except (ValueError, RecursionError):
                    decoded = (schema.name, None)
            elif schema is not None:
                decoded = (schema.name, None)
            session.schemas[topic] = decoded
        # a payload that is not a valid message of its topic (a damaged file, a stranger on the
        # bus) is kept apart: every reader of `messages` may then rely on the message's fields
        kind = _TOPIC_TYPES.get(topic.split("/", 1)[-1])
        sink = (entries, topic, None if kind is None else msgspec.json.Decoder(kind, strict=True).decode)
        self.by_channel[channel.id] = sink
        return sink


def _collect(messages, session: Session) -> None:
    """The hot loop: ~150k messages for a 60 s session at 500 Hz."""
    sinks = _Sinks(session)
    by_channel = sinks.by_channel
    parse = parse_json
    undecodable = session.undecodable
    for count, (schema, channel, message) in enumerate(messages):
        if not count & 0x3FFF:  # every 16k messages: a long session's reading shows progress
            step("reading the recording: messages", done=count)
        sink = by_channel.get(message.channel_id)
        if sink is None:
            sink = sinks.open(schema, channel)
        data = message.data
        decoded = parse(data)
        if type(decoded) is dict and (sink[2] is None or _valid(sink[2], data)):
            sink[0].append(Entry(message.log_time, message.publish_time, message.sequence, decoded))
        else:
            undecodable.setdefault(sink[1], []).append((message.log_time, data))


def _valid(check, data: bytes) -> bool:
    """True if `data` is a valid message of the type `check` decodes (about 1 us)."""
    try:
        check(data)
    except (msgspec.DecodeError, UnicodeDecodeError, RecursionError):
        return False
    return True


def _read_indexed(stream, session: Session) -> bool:
    """Read through the summary; False (nothing kept) if the file has none or it is unusable."""
    try:
        reader = make_reader(stream)
        summary = reader.get_summary()
        if summary is None:
            return False
        _collect(reader.iter_messages(log_time_order=False), session)
        session.metadata.update({m.name: dict(m.metadata) for m in reader.iter_metadata()})
        session.attachments.update({a.name: a.data for a in reader.iter_attachments()})
    except Exception:  # a damaged summary: start again with the linear scan
        session.messages.clear()
        session.schemas.clear()
        session.metadata.clear()
        session.attachments.clear()
        session.undecodable.clear()
        stream.seek(0)
        return False
    return True


def _read_linear(stream, session: Session) -> None:
    """Scan a file without a summary: every complete record up to the first incomplete one."""
    stream.seek(0)
    try:
        _collect(NonSeekingReader(stream).iter_messages(log_time_order=False), session)
    except Exception as error:  # the killed writer's last record is cut short: expected
        detail = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        session.problem = f"the file ends inside a record ({detail}); everything before it was read"
    # Metadata and attachments sit between the chunks: a second pass that skips everything else.
    _read_metadata_and_attachments(stream, session)


def _read_metadata_and_attachments(stream, session: Session) -> None:
    """Walk the records by their length prefixes, parsing only Metadata and Attachment (mcap's
    readers would decompress the chunks and parse every message index again)."""
    size = stream.seek(0, os.SEEK_END)
    stream.seek(len(MCAP_MAGIC))
    wanted = {Opcode.METADATA: Metadata, Opcode.ATTACHMENT: Attachment}
    while True:
        head = stream.read(9)
        if len(head) < 9:
            return  # the end of a cut file
        opcode, length = head[0], int.from_bytes(head[1:], "little")
        if opcode == Opcode.FOOTER or stream.tell() + length > size:
            return  # the end, or a damaged length (seeking past 2**63 is an OSError): keep what came before
        kind = wanted.get(opcode)
        if kind is None:
            stream.seek(length, os.SEEK_CUR)
            continue
        body = stream.read(length)
        if len(body) < length:
            return
        try:
            record = kind.read(ReadDataStream(io.BytesIO(body)))
        except Exception:  # a damaged record: keep what came before
            return
        if kind is Metadata:
            session.metadata[record.name] = dict(record.metadata)
        else:
            session.attachments[record.name] = record.data
