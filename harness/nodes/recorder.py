"""The recorder node: every message of the rig (and the CAN frames) into DIR/run.mcap, crash-safe.

Ports: one subscription on ``hil/<rig>/**`` (not a plan port: it takes everything, FIFO). The
transport's callback only hands each sample to the executor's queue (``RealtimeExecutor.deliver``,
bounded at ``RECORDER_MAX_PENDING``); a sample pushed out of a full queue is counted
(``recorder_dropped`` in the recorder's NodeStats counters, ``rejected['**']['overflow']``, and
the ``tarc_hil.recorder`` metadata record at the end): nothing is lost silently.

What it writes (``harness.record.RecordingWriter``): every payload as received — ``log_time`` =
receive time, ``publish_time`` = the sender's ``t_pub_ns``, ``sequence`` = ``seq``; payloads on
``can/frames`` (the bridge's frames, a JSON object per frame: ``arbitration_id``, ``data`` as a
list of bytes or a hex string, ``is_extended_id``, ``direction``, optionally ``t_bus_ns``,
``dlc``, ``is_fd``, ``is_remote_frame``, ``channel``) through ``add_can_frame`` with the signals
decoded by the DBC (``can_bridge/tarc_pioneer.dbc``); metadata (resolved scenario, packages, host,
git commit at configure; the theory results again when the ``run_end`` event arrives: the last
record of a name is the one that counts); attachments (DIR/scenario.toml, DIR/plan.json, the DBC);
the desired path as ``foxglove.PosesInFrame`` (sampled from the scenario's reference).

Lifecycle: the file is created in ``configure`` (an unwritable path or a full disk is a
RecordingError there: the node exits with code 1 before it is ready and the run fails loudly);
``poll()`` runs every 0.2 s so chunks are flushed at least every 0.5 s (the writer's interval).
The recorder does *not* stop on the orchestrator's ``stop`` event: it stops 0.2 s after it has
recorded the ``run_end`` event (so the recording holds every fact of the run), on SIGINT/SIGTERM,
or when the orchestrator's token goes away. Its own ``stopping`` event and final NodeStats are
written into the file directly (they are published after the subscription stops being read), then
the file is finished (summary, footer). A recording failure at any time (full disk, I/O error)
stops the node with the error: exit code 1, an ``error`` event naming the file and the cause.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import Any

from controller.errors import RecordingError
from harness.nodes.base import NodeBase
from harness.record import CAN_FRAMES, DecodedFrame, RecordingWriter, RunMetadata
from harness.record.channels import METADATA_THEORY, RESERVED_STREAMS
from harness.record.foxglove import desired_path
from harness.record.provenance import git_commit
from harness.run.host import host_info, package_versions
from harness.scenario import dumps_scenario
from harness.transport.base import Sample
from harness.wire.codec import MessageRejected, decode
from harness.wire.enums import Counter, EventKind, RejectReason, Role
from harness.wire.messages import Event, Header
from harness.wire.topics import ALL_TOPICS, EVENTS, Qos, hears_key, key, stream_of

RECORDING_FILE = "run.mcap"
POLL_PERIOD_NS = 200_000_000
LINGER_NS = 200_000_000
"""After the run_end event: what is still in flight reaches the file before it is finished."""
RECORDED_PACKAGES = ("tarc-hil", "eclipse-zenoh", "numpy", "scipy", "pydantic", "python-can", "cantools", "mcap",
                     "zstandard", "matplotlib", "foxglove-sdk")
ALL_STREAMS = "**"
"""The stream key under which the recorder counts what it lost before the writer (queue overflow)."""


def dbc_decoder() -> Any:
    """(arbitration_id, data) -> DecodedFrame | None from the project's DBC (numeric signal values)."""
    from can_bridge.frames import load_database

    db = load_database()

    def decode_frame(arbitration_id: int, data: bytes) -> DecodedFrame | None:
        try:
            msg = db.get_message_by_frame_id(arbitration_id)
        except KeyError:
            return None
        values = msg.decode(data, decode_choices=False, scaling=True)
        return DecodedFrame(message=msg.name, signals={str(k): float(v) for k, v in values.items()})

    return decode_frame


