"""Recover a recording whose writer never finished it: `recover_recording`.

A recorder that was killed, frozen or ran out of disk leaves an MCAP file without its summary
(no index: readers that seek cannot open it; `fesloop.analysis.recording.read_session` scans
it). `recover_recording` walks the file record by record, as the MCAP spec lays them out (an
opcode, a length, the body), keeps every schema, channel, message, metadata record and
attachment it can read, in file order, and writes them to a new file through mcap's own
`Writer`, which indexes it (chunk and message indexes, statistics, summary). The walk stops
where the file ends inside a record (the killed writer's last write) and skips, counting, a
chunk whose CRC or compression is damaged (the records around it are still framed by their
lengths), as any other record that does not parse. A metadata record ``recovered`` says what was done.

The original is never changed. The new file is written beside it as ``<stem>-recovered.mcap``
(``-recovered-2``, ... if that exists), or at ``out``, first under a hidden temporary name and
then linked to its final name, so a half-written output never carries the final name and an
existing file is never overwritten.
"""

from __future__ import annotations

import io
import os
import tempfile
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, Writer

from fesloop.analysis.recording import MCAP_MAGIC, open_recording
from fesloop.errors import UserError

__all__ = ["Recovery", "recover_recording", "recovered_path"]

_NAMES = {value: name.lower().replace("_", " ") for name, value in vars(Opcode).items() if name.isupper()}


@dataclass
class Recovery:
    """What `recover_recording` read and wrote. Times in ns since the epoch."""

    source: Path
    output: Path | None = None  # None: nothing written (the file was complete and indexed)
    messages: int = 0
    channels: int = 0
    schemas: int = 0
    metadata: int = 0
    attachments: int = 0
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    damaged: int = 0  # records skipped: a chunk or attachment whose CRC fails, a bad zstd frame, a cut body
    orphans: int = 0  # messages whose channel record is not in the readable part
    stopped: str | None = None  # where and why the walk ended before a footer
    already_indexed: bool = False
    per_topic: dict[str, int] = field(default_factory=dict)


def recovered_path(source: Path) -> Path:
    """``<stem>-recovered.mcap`` beside `source` (before de-duplication)."""
    return source.with_name(f"{source.stem}-recovered.mcap")


def recover_recording(source: str | os.PathLike, out: str | os.PathLike | None = None) -> Recovery:
    """Rewrite `source` as a complete, indexed MCAP file; see the module docstring. A file that
    is already complete and indexed is left alone (`Recovery.already_indexed`, nothing
    written). UserError (one line) for a file that is missing, empty, not MCAP, or an output
    that cannot be written."""
    source = Path(source)
    recovery = Recovery(source=source)
    with open_recording(source) as stream:
        if _indexed(stream, recovery):
            return recovery
        target = _target(source, out)
        descriptor, temporary = _temporary(target)
        try:
            os.chmod(temporary, source.stat().st_mode & 0o777)  # as readable as the original, not mkstemp's 0600
            with os.fdopen(descriptor, "wb") as output:
                _copy(stream, output, recovery)
            recovery.output = _publish(Path(temporary), target, explicit=out is not None)
        except OSError as error:
            raise UserError(f"{target}: cannot write the recovered recording ({error.strerror or error})") from None
        finally:
            if os.path.exists(temporary):
                os.unlink(temporary)
    return recovery


def _indexed(stream, recovery: Recovery) -> bool:
    """True (and the counts filled in) if the file has a summary that indexes its chunks."""
    try:
        stream.seek(-len(MCAP_MAGIC), os.SEEK_END)
        if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            return False
        stream.seek(0)
        summary = make_reader(stream).get_summary()
    except Exception:  # a damaged summary is no summary
        return False
    finally:
        stream.seek(0)
    if summary is None or summary.statistics is None:
        return False
    statistics = summary.statistics
    if statistics.message_count and not summary.chunk_indexes:
        return False
    recovery.already_indexed = True
    recovery.messages = statistics.message_count
    recovery.channels, recovery.schemas = len(summary.channels), len(summary.schemas)
    recovery.metadata, recovery.attachments = statistics.metadata_count, statistics.attachment_count
    if statistics.message_count:
        recovery.first_log_time_ns, recovery.last_log_time_ns = (statistics.message_start_time,
                                                                 statistics.message_end_time)
    return True


def _target(source: Path, out) -> Path:
    if out is None:
        return recovered_path(source)
    out = Path(out)
    if out.is_dir():
        return recovered_path(out / source.name)
    if out.exists():
        raise UserError(f"{out}: exists; the recovered recording never overwrites a file (choose another --out)")
    return out


def _temporary(target: Path) -> tuple[int, str]:
    try:
        return tempfile.mkstemp(prefix=f".{target.stem}.", suffix=".partial", dir=target.parent)
    except OSError as error:
        raise UserError(f"{target.parent}: cannot write the recovered recording there "
                        f"({error.strerror or error})") from None


def _publish(temporary: Path, target: Path, *, explicit: bool) -> Path:
    """Give the finished file its name without overwriting anything (a hard link fails if the
    name exists); the next free ``-N`` name unless the caller chose the name."""
    candidate, index = target, 2
    while True:
        try:
            os.link(temporary, candidate)
            return candidate
        except FileExistsError:
            if explicit:
                raise UserError(f"{candidate}: exists; the recovered recording never overwrites a file") from None
            candidate = target.with_name(f"{target.stem}-{index}{target.suffix}")
            index += 1


