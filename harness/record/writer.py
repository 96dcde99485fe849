"""The recording writer: ``run.mcap`` with one JSON-Schema channel per stream, crash-safe.

Lifecycle (mcap's own: start -> register -> add -> finish), explicit and idempotent::

    with RecordingWriter(path, rig="rig0") as rec:        # open(): header + recording metadata
        rec.add_run_metadata(meta); rec.add_attachment("scenario.toml", data, "application/toml", t_ns)
        rec.add_payload("sensors/wheels", payload, t_recv_ns)   # channels are registered on first use
        rec.add_can_frame(..., t_recv_ns=...)
        rec.poll()                                          # call when idle: flushes when due
    # close(): finish() writes the summary and footer; a second close() does nothing

Payloads are recorded as received (never re-encoded): ``log_time`` = receive time,
``publish_time`` = the sender's ``t_pub_ns``, ``sequence`` = ``seq`` (low 32 bits; MCAP's field
is u32). A payload that does not decode, or arrives on a stream no topic names, is recorded on
``recorder/undecodable`` (bytes in base64, stream, reason) and counted: nothing is dropped.

Flushing (the crash-safety guarantee). The mcap writer closes a chunk when its uncompressed
size passes ``chunk_size_bytes``; on its own it would hold up to that much in memory for as long
as it takes to fill. Here every ``add_*`` and ``poll()`` reads the clock and, once
``flush_interval_ns`` has passed since the last flush, calls ``mcap.writer.Writer.flush()``
(public API since mcap 1.5: it closes the chunk in progress, writes it and its message indexes,
and flushes the file object), so a chunk holds at most one interval of messages. Guarantee:
every record added more than ``flush_interval_ns`` + the caller's poll period ago has been
handed to the kernel, so it survives SIGKILL of the writing process (and, with ``fsync=True``,
a power loss); ``flushed`` says exactly what is on disk. A killed writer leaves no summary and
no footer: ``harness.record.recover`` rewrites every complete record into a valid file.

Failures are loud: an unwritable path, a full disk or any other OSError raises
``RecordingError`` naming the path and the cause, and every later call raises it again (the
writer never carries on silently after losing data).

Not thread-safe: one thread owns a writer.
"""

from __future__ import annotations

import base64
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Literal

from pydantic import BaseModel

from controller.errors import RecordingError
from harness.record.channels import (
    CAN_FRAMES,
    FORMAT,
    FOXGLOVE_PATH,
    FOXGLOVE_POSE,
    FOXGLOVE_TF,
    METADATA_RECORDING,
    RESERVED_STREAM,
    RESERVED_STREAMS,
    SCHEMA_PREFIX,
    UNDECODABLE,
    UNKNOWN_STREAM,
    CanFrameRecord,
    CanSignal,
    DecodedFrame,
    RunMetadata,
    UndecodablePayload,
)
from harness.record.foxglove import (
    FOXGLOVE_MODELS,
    poses_in_frame,
    schema_name,
    truth_to_foxglove,
)
from harness.record.schema import schema_bytes
from harness.wire.codec import MessageRejected, decode, encode
from harness.wire.messages import Header, PlantTruth
from harness.wire.topics import ALL_TOPICS, Topic, key, topic_of_stream

try:  # mcap is imported only inside harness.record
    from mcap.writer import CompressionType, Writer
except ImportError as exc:  # pragma: no cover - a broken install
    raise RecordingError(f"the mcap package is needed to record ({exc})") from None

CanDecoder = Callable[[int, bytes], "DecodedFrame | None"]
"""(arbitration_id, data) -> DecodedFrame, or None for an id the decoder does not know."""

Compression = Literal["zstd", "lz4", "none"]
_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_U32 = 0xFFFFFFFF
DEFAULT_FLUSH_INTERVAL_NS = 500_000_000
"""Flush at least twice a second: with a poll period up to 0.5 s, nothing older than 1 s is lost."""


@dataclass(frozen=True)
class FlushMark:
    """What the last flush put on disk: every message up to number ``messages`` (all channels).

    messages: messages written before the flush (counting from 1); last_log_time_ns: the largest
    log time among them (None before any); flushes: flushes so far; at_ns: clock at the flush.
    """

    messages: int = 0
    last_log_time_ns: int | None = None
    flushes: int = 0
    at_ns: int | None = None


