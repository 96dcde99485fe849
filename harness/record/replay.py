"""Replaying a recording: its messages republished with their recorded timing, and its measured delays.

``replay_plan(rec, streams, speed)``: the recorded messages of some streams as (offset_ns, stream,
payload) in log-time order, offset_ns = (log_time − first log_time) / speed — the recorded
*receive* timing (what a subscriber of the recording saw), scaled. Payloads are the recorded bytes,
unchanged (a controller under test decodes the very messages the recorded one got).

``replay(plan, transport, rig)``: publishes each payload on ``hil/<rig>/<stream>`` (the topic's
QoS) at t_start + offset_ns. The clock and the wait are injected (``now_ns``, ``sleep_until``), so
the same loop runs on CLOCK_MONOTONIC (``tarc-hil replay``) and on a simulated clock (tests).
A message that is due while the loop is behind is sent at once (never dropped) and counted ``late``.

``recorded_delays(rec)``: the measured per-message delays of a recording, for
``--link trace:RUN.mcap`` (``harness.impairment.DelayTrace.from_measured``):

- ``commands``: per TorqueCommand seq (first to last recorded), t_pub → applied at the plant:
  CommandApplied.t_sample_ns − cmd_t_pub_ns (one host clock); None for a command never applied
  (lost, rejected or superseded);
- ``sensors``: per WheelSensors seq, t_pub → received by the recorder: log_time − publish_time
  (one hop to a subscriber on the same network; the controller's own receive time is not on the
  wire); None for a seq the recording lacks.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from controller.errors import ConfigError
from harness.record.channels import RESERVED_STREAMS
from harness.record.reader import Recording
from harness.transport.base import Transport
from harness.wire.messages import CommandApplied, TorqueCommand
from harness.wire.topics import CMD, EVENTS, SENSORS, Qos, key, topic_of_stream


@dataclass(frozen=True)
class ReplayItem:
    offset_ns: int
    stream: str
    payload: bytes
    log_time_ns: int


@dataclass
class ReplayStats:
    sent: dict[str, int] = field(default_factory=dict)
    late: int = 0
    max_lateness_ns: int = 0

    @property
    def total(self) -> int:
        return sum(self.sent.values())


DEFAULT_STREAMS = (SENSORS.name,)
"""What ``tarc-hil replay`` republishes by default: the sensor data (to drive a controller under test)."""


def replay_plan(rec: Recording, streams: Sequence[str] | None = None, speed: float = 1.0) -> list[ReplayItem]:
    """The messages of ``streams`` (default ``DEFAULT_STREAMS``; ``["*"]``: every wire stream) in
    log-time order with their offsets scaled by 1/``speed`` (module docstring)."""
    if not (speed > 0 and speed < float("inf")):
        raise ConfigError("--speed", speed, "must be a finite number > 0 (1 = recorded timing, 2 = twice as fast)")
    available = sorted(s for s in rec.per_stream if s not in RESERVED_STREAMS and topic_of_stream(s) is not None)
    wanted = list(DEFAULT_STREAMS if not streams else streams)
    if "*" in wanted and wanted != ["*"]:
        raise ConfigError("--topics", wanted, "must be '*' alone (every wire stream) or streams without '*'")
    if wanted == ["*"]:
        wanted = available
    missing = [s for s in wanted if s not in available]
    if missing:
        records = [s for s in missing if s in rec.per_stream]
        why = (f"; {', '.join(records)}: recorded, but as the recorder's own records, not wire messages"
               if records else "")
        raise ConfigError("--topics", missing, f"must be wire streams recorded in {rec.path} (replayable there: "
                                               f"{', '.join(available)}{why})")
    items: list[ReplayItem] = []
    first: int | None = None
    for raw in rec.raw_messages(wanted):
        first = raw.log_time_ns if first is None else first
        offset_ns = (raw.log_time_ns - first) / speed
        if offset_ns == float("inf"):  # a speed so small that the recorded offset overflows a float
            raise ConfigError("--speed", speed, f"must be large enough that the recorded offsets scaled by 1/speed "
                                                f"stay finite (the offset {(raw.log_time_ns - first) / 1e9:g} s in "
                                                f"{rec.path} is infinite at this speed)")
        items.append(ReplayItem(int(round(offset_ns)), raw.stream, raw.data, raw.log_time_ns))
    return items


STOP_POLL_NS = 200_000_000
"""How long ``replay`` waits for a message at a time before it looks at ``stop`` again (a message due
minutes ahead, at a low --speed or on a sparse stream, must not hold off SIGINT)."""


def _sleep_until(t_ns: int) -> None:
    while True:
        dt = t_ns - time.monotonic_ns()
        if dt <= 0:
            return
        time.sleep(min(dt / 1e9, 0.5))


def replay(items: Sequence[ReplayItem], transport: Transport, rig: str, *,
           now_ns: Callable[[], int] = time.monotonic_ns, sleep_until: Callable[[int], None] = _sleep_until,
           stop: Callable[[], bool] = lambda: False) -> ReplayStats:
    """Publish ``items`` on ``hil/<rig>/<stream>`` at their offsets from now (module docstring)."""
    pubs = {}
    for s in sorted({i.stream for i in items}):
        topic = topic_of_stream(s)
        qos = topic.qos if topic is not None else Qos.RELIABLE
        pubs[s] = transport.publisher(key(rig, s), Qos.RELIABLE if s == EVENTS.name else qos)
    stats = ReplayStats()
    t0 = now_ns()
    for item in items:
        if stop():
            break
        due = t0 + item.offset_ns
        while not stop() and now_ns() < due:  # in slices: a stop (SIGINT) while waiting ends the wait
            sleep_until(min(due, now_ns() + STOP_POLL_NS))
        if stop():
            break
        late = now_ns() - due
        if late > 1_000_000:
            stats.late += 1
        stats.max_lateness_ns = max(stats.max_lateness_ns, late)
        pubs[item.stream].put(item.payload)
        stats.sent[item.stream] = stats.sent.get(item.stream, 0) + 1
    return stats


@dataclass(frozen=True)
class RecordedDelays:
    """Measured per-message delays of a recording, s (None: that message has no measurement)."""

    sensors: list[float | None]
    commands: list[float | None]

    def of(self, direction: str) -> list[float | None]:
        if direction not in ("sensors", "commands"):
            raise ConfigError("trace direction", direction, "must be 'sensors' or 'commands'")
        return self.sensors if direction == "sensors" else self.commands


def recorded_delays(rec: Recording) -> RecordedDelays:
    """The sensor and command delays of a recording (module docstring)."""
    sensors: dict[int, float] = {}
    for raw in rec.raw_messages([SENSORS.name]):
        sensors.setdefault(raw.sequence, (raw.log_time_ns - raw.publish_time_ns) / 1e9)
    applied: dict[int, float] = {}
    cmd_seqs: set[int] = set()
    for r in rec.messages():
        if isinstance(r.msg, CommandApplied):
            applied.setdefault(r.msg.cmd_seq, (r.msg.t_sample_ns - r.msg.cmd_t_pub_ns) / 1e9)
        elif isinstance(r.msg, TorqueCommand) and r.stream == CMD.name:
            cmd_seqs.add(r.msg.seq)
    cmd_seqs |= set(applied)

    def series(d: dict[int, float], seqs: set[int]) -> list[float | None]:
        if not seqs:
            return []
        return [d.get(k) for k in range(min(seqs), max(seqs) + 1)]

    return RecordedDelays(sensors=series(sensors, set(sensors)), commands=series(applied, cmd_seqs))
