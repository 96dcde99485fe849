"""Reading a recording back: a ``harness.evaluate.source.MessageSource`` over ``run.mcap``.

``open_recording(path)`` checks the file before anything is read from it and raises
``RecordingError`` naming the file and what is wrong:

- not an MCAP file (no MCAP magic at the start), or an empty/unreadable file, or no regular file (a
  pipe, FIFO or device);
- truncated: no footer (the writer was killed or the disk filled) — ``tarc-hil recover FILE``
  rewrites every complete record into a valid file;
- corrupt: a footer, summary or chunk that does not parse, or a chunk or the summary section whose CRC
  does not match;
- foreign: a valid MCAP without the ``tarc_hil.recording`` metadata and without ``hil/<rig>/``
  channels.

It then reads the whole file once (CRCs checked, every typed payload decoded) to count messages
per channel and the undecodable ones; ``messages()`` reads it again on each call (the file is
never held open), so a recording of any length costs memory for one chunk, not for the run.
"""

from __future__ import annotations

import base64
import io
import json
import os
import stat
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Schema
from mcap.stream_reader import CRCValidationError

from controller.errors import RecordingError
from harness.evaluate.source import Received
from harness.record.channels import (
    CAN_FRAMES,
    FORMAT,
    METADATA_RECORDING,
    UNDECODABLE,
    CanFrameRecord,
    RunMetadata,
    UndecodablePayload,
)
from harness.record.recover import MAGIC, cut_inside_magic, directory_rule, special_file_rule
from harness.wire.codec import MessageRejected, decode
from harness.wire.messages import Header
from harness.wire.topics import ALL_TOPICS, Topic, topic_of_stream

try:
    from zstandard import ZstdError
except ImportError:  # pragma: no cover - without zstandard a zstd chunk fails as McapError
    class ZstdError(Exception):  # type: ignore[no-redef]
        pass

FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_READ_ERRORS = (McapError, CRCValidationError, struct.error, EOFError, ValueError, KeyError, UnicodeDecodeError,
                MemoryError, IndexError, ZstdError)


@dataclass(frozen=True)
class RawMessage:
    """One recorded message as stored: topic, payload bytes and the MCAP times."""

    topic: str
    stream: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int


@dataclass(frozen=True)
class RecordedCanFrame:
    """A CAN frame of ``can/frames`` with its receive time (log time)."""

    frame: CanFrameRecord
    t_recv_ns: int


@dataclass(frozen=True)
class RecordedUndecodable:
    """A payload that did not decode: where it came from, why, its bytes and receive time."""

    stream: str
    reason: str
    detail: str
    payload: bytes
    t_recv_ns: int


@dataclass(frozen=True)
class RecordedAttachment:
    name: str
    media_type: str
    data: bytes
    log_time_ns: int
    create_time_ns: int


@dataclass
class _Scan:
    per_topic: dict[str, int] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None