class _Copier:
    """Registers schemas and channels in the new file under its own ids, as they are needed."""

    def __init__(self, writer: Writer, recovery: Recovery):
        self.writer = writer
        self.recovery = recovery
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.schema_ids: dict[int, int] = {}  # old id -> new id
        self.channel_ids: dict[int, int] = {}

    def schema(self, record: Schema) -> None:
        self.schemas.setdefault(record.id, record)

    def channel(self, record: Channel) -> None:
        if record.id in self.channels:
            return
        self.channels[record.id] = record
        schema_id = 0
        if record.schema_id:
            schema_id = self.schema_ids.get(record.schema_id, 0)
            schema = self.schemas.get(record.schema_id)
            if not schema_id and schema is not None:
                schema_id = self.writer.register_schema(schema.name, schema.encoding, schema.data)
                self.schema_ids[record.schema_id] = schema_id
                self.recovery.schemas += 1
        self.channel_ids[record.id] = self.writer.register_channel(record.topic, record.message_encoding,
                                                                   schema_id, dict(record.metadata))
        self.recovery.channels += 1

    def message(self, record: Message) -> None:
        channel_id = self.channel_ids.get(record.channel_id)
        recovery = self.recovery
        if channel_id is None:
            recovery.orphans += 1
            return
        self.writer.add_message(channel_id, record.log_time, record.data, record.publish_time, record.sequence)
        recovery.messages += 1
        topic = self.channels[record.channel_id].topic
        recovery.per_topic[topic] = recovery.per_topic.get(topic, 0) + 1
        if recovery.first_log_time_ns is None or record.log_time < recovery.first_log_time_ns:
            recovery.first_log_time_ns = record.log_time
        if recovery.last_log_time_ns is None or record.log_time > recovery.last_log_time_ns:
            recovery.last_log_time_ns = record.log_time

    def inner(self, record) -> None:
        if isinstance(record, Schema):
            self.schema(record)
        elif isinstance(record, Channel):
            self.channel(record)
        elif isinstance(record, Message):
            self.message(record)


def _copy(stream, output, recovery: Recovery) -> None:
    writer = Writer(output, compression=CompressionType.ZSTD)
    copier = _Copier(writer, recovery)
    header = None
    for opcode, body in _records(stream, recovery):
        if opcode in (Opcode.DATA_END, Opcode.FOOTER):
            break  # the summary that follows is rebuilt by the writer
        try:
            record = _parse(opcode, body)
        except Exception:  # a damaged record (CRC, compression, content): its length still frames it
            recovery.damaged += 1
            continue
        if header is None:  # a file cut inside its header record still gets one
            header = record if isinstance(record, Header) else Header(profile="", library="")
            writer.start(profile=header.profile, library=f"fesloop recover (from {header.library or 'unknown'})")
        if isinstance(record, list):  # a chunk's records
            for inner in record:
                copier.inner(inner)
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
            recovery.metadata += 1
        elif isinstance(record, Attachment):
            writer.add_attachment(create_time=record.create_time, log_time=record.log_time, name=record.name,
                                  media_type=record.media_type, data=record.data)
            recovery.attachments += 1
        elif record is not None:
            copier.inner(record)
    if header is None:
        writer.start(profile="", library="fesloop recover")
    writer.add_metadata("recovered", {
        "source": str(recovery.source), "recovered_at_ns": str(time.time_ns()), "messages": str(recovery.messages),
        "stopped": recovery.stopped or "", "damaged_records": str(recovery.damaged),
        "orphan_messages": str(recovery.orphans)})
    recovery.metadata += 1
    writer.finish()


def _parse(opcode: int, body: bytes):
    """The record in `body`: a Header, Schema, Channel, Message, Metadata or Attachment, a
    chunk's records as a list, or None for what the new file rebuilds (indexes, statistics)."""
    data = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.HEADER:
        return Header.read(data)
    if opcode == Opcode.SCHEMA:
        return Schema.read(data)
    if opcode == Opcode.CHANNEL:
        return Channel.read(data)
    if opcode == Opcode.MESSAGE:
        return Message.read(data, len(body))
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(data), validate_crc=True)
    if opcode == Opcode.METADATA:
        return Metadata.read(data)
    if opcode == Opcode.ATTACHMENT:
        crc = int.from_bytes(body[-4:], "little")
        if crc and zlib.crc32(body[:-4]) != crc:
            raise ValueError("attachment CRC mismatch")
        return Attachment.read(data)
    return None


def _records(stream, recovery: Recovery):
    """(opcode, body) of every whole record after the magic; `recovery.stopped` says why the
    walk ended if the file ends inside a record or has no footer."""
    stream.seek(0, os.SEEK_END)
    size = stream.tell()
    offset = len(MCAP_MAGIC)
    stream.seek(offset)
    while True:
        head = stream.read(9)
        if len(head) == 0:
            recovery.stopped = f"the file ends after its last whole record, at byte {offset}, without a summary"
            return
        if len(head) < 9:
            recovery.stopped = f"the file ends inside a record's header at byte {offset}"
            return
        opcode, length = head[0], int.from_bytes(head[1:], "little")
        name = _NAMES.get(opcode, f"opcode 0x{opcode:02x}")
        if length > size - offset - 9:
            recovery.stopped = (f"the file ends inside a {name} record at byte {offset} "
                                f"({length - (size - offset - 9)} of its {length} bytes missing)")
            return
        body = stream.read(length)
        yield opcode, body
        if opcode == Opcode.FOOTER:
            return
        offset += 9 + length
