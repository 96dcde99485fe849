"""Salvage a truncated or corrupt recording: every intact record, rewritten as a valid MCAP.

After SIGKILL (or a full disk) ``run.mcap`` has no summary and no footer and may end inside a
record (a half-written chunk). MCAP records are length-prefixed (opcode u8, length u64), so
``recover`` walks the file record by record from the start:

- Header, Schema, Channel, Message, Metadata and Attachment records are copied (Attachment CRCs
  checked);
- a Chunk is decompressed and its CRC checked; an intact chunk's schemas, channels and
  messages are copied, a damaged one (CRC mismatch, undecodable compression) is skipped and
  reported — its length field still frames the file, so the walk goes on after it;
- index, statistics and summary records are dropped (the output gets fresh ones);
- the walk stops at the end of the data section (DataEnd / Footer: the file was complete), at a
  record that runs past the end of the file (truncation: the rest is reported lost), or at a
  record that cannot be framed (an unknown opcode or a non-chunk record that does not parse:
  nothing after it can be trusted).

What cannot be salvaged: messages in the chunk that was being written when the writer died
(they were never complete on disk), messages of a damaged chunk, messages whose channel was
defined only inside a lost chunk (counted as orphans), and everything after an unframeable
record. Payload bytes, log and publish times and sequences are copied unchanged.
"""

from __future__ import annotations

import io
import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.writer import CompressionType, Writer

from controller.errors import RecordingError
from harness.record.channels import FORMAT

try:
    from zstandard import ZstdError
except ImportError:  # pragma: no cover
    class ZstdError(Exception):  # type: ignore[no-redef]
        pass

MAGIC = b"\x89MCAP0\r\n"
METADATA_RECOVERED = "tarc_hil.recovered"
_PARSE_ERRORS = (McapError, CRCValidationError, struct.error, EOFError, ValueError, UnicodeDecodeError, ZstdError,
                 MemoryError, IndexError, KeyError)
_SKIPPED = {Opcode.MESSAGE_INDEX, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX, Opcode.METADATA_INDEX,
            Opcode.STATISTICS, Opcode.SUMMARY_OFFSET}


@dataclass(frozen=True)
class LostPart:
    """A stretch of the source that could not be salvaged: byte offset, length and what it was."""

    offset: int
    length: int
    what: str


@dataclass
class RecoverReport:
    """What ``recover`` salvaged and what it lost.

    complete: the source reached its DataEnd/Footer (nothing lost at its end); messages: per
    topic, messages written to ``out``; first/last_log_time_ns: their log-time range; lost: the
    damaged or missing parts; orphan_messages: messages dropped because their channel
    definition was lost; bytes_salvaged: the source bytes up to where the walk stopped.
    """

    source: Path
    out: Path
    complete: bool = False
    messages: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    metadata: list[str] = field(default_factory=list)
    attachments: list[str] = field(default_factory=list)
    lost: list[LostPart] = field(default_factory=list)
    orphan_messages: int = 0
    bytes_total: int = 0
    bytes_salvaged: int = 0

    @property
    def total_messages(self) -> int:
        return sum(self.messages.values())

    @property
    def holes(self) -> list[LostPart]:
        """The lost parts with salvaged records after them (a damaged chunk): gaps inside the recording,
        not a cut-off end."""
        return [p for p in self.lost if p.offset + p.length < self.bytes_total]

    @property
    def bytes_lost(self) -> int:
        return sum(p.length for p in self.lost)

    def text(self) -> str:
        """A human-readable account (what ``tarc-hil recover`` prints)."""
        if self.complete and not self.lost and not self.orphan_messages:
            state = " (the source was complete: nothing lost)"
        elif self.complete:
            state = " (read to the source's end; parts of it lost, below)"
        else:
            state = " (the source ends early; parts of it lost, below)"
        lines = [f"recovered {self.total_messages} messages from {self.source} into {self.out}{state}"]
        for topic, n in sorted(self.messages.items()):
            lines.append(f"  {topic}: {n}")
        if self.last_log_time_ns is not None:
            lines.append(f"  log time {self.first_log_time_ns} .. {self.last_log_time_ns} ns")
        lines.append(f"  metadata: {', '.join(self.metadata) or 'none'}; attachments: {', '.join(self.attachments) or 'none'}")
        lines.append(f"  read {self.bytes_salvaged} of {self.bytes_total} bytes; lost {self.bytes_lost} bytes in "
                     f"{len(self.lost)} part(s)")
        for part in self.lost:
            lines.append(f"  lost at byte {part.offset} ({part.length} bytes): {part.what}")
        if self.orphan_messages:
            lines.append(f"  lost {self.orphan_messages} messages whose channel was defined in a lost part")
        return "\n".join(lines)