class Recording:
    """A recording opened for reading (use ``open_recording``). A MessageSource.

    rig: the recording's rig; messages(): the decoded wire messages in log-time order;
    undecodable: per stream, payloads that did not decode (recorded on ``recorder/undecodable``,
    plus typed payloads that no longer decode with today's models).
    """

    def __init__(self, path: Path, rig: str, recording_meta: Mapping[str, str], topics: Sequence[Topic],
                 metadata: dict[str, dict[str, str]], channels: dict[int, Channel], scan: _Scan) -> None:
        self.path = path
        self.rig = rig
        self.format = recording_meta.get("format", "")
        self._topics = {t.name: t for t in topics}
        self.metadata: Mapping[str, Mapping[str, str]] = metadata
        self._channels = channels
        self._scan = scan

    # --- MessageSource --------------------------------------------------------------------

    def messages(self) -> Iterator[Received]:
        """Every decodable wire message, oldest log time first (reads the file again each call)."""
        for raw in self._raw(lambda s: self._topic_of(s) is not None):
            topic = self._topic_of(raw.stream)
            assert topic is not None
            try:
                msg: Header = decode(topic.model, raw.data)
            except MessageRejected:
                continue  # counted in undecodable by the opening scan
            yield Received(raw.stream, msg, raw.log_time_ns)

    @property
    def undecodable(self) -> Mapping[str, int]:
        return dict(self._scan.undecodable)

    # --- the rest of the file ----------------------------------------------------------------

    @property
    def per_topic(self) -> Mapping[str, int]:
        """Messages per MCAP topic (every channel, the recorder's own included)."""
        return dict(self._scan.per_topic)

    @property
    def per_stream(self) -> Mapping[str, int]:
        """Messages per stream relative to hil/<rig>/."""
        return {self._stream(t): n for t, n in self._scan.per_topic.items()}

    @property
    def time_range_ns(self) -> tuple[int, int] | None:
        """(first, last) log time, None for a recording without messages."""
        if self._scan.first_ns is None or self._scan.last_ns is None:
            return None
        return self._scan.first_ns, self._scan.last_ns

    @property
    def run_metadata(self) -> RunMetadata | None:
        return RunMetadata.from_records(self.metadata)

    def raw_messages(self, streams: Sequence[str] | None = None) -> Iterator[RawMessage]:
        """Messages as stored (bytes, log/publish time, sequence), optionally of some streams only."""
        wanted = None if streams is None else set(streams)
        return self._raw(lambda s: wanted is None or s in wanted)

    def can_frames(self) -> Iterator[RecordedCanFrame]:
        for raw in self.raw_messages([CAN_FRAMES]):
            yield RecordedCanFrame(CanFrameRecord.model_validate_json(raw.data), raw.log_time_ns)

    def frame_commands(self) -> dict[int, int | None]:
        """TorqueCmd frame index -> the TorqueCommand seq it carried (None: the bridge's own zero-torque
        frame), from the bridge's sent frames (``CanFrameRecord.frame_index``/``cmd_seq``; empty for
        recordings made before those fields: ``RunData.frame_commands``)."""
        out: dict[int, int | None] = {}
        for f in self.can_frames():
            r = f.frame
            if r.direction == "tx" and r.frame_index is not None:
                out[r.frame_index] = r.cmd_seq
        return out

    def undecodable_payloads(self) -> Iterator[RecordedUndecodable]:
        for raw in self.raw_messages([UNDECODABLE]):
            u = UndecodablePayload.model_validate_json(raw.data)
            yield RecordedUndecodable(u.stream, u.reason, u.detail, base64.b64decode(u.payload_b64), raw.log_time_ns)

    def attachments(self) -> list[RecordedAttachment]:
        with self._open() as f:
            try:
                return [RecordedAttachment(a.name, a.media_type, bytes(a.data), a.log_time, a.create_time)
                        for a in SeekingReader(f, validate_crcs=True).iter_attachments()]
            except _READ_ERRORS as exc:
                raise _corrupt(self.path, "an attachment does not parse", exc) from None

    def schemas(self) -> dict[str, dict[str, object]]:
        """Schema name -> JSON Schema of every channel."""
        out: dict[str, dict[str, object]] = {}
        with self._open() as f:
            summary = SeekingReader(f).get_summary()
        assert summary is not None
        for s in summary.schemas.values():
            out[s.name] = json.loads(s.data)
        return out

    def channel_schemas(self) -> dict[str, dict[str, object]]:
        """MCAP topic -> the JSON Schema of its channel."""
        with self._open() as f:
            summary = SeekingReader(f).get_summary()
        assert summary is not None
        return {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()}

    # --- internals --------------------------------------------------------------------------

    def _open(self) -> io.BufferedReader:
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise RecordingError(f"{self.path}: cannot read the recording: {exc.strerror or exc}") from None

    def _stream(self, topic: str) -> str:
        prefix = f"hil/{self.rig}/"
        return topic.removeprefix(prefix)

    def _topic_of(self, stream: str) -> Topic | None:
        """The registry's topic of a stream (``harness.wire.topics.topic_of_stream``), if read here."""
        t = topic_of_stream(stream)
        return t if t is not None and t.name in self._topics else None

    def _raw(self, want: Callable[[str], bool]) -> Iterator[RawMessage]:
        topics = [c.topic for c in self._channels.values() if want(self._stream(c.topic))]
        if not topics:
            return
        with self._open() as f:
            reader = SeekingReader(f, validate_crcs=True)
            it = reader.iter_messages(topics=topics, log_time_order=True)
            while True:
                try:
                    item = next(it)
                except StopIteration:
                    return
                except _READ_ERRORS as exc:
                    raise _corrupt(self.path, "a chunk does not read back", exc) from None
                _schema, channel, message = item
                yield RawMessage(channel.topic, self._stream(channel.topic), bytes(message.data), message.log_time,
                                 message.publish_time, message.sequence)


def _corrupt(path: Path, what: str, exc: BaseException) -> RecordingError:
    return RecordingError(f"{path}: corrupt MCAP recording: {what} ({type(exc).__name__}: {exc}); "
                          f"`tarc-hil recover {path}` salvages every intact record")


