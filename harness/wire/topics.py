"""The topic registry: every stream under hil/<rig>/, its message model and its quality of service.

Key expressions are ``hil/<rig>/<stream>`` (DESIGN §3). Which node publishes and which consumes
each stream is not a property of the topic but of a run's wiring: ``harness.run.plan.RunPlan``.
Liveliness tokens are ``hil/<rig>/alive/<node>``.

Links (``harness.nodes.link``) add their own streams under ``hil/<rig>/link/<name>/``: ``times``
(LinkTimes) and ``stats`` (LinkStats), and the raw keys of the ports they impair,
``link/<name>/raw/<topic>`` (the producer publishes there, the link forwards to ``<topic>``):
``topic_of_stream`` knows all three.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from enum import StrEnum

from harness.wire.messages import (
    CanFrameMessage,
    CanStatus,
    ClockEcho,
    ClockProbe,
    CommandApplied,
    ControllerTelemetry,
    Event,
    Header,
    LinkStats,
    LinkTimes,
    NodeStats,
    PlantTruth,
    TorqueCommand,
    WheelSensors,
)


class Qos(StrEnum):
    """Delivery class of a publisher (the transport maps it onto its own settings).

    CONTROL: control traffic — drop under congestion, real-time priority, no batching.
    LIFECYCLE: heartbeats and events sent from inside a loop — drop under congestion (a heartbeat
    repeats; a put never stalls the loop), high priority, no batching.
    RELIABLE: block rather than drop — only outside every loop (the final NodeStats, the
    ``stopping``/``error`` events at shutdown, the orchestrator's events).
    """

    CONTROL = "control"
    LIFECYCLE = "lifecycle"
    RELIABLE = "reliable"


@dataclass(frozen=True)
class Topic:
    """A stream relative to hil/<rig>/: its name, message model, publisher QoS and meaning.

    A name holding one ``*`` segment is a family with one stream per node or link
    (``stats/<node>``, ``link/<name>/times``).
    """

    name: str
    model: type[Header]
    qos: Qos
    doc: str

    def stream(self, node: str | None = None) -> str:
        """The concrete stream: the name itself, or ``stats/<node>`` (``link/<link>/times``) for a family."""
        if "*" in self.name.split("/"):
            if not node:
                raise ValueError(f"topic {self.name} needs a node name")
            return "/".join(node if part == "*" else part for part in self.name.split("/"))
        return self.name


SENSORS = Topic("sensors/wheels", WheelSensors, Qos.CONTROL, "encoder reading at the sensing rate")
CMD = Topic("cmd/wheel_torque", TorqueCommand, Qos.CONTROL, "torque per wheel, once per controller sample")
TRUTH = Topic("plant/truth", PlantTruth, Qos.CONTROL, "ground truth at the sensing rate, evaluation only")
APPLIED = Topic("plant/applied", CommandApplied, Qos.CONTROL, "one per command the plant applied")
TELEMETRY = Topic("controller/telemetry", ControllerTelemetry, Qos.CONTROL, "what the law computed, once per sample")
EVENTS = Topic("events", Event, Qos.LIFECYCLE, "lifecycle, faults and run facts")
STATS = Topic("stats/*", NodeStats, Qos.LIFECYCLE, "per-node counters: heartbeat every 0.2 s and a final one")
CLOCK_PROBE = Topic("clock/probe/*", ClockProbe, Qos.LIFECYCLE,
                    "clock exchange before start: probes to server <node> (harness.wire.clock_sync)")
CLOCK_ECHO = Topic("clock/echo/*", ClockEcho, Qos.LIFECYCLE, "clock exchange before start: answers to client <node>")
CAN_FRAMES = Topic("can/frames", CanFrameMessage, Qos.CONTROL, "every CAN frame the bridge sent or received (recording)")
CAN_STATUS = Topic("can/status/*", CanStatus, Qos.LIFECYCLE, "per CAN node: bus and frame counters, with each heartbeat")

TOPICS: tuple[Topic, ...] = (SENSORS, CMD, TRUTH, APPLIED, TELEMETRY, EVENTS, STATS, CLOCK_PROBE, CLOCK_ECHO)
"""Every topic of the plant–controller loop (the only list; the link topics are ``LINK_TOPICS``, the
CAN link's ``CAN_TOPICS``)."""

LINK_TIMES = Topic("link/*/times", LinkTimes, Qos.LIFECYCLE,
                   "per-message send/arrival times through a link, batched (every 0.1 s and at stop)")
LINK_STATS = Topic("link/*/stats", LinkStats, Qos.LIFECYCLE, "a link's counters per direction (heartbeat and final)")
LINK_TOPICS: tuple[Topic, ...] = (LINK_TIMES, LINK_STATS)
"""The streams of a link in the loop (``harness.nodes.link``), one family per link name."""

CAN_TOPICS: tuple[Topic, ...] = (CAN_STATUS,)
"""The recorded-as-is streams of a run over CAN (``harness.nodes.bridge``, the plant's CAN front)."""

RECORDER_OWN: tuple[Topic, ...] = (CAN_FRAMES,)
"""Streams the collector and ``topic_of_stream`` decode like any other but the recorder writes itself
(``harness.record.channels.RESERVED_STREAMS``): it re-records each ``can/frames`` payload as its CAN
frame record with the signals decoded from the DBC. So they are not in ``ALL_TOPICS``."""

ALL_TOPICS: tuple[Topic, ...] = TOPICS + LINK_TOPICS + CAN_TOPICS
"""Every topic a run may carry and a recording holds as published (``RECORDER_OWN`` besides)."""

LINK_IMPAIRABLE: dict[str, Topic] = {"sensors": SENSORS, "commands": CMD}
"""A link direction -> the topic it impairs."""

ALIVE = "alive"
"""Liveliness tokens: hil/<rig>/alive/<node>."""

_BY_NAME = {t.name: t for t in ALL_TOPICS + RECORDER_OWN}
_FAMILIES = [(t.name.split("/"), t) for t in ALL_TOPICS if "*" in t.name.split("/")]
LINK_PREFIX = "link"
RAW = "raw"


@functools.lru_cache(maxsize=4096)
def topic_of_stream(stream: str) -> Topic | None:
    """The Topic of a concrete stream, None if unknown: 'stats/plant' -> STATS, 'link/wan/times' ->
    LINK_TIMES, and a link's raw key 'link/wan/raw/sensors/wheels' -> SENSORS."""
    t = _BY_NAME.get(stream)
    if t is not None:
        return t
    parts = stream.split("/")
    if len(parts) > 3 and parts[0] == LINK_PREFIX and parts[2] == RAW and parts[1]:
        inner = _BY_NAME.get("/".join(parts[3:]))
        return inner if inner is not None and inner in LINK_IMPAIRABLE.values() else None
    for pattern, topic in _FAMILIES:
        if len(pattern) == len(parts) and all(p == "*" and q != "" or p == q for p, q in zip(pattern, parts)):
            return topic
    return None


def link_raw_stream(link: str, topic: Topic) -> str:
    """The raw key a link takes ``topic`` from: 'link/<link>/raw/<topic>' (the producer publishes there)."""
    return f"{LINK_PREFIX}/{link}/{RAW}/{topic.name}"


def key(rig: str, stream: str) -> str:
    """Key expression hil/<rig>/<stream>."""
    return f"hil/{rig}/{stream}"


def stream_of(key_expr: str, rig: str) -> str:
    """'hil/<rig>/sensors/wheels' -> 'sensors/wheels'; a stream already relative is returned as is."""
    prefix = f"hil/{rig}/"
    return key_expr.removeprefix(prefix)


HEARS_ROOT = "hil-hears"


def hears_key(rig: str, node: str) -> str:
    """hil-hears/<rig>/<node>: a key only ``node`` subscribes to, outside hil/<rig>/** so no
    subscription of the rig covers it. A session that knows a subscriber of it has ``node``'s own
    declaration, so its puts reach ``node`` (the router forwards nothing between peers until their
    direct link is up: the first puts of a fresh peer went unrecorded)."""
    return f"{HEARS_ROOT}/{rig}/{node}"


def alive_key(rig: str, node: str) -> str:
    """Liveliness token key of a node: hil/<rig>/alive/<node>."""
    return key(rig, f"{ALIVE}/{node}")