class _Copier:
    """Writes salvaged records to the output, renumbering schemas and channels."""

    def __init__(self, out: BinaryIO, report: RecoverReport) -> None:
        self.w = Writer(out, compression=CompressionType.ZSTD)
        self.report = report
        self.started = False
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.channel_topics: dict[int, str] = {}
        self.pending_schemas: dict[int, Schema] = {}

    def start(self, header: Header | None) -> None:
        if not self.started:
            self.w.start(profile=header.profile if header else "", library=f"tarc-hil recover {FORMAT}")
            self.started = True

    def schema(self, s: Schema) -> None:
        if s.id not in self.schema_ids and s.id != 0:
            self.schema_ids[s.id] = self.w.register_schema(name=s.name, encoding=s.encoding, data=s.data)

    def channel(self, c: Channel) -> None:
        if c.id in self.channel_ids:
            return
        if c.schema_id != 0 and c.schema_id not in self.schema_ids:
            return  # its schema was lost: its messages will count as orphans
        sid = self.schema_ids.get(c.schema_id, 0)
        self.channel_ids[c.id] = self.w.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                                         schema_id=sid, metadata=dict(c.metadata))
        self.channel_topics[c.id] = c.topic

    def message(self, m: Message) -> None:
        cid = self.channel_ids.get(m.channel_id)
        if cid is None:
            self.report.orphan_messages += 1
            return
        self.w.add_message(channel_id=cid, log_time=m.log_time, data=m.data, publish_time=m.publish_time,
                           sequence=m.sequence)
        topic = self.channel_topics[m.channel_id]
        r = self.report
        r.messages[topic] = r.messages.get(topic, 0) + 1
        r.first_log_time_ns = m.log_time if r.first_log_time_ns is None else min(r.first_log_time_ns, m.log_time)
        r.last_log_time_ns = m.log_time if r.last_log_time_ns is None else max(r.last_log_time_ns, m.log_time)

    def records(self, records: list[object]) -> None:
        for rec in records:
            if isinstance(rec, Schema):
                self.schema(rec)
            elif isinstance(rec, Channel):
                self.channel(rec)
            elif isinstance(rec, Message):
                self.message(rec)


def _stream(body: bytes) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _attachment(body: bytes) -> Attachment:
    att = Attachment.read(_stream(body))
    (crc,) = struct.unpack("<I", body[-4:])
    if crc != 0 and zlib.crc32(body[:-4]) != crc:
        raise CRCValidationError(expected=crc, actual=zlib.crc32(body[:-4]), record=att)
    return att


def cut_inside_magic(p: Path, head: bytes, size: int) -> str | None:
    """What to say of a file of ``size`` bytes starting with ``head`` that ends inside the MCAP magic (a
    recorder killed before its first write); None when it does not (for report and recover alike)."""
    if 0 < len(head) < len(MAGIC) and MAGIC.startswith(head):
        return (f"{p}: truncated MCAP recording ({size} bytes: it ends inside the MCAP magic, so no record of it "
                f"was written): nothing to recover")
    return None