def can_frame_fields(payload: bytes) -> dict[str, Any]:
    """The keyword arguments of ``RecordingWriter.add_can_frame`` from a ``can/frames`` payload.

    Raises ValueError naming the field and the rule when the payload is not such a frame."""
    try:
        obj = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise ValueError(f"must be a JSON object, got {type(obj).__name__}")
    fid = obj.get("arbitration_id")
    if not isinstance(fid, int) or isinstance(fid, bool):
        raise ValueError(f"arbitration_id={fid!r}: must be an integer")
    data = obj.get("data")
    if isinstance(data, str):
        try:
            raw = bytes.fromhex(data)
        except ValueError:
            raise ValueError(f"data={data[:40]!r}: a string must be hex digits") from None
    elif isinstance(data, list) and all(isinstance(b, int) and not isinstance(b, bool) and 0 <= b <= 255 for b in data):
        raw = bytes(data)
    else:
        raise ValueError(f"data={str(data)[:40]}: must be a list of bytes 0..255 or a hex string")
    direction = obj.get("direction", "rx")
    if direction not in ("rx", "tx"):
        raise ValueError(f"direction={direction!r}: must be 'rx' or 'tx'")
    out: dict[str, Any] = {"arbitration_id": fid, "data": raw, "direction": direction,
                           "is_extended_id": bool(obj.get("is_extended_id", False))}
    t_bus = obj.get("t_bus_ns", obj.get("t_sample_ns"))
    if t_bus is not None:
        if not isinstance(t_bus, int) or isinstance(t_bus, bool) or t_bus < 0:
            raise ValueError(f"t_bus_ns={t_bus!r}: must be an integer >= 0")
        out["t_bus_ns"] = t_bus
    for name, kind in (("dlc", int), ("is_fd", bool), ("is_remote_frame", bool), ("channel", str)):
        if name in obj:
            if not isinstance(obj[name], kind) or (kind is int and isinstance(obj[name], bool)):
                raise ValueError(f"{name}={obj[name]!r}: must be {kind.__name__}")
            out[name] = obj[name]
    for name in ("frame_index", "cmd_seq"):  # a TorqueCmd frame the bridge sent: which command it carried
        v = obj.get(name)
        if v is not None:
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ValueError(f"{name}={v!r}: must be an integer >= 0 (or absent)")
            out[name] = v
    return out


RECORDER_MAX_PENDING = 200_000
"""The recorder's queue bound, 20 times a node's: a recorder that the real-time loop leaves without CPU
(the loop's nodes at SCHED_FIFO keep every CPU busy, as a 1 kHz run over CAN on two CPUs does) holds
what arrives until the loop stops and it catches up, rather than losing it. About 20 s of every
stream of a 1 kHz run (~10 000 messages/s), ~600 bytes each queued: ~120 MB at most."""
RECORDER_WAKE_PERIOD_NS = 20_000_000
"""The recorder takes its samples in batches, waking every 20 ms rather than for each sample
(``RealtimeExecutor``'s ``wake_period_ns``): three alternating pairs of default 20 s runs gave the
recorder 0.252-0.308 CPU waking per sample and 0.197-0.215 so (``stalls.cpu_use``). A recording
loses nothing by the wait: every sample keeps its receive time, and what is queued at a stop is
handed over before the recorder stops."""