def open_recording(path: str | os.PathLike[str], topics: Sequence[Topic] = ALL_TOPICS) -> Recording:
    """Open and check a recording (see the module docstring for the errors it raises)."""
    p = Path(path)
    if p.is_dir():
        raise RecordingError(directory_rule(p))
    try:
        st = p.stat()
        if not stat.S_ISREG(st.st_mode):  # before open: a FIFO without a writer would block it for ever
            raise RecordingError(special_file_rule(p))
        size = st.st_size
        with open(p, "rb") as f:
            head = f.read(len(MAGIC))
            f.seek(max(0, size - len(MAGIC)))
            tail = f.read(len(MAGIC))
    except OSError as exc:
        raise RecordingError(f"{p}: cannot read the recording: {exc.strerror or exc}") from None
    cut = cut_inside_magic(p, head, size)
    if cut is not None:
        raise RecordingError(cut)
    if head != MAGIC:
        what = "empty file" if size == 0 else f"starts with {head[:8]!r}, not the MCAP magic"
        raise RecordingError(f"{p}: not an MCAP file ({what})")
    if size < 2 * len(MAGIC) + FOOTER_BYTES or tail != MAGIC:
        raise RecordingError(f"{p}: truncated MCAP recording ({size} bytes, no footer: the writer did not finish, "
                             f"e.g. it was killed or the disk filled); `tarc-hil recover {p}` rewrites every "
                             f"complete record into a valid file")
    with open(p, "rb") as f:
        damaged = _summary_damage(f, size)
        if damaged is not None:
            raise RecordingError(f"{p}: corrupt MCAP recording: {damaged}; `tarc-hil recover {p}` salvages every "
                                 f"intact record")
        f.seek(0)
        reader = SeekingReader(f, validate_crcs=True)
        try:
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except _READ_ERRORS as exc:
            raise _corrupt(p, "the footer or summary does not parse", exc) from None
        if summary is None:
            raise RecordingError(f"{p}: MCAP file without a summary section: not written by tarc-hil's recorder "
                                 f"(it always writes one); `tarc-hil recover {p}` rewrites it with one")
        channels = dict(summary.channels)
        schemas: dict[int, Schema] = dict(summary.schemas)
    rec_meta = metadata.get(METADATA_RECORDING)
    rig = rec_meta.get("rig") if rec_meta else None
    if rig is None:
        rigs = {c.topic.split("/")[1] for c in channels.values() if c.topic.startswith("hil/") and c.topic.count("/") >= 2}
        if len(rigs) != 1:
            found = sorted(c.topic for c in channels.values())[:5]
            raise RecordingError(f"{p}: not a tarc-hil recording (no {METADATA_RECORDING} metadata and "
                                 f"{'no' if not rigs else 'several'} hil/<rig>/ channels; channels: {found})")
        rig = rigs.pop()
    if rec_meta is not None:
        fmt = rec_meta.get("format", FORMAT)
        family, _, version = fmt.partition("/")
        ours, _, newest = FORMAT.partition("/")
        if family != ours or not version.isdigit() or not 1 <= int(version) <= int(newest):
            raise RecordingError(f"{p}: recording format {fmt!r} is not one this reader knows "
                                 f"({ours}/1 … {FORMAT}: a newer tarc-hil wrote it, or another tool)")
    for c in channels.values():
        s = schemas.get(c.schema_id)
        if c.message_encoding != "json" or s is None or s.encoding != "jsonschema":
            raise RecordingError(f"{p}: channel {c.topic!r} is not JSON with a JSON Schema "
                                 f"(encoding {c.message_encoding!r}): not a tarc-hil recording")
    rec = Recording(p, rig, rec_meta or {}, topics, metadata, channels, _Scan())
    rec._scan = _scan(rec)
    return rec


def _summary_damage(f: io.BufferedReader, size: int) -> str | None:
    """What is wrong with the footer's pointer to the summary section or with the section itself (its
    CRC, ``summary_crc``, which mcap's reader does not check: a damaged chunk index read silently
    skips or misplaces chunks); None when the footer is no footer (the reader names that) or all is well."""
    footer_at = size - len(MAGIC) - FOOTER_BYTES
    f.seek(footer_at)
    opcode, _length, summary_start, _offsets, crc = struct.unpack("<BQQQI", f.read(FOOTER_BYTES))
    if opcode != Opcode.FOOTER:
        return None
    if summary_start == 0:  # no summary section: nothing to check
        return None
    if not len(MAGIC) <= summary_start <= footer_at:
        return f"the footer places the summary section at byte {summary_start}, outside the file's {size} bytes"
    if crc == 0:  # the writer computed none
        return None
    f.seek(summary_start)
    actual = zlib.crc32(f.read(footer_at + FOOTER_BYTES - 4 - summary_start))
    if actual != crc:
        return (f"the summary section (bytes {summary_start}..{footer_at}: schemas, channels, chunk indexes) does "
                f"not match its CRC (expected {crc}, calculated {actual})")
    return None


def _scan(rec: Recording) -> _Scan:
    """One pass over every message: counts, time range, undecodable per stream (CRCs checked)."""
    scan = _Scan()
    for raw in rec.raw_messages():
        scan.per_topic[raw.topic] = scan.per_topic.get(raw.topic, 0) + 1
        scan.first_ns = raw.log_time_ns if scan.first_ns is None else min(scan.first_ns, raw.log_time_ns)
        scan.last_ns = raw.log_time_ns if scan.last_ns is None else max(scan.last_ns, raw.log_time_ns)
        if raw.stream == UNDECODABLE:
            try:
                stream = UndecodablePayload.model_validate_json(raw.data).stream
            except ValueError:
                stream = UNDECODABLE
            scan.undecodable[stream] = scan.undecodable.get(stream, 0) + 1
            continue
        topic = rec._topic_of(raw.stream)
        if topic is None:
            continue
        try:
            decode(topic.model, raw.data)
        except MessageRejected:
            scan.undecodable[raw.stream] = scan.undecodable.get(raw.stream, 0) + 1
    return scan