def directory_rule(p: Path) -> str:
    """What to say of a directory given where a recording goes (a run's directory: its run.mcap)."""
    inside = p / "run.mcap"
    return f"{p}: is a directory, not a recording" + (f" (its recording: {inside})" if inside.is_file() else "")


def special_file_rule(p: Path) -> str:
    """What to say of a source that is no regular file (a pipe, FIFO, device or socket): its size is not
    its length (a pipe's is 0) and a FIFO without a writer blocks the reader for ever."""
    return (f"{p}: not a regular file (a pipe, FIFO, device or socket): a recording is read from a file; "
            f"save it to one first")


def recover(path: str | os.PathLike[str], out_path: str | os.PathLike[str], *, overwrite: bool = False) -> RecoverReport:
    """Rewrite every intact record of ``path`` into a valid MCAP at ``out_path``; report what happened.

    Raises RecordingError if ``path`` cannot be read, is no regular file or not an MCAP file at all, if
    ``out_path`` is the source (a symbolic or hard link to it included), a directory, exists
    (unless ``overwrite``) or cannot be written. The output is written beside ``out_path`` under a
    temporary name and renamed into place when complete: a failure leaves no partial file, and an
    existing ``out_path`` (``overwrite``) stays as it was. A symbolic link ``out_path`` is written
    through (its file replaced, keeping its mode, as is an existing file's); a special file
    (``/dev/null``, a FIFO) is written in place: there is no file to replace.
    """
    src, dst = Path(path), Path(out_path)
    if src.is_dir():
        raise RecordingError(directory_rule(src))
    try:
        if dst.exists() and (src.resolve() == dst.resolve() or os.path.samefile(src, dst)):
            raise RecordingError(f"{dst}: recover never writes over its source; choose another output file")
        st = src.stat()
        if not stat.S_ISREG(st.st_mode):
            raise RecordingError(special_file_rule(src))
        total = st.st_size
        fin = open(src, "rb")
    except OSError as exc:
        raise RecordingError(f"{src}: cannot read: {exc.strerror or exc}") from None
    report = RecoverReport(source=src, out=dst, bytes_total=total)
    with fin:
        head = fin.read(len(MAGIC))
        cut = cut_inside_magic(src, head, total)
        if cut is not None:
            raise RecordingError(cut)
        if head != MAGIC:
            raise RecordingError(f"{src}: not an MCAP file ({'empty file' if not head else 'no MCAP magic at the start'}): "
                                 f"nothing to recover")
        if dst.is_dir():
            raise RecordingError(f"{dst}: is a directory: recover writes one file; name it, e.g. "
                                 f"{dst / src.with_suffix('.recovered.mcap').name}")
        if (dst.exists() or dst.is_symlink()) and not overwrite:
            raise RecordingError(f"{dst}: already exists: recover replaces a file only when told to (`tarc-hil recover --force`)")
        target = Path(os.path.realpath(dst))  # a symbolic link's file, not the link, is what --force replaces
        if target.exists() and not target.is_file():  # /dev/null, a FIFO: renaming onto it would replace the node
            try:
                with open(target, "wb") as fout:
                    _walk(fin, total, _Copier(fout, report))
            except OSError as exc:
                raise RecordingError(f"{dst}: writing the recovered file failed: {exc.strerror or exc}") from None
            return report
        part = target.with_name(f".{target.name}.{os.getpid()}.part")
        try:
            mode = stat.S_IMODE(target.stat().st_mode) if target.exists() else None
            fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except OSError as exc:
            raise RecordingError(f"{dst}: cannot create: {exc.strerror or exc}") from None
        try:
            with os.fdopen(fd, "wb") as fout:
                if mode is not None:
                    os.fchmod(fout.fileno(), mode)  # the replaced file's permissions, as writing into it kept them
                _walk(fin, total, _Copier(fout, report))
            if not overwrite and target.exists():
                raise RecordingError(f"{dst}: already exists (created while recovering): recover replaces a file "
                                     f"only when told to (`tarc-hil recover --force`)")
            os.replace(part, target)
        except OSError as exc:
            raise RecordingError(f"{dst}: writing the recovered file failed: {exc.strerror or exc}") from None
        finally:
            part.unlink(missing_ok=True)
    return report