@dataclass
class WriterStats:
    """Counters of a writer (all cumulative). ``per_topic``: messages per MCAP topic."""

    per_topic: dict[str, int] = field(default_factory=dict)
    undecodable: dict[str, int] = field(default_factory=dict)
    can_frames: int = 0
    can_unknown: int = 0
    can_decode_errors: int = 0
    foxglove_skipped: int = 0
    metadata: int = 0
    attachments: int = 0

    @property
    def messages(self) -> int:
        return sum(self.per_topic.values())


def _model_schema_name(model: type[BaseModel]) -> str:
    return f"{SCHEMA_PREFIX}{model.__name__}"


def channel_schema(model: type[BaseModel]) -> tuple[str, bytes]:
    """(schema name, JSON Schema bytes) of a channel carrying ``model``: ``tarc_hil.<Model>`` for the
    project's models, the well-known name (``foxglove.PoseInFrame``) for Foxglove's. The recording and
    the live view (``harness.record.live``) use this one definition."""
    if model in FOXGLOVE_MODELS.values():
        name = schema_name(model)
        return name, schema_bytes(model, name)
    return _model_schema_name(model), schema_bytes(model)


class RecordingWriter:
    """Writes one recording (see the module docstring for the lifecycle and the guarantees).

    path: the file (``DIR/run.mcap``); an existing file is an error unless ``overwrite``.
    rig: the run's rig (topics are ``hil/<rig>/<stream>``). topics: the registry of wire streams
    (default ``harness.wire.topics.ALL_TOPICS``). can_decoder: decodes CAN frames into signals (optional).
    foxglove: also write the robot pose / transform in Foxglove schemas for each PlantTruth with
    a pose. flush_interval_ns, chunk_size_bytes, compression: the chunking policy. clock: integer
    ns now (monotonic), used only to decide when to flush. fsync: fsync after every flush.
    """

    def __init__(self, path: str | os.PathLike[str], *, rig: str, topics: Sequence[Topic] = ALL_TOPICS,
                 can_decoder: CanDecoder | None = None, foxglove: bool = True,
                 flush_interval_ns: int = DEFAULT_FLUSH_INTERVAL_NS, chunk_size_bytes: int = 1 << 20,
                 compression: Compression = "zstd", clock: Callable[[], int] = time.monotonic_ns,
                 fsync: bool = False, overwrite: bool = False) -> None:
        if flush_interval_ns <= 0:
            raise RecordingError(f"flush_interval_ns={flush_interval_ns}: must be > 0")
        if chunk_size_bytes <= 0:
            raise RecordingError(f"chunk_size_bytes={chunk_size_bytes}: must be > 0")
        if compression not in _COMPRESSION:
            raise RecordingError(f"compression={compression!r}: must be one of {sorted(_COMPRESSION)}")
        for t in topics:
            if t.name in RESERVED_STREAMS or t.name.split("/")[0] in ("recorder", "foxglove"):
                raise RecordingError(f"topic {t.name!r}: collides with a stream the recorder writes itself")
        self.path = Path(path)
        self.rig = rig
        self._topics = {t.name: t for t in topics}
        self._can_decoder = can_decoder
        self._foxglove = foxglove
        self._flush_interval_ns = flush_interval_ns
        self._chunk_size = chunk_size_bytes
        self._compression = compression
        self._clock = clock
        self._fsync = fsync
        self._overwrite = overwrite
        self._file: BinaryIO | None = None
        self._mcap: Writer | None = None
        self._state: Literal["new", "open", "finished", "failed"] = "new"
        self._error: RecordingError | None = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._last_flush_ns = 0
        self._last_log_ns: int | None = None
        self.stats = WriterStats()
        self.flushed = FlushMark()

    # --- lifecycle ------------------------------------------------------------------------

    def open(self) -> RecordingWriter:
        """Create the file and write the header and the ``tarc_hil.recording`` metadata (flushed)."""
        if self._state != "new":
            raise RecordingError(f"{self.path}: open() called on a writer that is {self._state}")
        if not hasattr(Writer, "flush"):
            raise RecordingError("mcap.writer.Writer has no flush(): time-based chunk flushing needs mcap >= 1.5")
        try:
            self._file = open(self.path, "wb" if self._overwrite else "xb")
        except FileExistsError:
            self._state = "failed"
            raise RecordingError(f"{self.path}: already exists; a recording is never overwritten: record into another run directory") from None
        except OSError as exc:
            self._state = "failed"
            raise RecordingError(f"{self.path}: cannot create the recording: {exc.strerror or exc}") from None
        try:
            self._mcap = Writer(self._file, chunk_size=self._chunk_size, compression=_COMPRESSION[self._compression])
        except Exception as exc:  # noqa: BLE001 - mcap raises UnsupportedCompressionError without zstandard / lz4
            self._fail(exc, "starting the writer")
        self._state = "open"
        self._guard("writing the header", lambda: self._writer.start(profile="", library=f"tarc-hil {FORMAT}"))
        self._guard("writing metadata", lambda: self._writer.add_metadata(METADATA_RECORDING, {
            "format": FORMAT, "rig": self.rig, "flush_interval_ns": str(self._flush_interval_ns),
            "compression": self._compression}))
        self.flush()
        return self

    def __enter__(self) -> RecordingWriter:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def finish(self) -> WriterStats:
        """Write the last chunk, the summary and the footer; close the file. Returns the stats."""
        if self._state == "finished":
            return self.stats
        self._require_open()
        self._guard("finishing (summary and footer)", self._writer.finish)
        self._guard("flushing the file", self._flush_file)
        self._close_file(quiet=False)
        self._state = "finished"
        self.flushed = FlushMark(self.stats.messages, self._last_log_ns, self.flushed.flushes + 1, self._clock())
        return self.stats

    def close(self) -> None:
        """Finish an open recording; after a failure only release the file. Idempotent."""
        if self._state == "open":
            self.finish()
        elif self._state == "failed":
            self._close_file(quiet=True)

    @property
    def is_open(self) -> bool:
        return self._state == "open"

    @property
    def error(self) -> RecordingError | None:
        """The failure that stopped this writer (None while healthy)."""
        return self._error

    # --- adding -----------------------------------------------------------------------------

    def add_payload(self, stream: str, payload: bytes | bytearray | memoryview, t_recv_ns: int) -> bool:
        """Record a wire payload as received on ``hil/<rig>/<stream>`` at ``t_recv_ns``.

        Returns True if it decoded (typed channel), False if it went to ``recorder/undecodable``.
        """
        self._require_open()
        data = bytes(payload)
        topic = self._topic_of(stream)
        if topic is None:
            reason = RESERVED_STREAM if self._is_reserved(stream) else UNKNOWN_STREAM
            self._add_undecodable(stream, data, reason, f"no topic of the registry names stream {stream!r}", t_recv_ns)
            return False
        try:
            msg = decode(topic.model, data)
        except MessageRejected as exc:
            self._add_undecodable(stream, data, str(exc.reason), str(exc), t_recv_ns)
            return False
        self._write(stream, topic.model, data, t_recv_ns, msg.t_pub_ns, msg.seq)
        if self._foxglove and isinstance(msg, PlantTruth):
            self._add_truth_pose(msg, t_recv_ns)
        self._maybe_flush()
        return True

    def add_message(self, stream: str, msg: Header, t_recv_ns: int) -> bool:
        """Record a decoded message (encoded with ``harness.wire.encode``): lockstep runs, tests."""
        return self.add_payload(stream, encode(msg), t_recv_ns)

    def add_can_frame(self, *, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool,
                      direction: Literal["rx", "tx"], t_recv_ns: int, t_bus_ns: int | None = None,
                      dlc: int | None = None, is_fd: bool = False, is_remote_frame: bool = False,
                      channel: str = "", frame_index: int | None = None, cmd_seq: int | None = None) -> CanFrameRecord:
        """Record a CAN frame on ``can/frames`` (decoded with the decoder, if any). Returns the record.

        A frame that breaks the record's rules (id out of range, more than 64 bytes, …) raises
        RecordingError naming the value: the caller counts it as a bad frame.
        """
        self._require_open()
        raw = bytes(data)
        try:
            record = CanFrameRecord(
                t_bus_ns=t_recv_ns if t_bus_ns is None else t_bus_ns, arbitration_id=arbitration_id,
                is_extended_id=is_extended_id, is_fd=is_fd, is_remote_frame=is_remote_frame,
                dlc=len(raw) if dlc is None else dlc, data=list(raw), direction=direction, channel=channel,
                frame_index=frame_index, cmd_seq=cmd_seq)
        except ValueError as exc:
            raise RecordingError(f"CAN frame id={arbitration_id:#x} data={raw.hex()}: {exc}") from None
        if self._can_decoder is not None:
            try:
                decoded = self._can_decoder(arbitration_id, raw)
                if decoded is None:
                    self.stats.can_unknown += 1
                else:
                    signals = [CanSignal(name=str(n), value=_signal_value(n, v)) for n, v in decoded.signals.items()]
                    record = record.model_copy(update={"message": str(decoded.message), "signals": signals})
            except Exception as exc:  # noqa: BLE001 - the decoder is foreign code: its failure is data, not a crash
                record = record.model_copy(update={"decode_error": f"{type(exc).__name__}: {exc}"[:200]})
                self.stats.can_decode_errors += 1
        sequence = self._next_seq(CAN_FRAMES)
        self._write(CAN_FRAMES, CanFrameRecord, record.model_dump_json(exclude_none=True).encode(), t_recv_ns, record.t_bus_ns,
                    sequence)
        self.stats.can_frames += 1
        self._maybe_flush()
        return record

    def add_undecodable(self, stream: str, payload: bytes | bytearray | memoryview, reason: str, detail: str,
                        t_recv_ns: int) -> None:
        """Record a payload the caller could not use (e.g. a CAN frame payload that breaks the frame
        record's rules) on ``recorder/undecodable``, byte for byte, with the reason: kept and counted."""
        self._require_open()
        self._add_undecodable(stream, bytes(payload), reason, detail, t_recv_ns)

    def add_desired_path(self, path: Sequence[Sequence[float]], t_ns: int) -> None:
        """Record the desired path [(x_m, y_m, phi_rad), …] as a foxglove.PosesInFrame at t_ns."""
        self._require_open()
        try:
            msg = poses_in_frame(path, t_ns)
        except ValueError as exc:
            raise RecordingError(f"desired path: {exc}") from None
        self._write(FOXGLOVE_PATH, FOXGLOVE_MODELS[FOXGLOVE_PATH], msg.model_dump_json().encode(), t_ns, t_ns,
                    self._next_seq(FOXGLOVE_PATH))
        self._maybe_flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (name, str -> str map); written to the file at once."""
        self._require_open()
        values = {str(k): str(v) for k, v in data.items()}
        self._guard(f"writing metadata {name!r}", lambda: self._writer.add_metadata(name, values))
        self.stats.metadata += 1
        self._maybe_flush()

    def add_run_metadata(self, meta: RunMetadata) -> None:
        """The run's metadata records: run id and git commit, scenario, theory, packages, host."""
        for name, data in meta.records():
            self.add_metadata(name, data)

    def add_attachment(self, name: str, data: bytes, media_type: str, log_time_ns: int,
                       create_time_ns: int = 0) -> None:
        """An attachment (scenario file, DBC file, …): bytes and media type, written at once."""
        self._require_open()
        self._guard(f"writing attachment {name!r}", lambda: self._writer.add_attachment(
            create_time=create_time_ns, log_time=log_time_ns, name=name, media_type=media_type, data=bytes(data)))
        self.stats.attachments += 1
        self._maybe_flush()

    # --- flushing ---------------------------------------------------------------------------

    def poll(self) -> bool:
        """Flush if ``flush_interval_ns`` has passed since the last flush; True if it flushed.

        Call it whenever the owner is idle (e.g. after a queue read times out), at least once per
        flush interval, so that a quiet stream is on disk too.
        """
        self._require_open()
        return self._maybe_flush()

    def flush(self) -> FlushMark:
        """Close the chunk in progress and hand everything to the kernel (fsync if asked)."""
        self._require_open()
        self._guard("flushing a chunk", self._writer.flush)
        self._guard("flushing the file", self._flush_file)
        now = self._clock()
        self._last_flush_ns = now
        self.flushed = FlushMark(self.stats.messages, self._last_log_ns, self.flushed.flushes + 1, now)
        return self.flushed

    # --- internals --------------------------------------------------------------------------

    @property
    def _writer(self) -> Writer:
        assert self._mcap is not None
        return self._mcap

    def _require_open(self) -> None:
        if self._state == "open":
            return
        if self._state == "failed" and self._error is not None:
            raise RecordingError(f"{self.path}: the recording failed earlier and wrote nothing since: {self._error}")
        raise RecordingError(f"{self.path}: the recording is {self._state}, not open")

    def _fail(self, exc: BaseException, doing: str) -> None:
        cause = f"{exc.strerror} (errno {exc.errno})" if isinstance(exc, OSError) and exc.strerror else f"{type(exc).__name__}: {exc}"
        self._error = RecordingError(f"{self.path}: recording failed while {doing}: {cause}")
        self._state = "failed"
        self._close_file(quiet=True)
        raise self._error from None

    def _guard(self, doing: str, action: Callable[[], object]) -> None:
        try:
            action()
        except (OSError, ValueError) as exc:  # ValueError: I/O on a file closed underneath
            self._fail(exc, doing)

    def _flush_file(self) -> None:
        assert self._file is not None
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def _close_file(self, quiet: bool) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.close()
        except OSError as exc:
            if not quiet:
                self._file = None
                self._fail(exc, "closing the file")

    def _maybe_flush(self) -> bool:
        if self._clock() - self._last_flush_ns >= self._flush_interval_ns:
            self.flush()
            return True
        return False

    def _is_reserved(self, stream: str) -> bool:
        return stream in RESERVED_STREAMS or stream.split("/")[0] in ("recorder", "foxglove")

    def _topic_of(self, stream: str) -> Topic | None:
        """The registry's topic of a stream (``harness.wire.topics.topic_of_stream``), if recorded here."""
        if self._is_reserved(stream):
            return None
        t = topic_of_stream(stream)
        return t if t is not None and t.name in self._topics else None

    def _channel(self, stream: str, model: type[BaseModel]) -> int:
        cid = self._channels.get(stream)
        if cid is not None:
            return cid
        name, data = channel_schema(model)
        sid = self._schemas.get(name)
        if sid is None:
            sid = self._register(lambda: self._writer.register_schema(name=name, encoding="jsonschema", data=data),
                                 f"registering schema {name}")
            self._schemas[name] = sid
        topic = key(self.rig, stream)
        meta = {"stream": stream, "model": f"{model.__module__}.{model.__qualname__}"}
        cid = self._register(lambda: self._writer.register_channel(topic=topic, message_encoding="json",
                                                                   schema_id=sid, metadata=meta),
                             f"registering channel {topic}")
        self._channels[stream] = cid
        return cid

    def _register(self, action: Callable[[], int], doing: str) -> int:
        try:
            return action()
        except (OSError, ValueError) as exc:
            self._fail(exc, doing)
            raise  # unreachable: _fail raises

    def _write(self, stream: str, model: type[BaseModel], data: bytes, log_ns: int, pub_ns: int, seq: int) -> None:
        cid = self._channel(stream, model)
        self._guard(f"writing a message on {stream}", lambda: self._writer.add_message(
            channel_id=cid, log_time=log_ns, data=data, publish_time=pub_ns, sequence=seq & _U32))
        topic = key(self.rig, stream)
        self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1
        self._last_log_ns = log_ns if self._last_log_ns is None else max(self._last_log_ns, log_ns)

    def _next_seq(self, stream: str) -> int:
        n = self._seq.get(stream, 0)
        self._seq[stream] = n + 1
        return n

    def _add_undecodable(self, stream: str, data: bytes, reason: str, detail: str, t_recv_ns: int) -> None:
        rec = UndecodablePayload(stream=stream, reason=reason, detail=detail[:300], size_bytes=len(data),
                                 payload_b64=base64.b64encode(data).decode("ascii"))
        self._write(UNDECODABLE, UndecodablePayload, rec.model_dump_json().encode(), t_recv_ns, t_recv_ns,
                    self._next_seq(UNDECODABLE))
        self.stats.undecodable[stream] = self.stats.undecodable.get(stream, 0) + 1
        self._maybe_flush()

    def _add_truth_pose(self, truth: PlantTruth, t_recv_ns: int) -> None:
        try:
            converted = truth_to_foxglove(truth)
        except ValueError:
            self.stats.foxglove_skipped += 1  # the truth message itself is recorded; only the view is missing
            return
        if converted is None:
            return
        pose, tf = converted
        self._write(FOXGLOVE_POSE, FOXGLOVE_MODELS[FOXGLOVE_POSE], pose.model_dump_json().encode(), t_recv_ns,
                    truth.t_pub_ns, truth.seq)
        self._write(FOXGLOVE_TF, FOXGLOVE_MODELS[FOXGLOVE_TF], tf.model_dump_json().encode(), t_recv_ns,
                    truth.t_pub_ns, truth.seq)


def _signal_value(name: object, value: object) -> float:
    """A decoded signal as a finite float (bool/int/float); anything else is a decode error."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (int, float)) and math.isfinite(float(value)):
        return float(value)
    raise ValueError(f"signal {name!r}={value!r}: a decoded signal must be a finite number "
                     "(decode enumerated signals as their raw value)")