class RecorderNode(NodeBase):
    role = Role.RECORDER
    max_pending = RECORDER_MAX_PENDING
    wake_period_ns = RECORDER_WAKE_PERIOD_NS

    def on_configure(self) -> None:
        run_dir = self.ctx.run_dir if self.ctx.run_dir is not None else Path.cwd()
        self.path = Path(run_dir) / RECORDING_FILE
        self.run_end_seen = False
        self._closing = False
        self.dropped = 0
        topics = [t for t in ALL_TOPICS if t.name not in RESERVED_STREAMS]
        self.writer = RecordingWriter(self.path, rig=self.rig, topics=topics, can_decoder=dbc_decoder(),
                                      clock=self.clock.now_ns)
        self.writer.open()  # RecordingError (unwritable path, full disk): the node exits before it is ready
        now = self.now()
        host = host_info()
        self.writer.add_run_metadata(RunMetadata(
            run_id=self.ctx.run_id or "", scenario=self.sc.model_dump(mode="json"), theory=None,
            packages=package_versions(RECORDED_PACKAGES),
            host={"hostname": socket.gethostname(), "cpus": host.cpus, "python": host.python,
                  "platform": host.platform, "load_average_start": host.load_average_start},
            git_commit=git_commit(), extra={"recorder_pid": str(self.ctx.pid or ""), "run_dir": str(run_dir)}))
        self._attach(Path(run_dir), now)
        path = desired_path(self.sc)
        if path is not None:
            self.writer.add_desired_path(path, now)
        self.writer.flush()
        self._handler = self._on_samples
        executor = self.executor
        handler = self._handler
        self._handles.append(self.transport.subscribe(key(self.rig, ALL_STREAMS),
                                                      lambda s: executor.deliver(handler, s)))
        self._handles.append(self.transport.subscribe(hears_key(self.rig, self.name), lambda s: None))  # see ready
        self.every(POLL_PERIOD_NS, self._poll)

    def _attach(self, run_dir: Path, now: int) -> None:
        from can_bridge.frames import DBC_PATH

        scenario_file = run_dir / "scenario.toml"
        try:
            text = scenario_file.read_bytes()
        except OSError:
            text = dumps_scenario(self.sc).encode("utf-8")
        self.writer.add_attachment("scenario.toml", text, "application/toml", now)
        plan = run_dir / "plan.json"
        if plan.is_file():
            self.writer.add_attachment("plan.json", plan.read_bytes(), "application/json", now)
        self.writer.add_attachment(DBC_PATH.name, DBC_PATH.read_bytes(), "application/vnd.dbc", now)

    def describe(self) -> str:
        return f"role=recorder file={self.path}"

    # ------------------------------------------------------------------ recording
    def _on_samples(self, samples: list[Sample]) -> None:
        lost = self.executor.overflowed(self._handler)
        if lost:
            self.dropped += lost
            self.counters.count(Counter.RECORDER_DROPPED, lost)
            self.counters.received(ALL_STREAMS, lost)
            self.counters.rejected(ALL_STREAMS, RejectReason.OVERFLOW, lost)
            self.log.warning("recorder: %d sample(s) lost in a full queue (counted)", lost)
        w = self.writer
        rig = self.rig
        for s in samples:
            stream = stream_of(s.key, rig)
            self.counters.received(stream)
            if stream == CAN_FRAMES:
                self._can_frame(s)
                continue
            if not w.add_payload(stream, s.payload, s.t_recv_ns):
                self.counters.count(Counter.RECORDER_UNDECODABLE)
            elif stream == EVENTS.name and b"run_end" in s.payload:
                self._maybe_run_end(s.payload)
        self._update_counters()

    def _can_frame(self, s: Sample) -> None:
        try:
            fields = can_frame_fields(s.payload)
            self.writer.add_can_frame(t_recv_ns=s.t_recv_ns, **fields)
        except (ValueError, RecordingError) as exc:
            if not self.writer.is_open:
                raise
            self.counters.count(Counter.RECORDER_BAD_CAN)
            self.writer.add_undecodable(CAN_FRAMES, s.payload, "bad_can_frame", str(exc), s.t_recv_ns)

    def _maybe_run_end(self, payload: bytes) -> None:
        try:
            ev = decode(Event, payload)
        except MessageRejected:
            return
        if ev.kind != EventKind.RUN_END or ev.node != Role.ORCHESTRATOR or self.run_end_seen:
            return
        self.run_end_seen = True
        if ev.end is not None:
            self.writer.add_metadata(METADATA_THEORY, {"json": json.dumps(ev.end.theory, sort_keys=True,
                                                                          allow_nan=False, default=str)})
        self.writer.flush()
        self.executor.call_at(self.now() + LINGER_NS, lambda now: self.request_stop("run_end recorded"))

    def _poll(self, now: int) -> None:
        self.writer.poll()
        self._update_counters()

    def _update_counters(self) -> None:
        c = self.counters
        for name, value in ((Counter.RECORDED, self.writer.stats.messages),
                            (Counter.RECORDER_FLUSHED, self.writer.flushed.messages)):
            delta = value - c.get(name)
            if delta:
                c.count(name, delta)

    # ------------------------------------------------------------------ lifecycle
    def _on_events(self, samples: list[Sample]) -> None:
        """As every node, except that ``stop`` does not stop the recorder (``run_end`` does)."""
        keep = []
        for sample in samples:
            try:
                ev = decode(Event, sample.payload)
            except MessageRejected:
                keep.append(sample)
                continue
            if ev.kind == EventKind.STOP and ev.node != self.name:
                self.counters.received(EVENTS.name)
                continue
            keep.append(sample)
        super()._on_events(keep)

    def put(self, stream: str, msg: Header, qos: Qos | None = None) -> None:
        """Publish; while stopping, also write the message into the file (nobody reads the queue then)."""
        if self._closing and self.writer.is_open:
            self.writer.add_message(stream, msg, self.now())
        super().put(stream, msg, qos)

    def deactivate(self) -> None:
        self._closing = True
        super().deactivate()

    def shutdown(self) -> None:
        """Shut down as every node, then finish the file (summary, footer); RecordingError if that fails."""
        try:
            super().shutdown()
        finally:
            self._finish()

    def _finish(self) -> None:
        w = getattr(self, "writer", None)
        if w is None or not w.is_open:
            if w is not None:
                w.close()
            return
        self._update_counters()
        st = w.stats
        w.add_metadata("tarc_hil.recorder", {
            "finished": "true", "messages": str(st.messages), "dropped": str(self.dropped),
            "undecodable": str(sum(st.undecodable.values())), "can_frames": str(st.can_frames),
            "run_end_recorded": str(self.run_end_seen).lower(), "stop_cause": self.stop_cause or "",
        })
        w.finish()  # RecordingError (full disk, I/O error): the node exits with code 1
        self.log.info("recorder: %s finished: %d messages, %d dropped, %d undecodable", self.path, st.messages,
                      self.dropped, sum(st.undecodable.values()))