def _walk(fin: BinaryIO, total: int, copier: _Copier) -> None:
    report = copier.report
    header: Header | None = None
    pos = len(MAGIC)

    def finish() -> None:
        copier.start(header)
        copier.w.add_metadata(METADATA_RECOVERED, {
            "source": str(report.source), "complete": str(report.complete).lower(),
            "lost_parts": str(len(report.lost)), "holes": str(len(report.holes)),
            "orphan_messages": str(report.orphan_messages),
            "bytes_salvaged": str(report.bytes_salvaged), "bytes_total": str(report.bytes_total)})
        copier.w.finish()

    while True:
        head = fin.read(9)
        if len(head) < 9:
            if head:
                report.lost.append(LostPart(pos, total - pos, "a record header cut off by the end of the file"))
            break
        opcode, length = struct.unpack("<BQ", head)
        if length > total - pos - 9:
            name = Opcode(opcode).name if opcode in Opcode._value2member_map_ else f"opcode {opcode:#x}"
            report.lost.append(LostPart(pos, total - pos, f"a {name} record of {length} bytes cut off by the end "
                                                          f"of the file (the writer stopped while writing it)"))
            break
        body = fin.read(length)
        try:
            if opcode == Opcode.HEADER:
                header = Header.read(_stream(body))
                copier.start(header)
            elif opcode == Opcode.SCHEMA:
                copier.start(header)
                copier.schema(Schema.read(_stream(body)))
            elif opcode == Opcode.CHANNEL:
                copier.start(header)
                copier.channel(Channel.read(_stream(body)))
            elif opcode == Opcode.MESSAGE:
                copier.start(header)
                copier.message(Message.read(_stream(body), length))
            elif opcode == Opcode.CHUNK:
                copier.start(header)
                try:
                    records = breakup_chunk(Chunk.read(_stream(body)), validate_crc=True)
                except _PARSE_ERRORS as exc:
                    report.lost.append(LostPart(pos, 9 + length, f"a damaged chunk ({type(exc).__name__}: {exc})"))
                else:
                    copier.records(records)
            elif opcode == Opcode.METADATA:
                copier.start(header)
                _add_extra(copier, "metadata", Metadata.read(_stream(body)))
            elif opcode == Opcode.ATTACHMENT:
                copier.start(header)
                try:
                    att = _attachment(body)
                except _PARSE_ERRORS as exc:
                    report.lost.append(LostPart(pos, 9 + length, f"a damaged attachment ({type(exc).__name__}: {exc})"))
                else:
                    _add_extra(copier, "attachment", att)
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                report.complete = True
                pos += 9 + length
                break
            elif opcode in _SKIPPED:
                pass
            else:
                report.lost.append(LostPart(pos, total - pos, f"an unknown record (opcode {opcode:#x}): the file "
                                                              f"cannot be framed after it"))
                break
        except _PARSE_ERRORS as exc:
            report.lost.append(LostPart(pos, total - pos, f"a record that does not parse ({type(exc).__name__}: "
                                                          f"{exc}): the file cannot be trusted after it"))
            break
        pos += 9 + length
    report.bytes_salvaged = total if report.complete else min(pos, total)
    finish()


def _add_extra(copier: _Copier, kind: str, rec: object) -> None:
    if kind == "metadata":
        assert isinstance(rec, Metadata)
        copier.w.add_metadata(rec.name, dict(rec.metadata))
        copier.report.metadata.append(rec.name)
    else:
        assert isinstance(rec, Attachment)
        copier.w.add_attachment(create_time=rec.create_time, log_time=rec.log_time, name=rec.name,
                                media_type=rec.media_type, data=rec.data)
        copier.report.attachments.append(rec.name)
