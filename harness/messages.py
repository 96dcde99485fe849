"""Wire messages (DESIGN §3): pydantic models, JSON on the wire, integer-ns timestamps.

Every message carries ``seq`` (per publisher, from 0), ``t_sample_ns`` (when the quantity was
sampled) and ``t_pub_ns`` (when it was sent), integer nanoseconds of ``time.monotonic_ns()``
(CLOCK_MONOTONIC) on one host. Commands also carry the ``meas_seq``/``meas_t_sample_ns`` of the
measurement they answer, so loop latency and effective delay are measured, never assumed.
Their JSON Schema doubles as the MCAP schema (Foxglove reads recordings directly).

Decoding is strict: invalid JSON, schema violations, NaN/inf and wrong dimensions are rejected
with ``MessageRejected`` carrying a short ``reason`` used as the per-topic counter key.
Consumers also apply ``check_not_future`` (reason ``future_timestamp``) and a ``SeqGuard``
(``stale_seq``, resynchronising after ``resync_after`` consecutive stale messages).
"""

from __future__ import annotations

import json
import math
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from controller.errors import TransportError

_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class MessageRejected(TransportError):
    """A payload that must not be applied. ``reason`` is a short counter key."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


class Header(BaseModel):
    model_config = _STRICT
    seq: int = Field(ge=0, description="per-publisher sequence number, from 0")
    t_sample_ns: int = Field(ge=0, description="when the quantity was sampled, monotonic ns")
    t_pub_ns: int = Field(ge=0, description="when the message was published, monotonic ns")


def _finite_list(v: list[float]) -> list[float]:
    for x in v:
        if not math.isfinite(x):
            raise ValueError("values must be finite")
    return v


class WheelSensors(Header):
    """hil/<rig>/sensors/wheels: encoder positions only (quantised), rad; ticks as integers."""

    q_rad: list[float]
    ticks: list[int]
    _v = field_validator("q_rad")(_finite_list)


class TorqueCommand(Header):
    """hil/<rig>/cmd/wheel_torque: torque per axis, N·m, answering measurement meas_seq."""

    tau_nm: list[float]
    meas_seq: int = Field(ge=0)
    meas_t_sample_ns: int = Field(ge=0)
    _v = field_validator("tau_nm")(_finite_list)


class PlantTruth(Header):
    """hil/<rig>/plant/truth: ground truth for evaluation only (never used by the controller).

    held_cmd_seq / held_meas_t_sample_ns: the command being applied at t_sample_ns (-1 if
    none yet) and the sample time of the measurement behind it; age = t_sample_ns - that.
    """

    q_rad: list[float]
    qdot_rad_s: list[float]
    pose: list[float] | None = Field(None, description="x_m, y_m, phi_rad (WMR)")
    tau_applied_nm: list[float]
    saturated: list[bool]
    held_cmd_seq: int = -1
    held_meas_t_sample_ns: int = -1
    watchdog_tripped: bool = False
    _v = field_validator("q_rad", "qdot_rad_s", "tau_applied_nm")(_finite_list)


class CommandApplied(Header):
    """hil/<rig>/plant/applied: the plant applied command cmd_seq at t_sample_ns."""

    cmd_seq: int = Field(ge=0)
    meas_seq: int = Field(ge=0)
    meas_t_sample_ns: int = Field(ge=0)
    cmd_t_pub_ns: int = Field(ge=0)


class ControllerTelemetry(Header):
    """hil/<rig>/controller/telemetry: what the law computed at sample t_sample_ns."""

    meas_seq: int
    q_ref_rad: list[float]
    e_rad: list[float]
    edot_hat_rad_s: list[float]
    qdot_hat_rad_s: list[float]
    qddot_hat_rad_s2: list[float]
    tau_nm: list[float]
    s: list[float] | None = None
    c_hat: float | None = None
    du: list[float] | None = None
    compute_time_ns: int = Field(ge=0)
    deadline_misses: int = Field(ge=0)
    stale_measurement: bool = False


class NodeStats(Header):
    """hil/<rig>/stats/<node>: per-topic counters, published periodically and at shutdown."""

    node: str
    sent: dict[str, int] = Field(default_factory=dict)
    received: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, dict[str, int]] = Field(default_factory=dict, description="topic -> reason -> count")
    counters: dict[str, int] = Field(
        default_factory=dict,
        description="node-level counts: overruns, deadline_misses, stale_measurement, watchdog_trips, …",
    )
    pid: int | None = Field(None, description="OS process id of the node")
    final: bool = False


class Event(Header):
    """hil/<rig>/events: lifecycle and fault events (ready, stopping, watchdog, error…)."""

    node: str
    kind: str
    detail: str = ""


M = TypeVar("M", bound=BaseModel)


def encode(msg: BaseModel) -> bytes:
    """JSON bytes of a message."""
    return msg.model_dump_json().encode("utf-8")


def decode(model: type[M], payload: bytes | bytearray | memoryview, n: int | None = None) -> M:
    """Parse and validate a payload; raise MessageRejected(reason, detail) on any problem.

    n: expected dimension of the vector fields (q_rad, tau_nm, …), checked when given.
    """
    raw = bytes(payload)
    try:
        obj: Any = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MessageRejected("invalid_json", str(exc)[:120]) from None
    if not isinstance(obj, dict):
        raise MessageRejected("schema", f"top level must be an object, got {type(obj).__name__}")
    try:
        msg = model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        loc = ".".join(str(p) for p in first.get("loc", ()))
        reason = "non_finite" if "finite" in str(first.get("msg", "")) else "schema"
        raise MessageRejected(reason, f"{loc}: {first.get('msg')}") from None
    if n is not None:
        for name in _VECTOR_FIELDS.get(model.__name__, ()):
            v = getattr(msg, name)
            if v is not None and len(v) != n:
                raise MessageRejected("dimension", f"{name} has {len(v)} entries, expected {n}")
    return msg


_VECTOR_FIELDS: dict[str, tuple[str, ...]] = {
    "WheelSensors": ("q_rad", "ticks"),
    "TorqueCommand": ("tau_nm",),
    "PlantTruth": ("q_rad", "qdot_rad_s", "tau_applied_nm"),
}


FUTURE_TOLERANCE_NS = 1_000_000_000
"""A timestamp later than the receiver's now + this (after the clock offset) is rejected."""


def check_not_future(msg: Header, now_ns: int, offset_ns: int = 0,
                     tolerance_ns: int = FUTURE_TOLERANCE_NS) -> None:
    """Raise MessageRejected('future_timestamp') if ``msg`` claims a time in the future.

    Rule: ``t_sample_ns + offset_ns > now_ns + tolerance_ns`` is rejected; for a TorqueCommand
    ``meas_t_sample_ns`` is checked too (it is the plant's own clock, so without the offset).
    ``offset_ns`` maps the sender's clock onto the receiver's (0 on one host / network namespaces
    sharing CLOCK_MONOTONIC). A poisoned far-future time would otherwise block every later
    message (the plant rejects commands answering a measurement older than the held one).
    """
    limit = now_ns + tolerance_ns
    if msg.t_sample_ns + offset_ns > limit:
        raise MessageRejected("future_timestamp", f"t_sample_ns {msg.t_sample_ns} + offset {offset_ns} > now {now_ns} + {tolerance_ns}")
    if isinstance(msg, TorqueCommand) and msg.meas_t_sample_ns > limit:
        raise MessageRejected("future_timestamp", f"meas_t_sample_ns {msg.meas_t_sample_ns} > now {now_ns} + {tolerance_ns}")


class SeqGuard:
    """Per-topic sequence check: seq must increase by 1..``max_gap`` — with a guarded resync.

    ``check(seq)`` returns the number of messages skipped (lost) since the last accepted one, or
    raises MessageRejected: ``stale_seq`` when seq <= the last accepted seq, ``seq_jump`` when
    seq > last + ``max_gap`` (a single huge seq is never accepted, so it cannot lock later
    traffic out). Rejected seqs are collected as a candidate sequence; once ``resync_after``
    consecutive rejected seqs form a strictly increasing run with steps <= ``max_gap`` (a
    restarted publisher counting from 0 again), the guard adopts that run: the call that
    completes it is accepted, ``resynced`` is True and ``resyncs`` counts it (the node counts
    ``seq_resync``). Replays of one old seq never form such a run, and an accepted message
    clears the candidate, so poison interleaved with honest traffic never wins.
    """

    def __init__(self, resync_after: int = 10, max_gap: int = 10_000) -> None:
        if resync_after < 1:
            raise ValueError(f"resync_after must be >= 1, got {resync_after}")
        if max_gap < 1:
            raise ValueError(f"max_gap must be >= 1, got {max_gap}")
        self.resync_after = resync_after
        self.max_gap = max_gap
        self.last_seq: int | None = None
        self.resyncs = 0
        self.resynced = False
        self._candidate: list[int] = []

    def check(self, seq: int) -> int:
        self.resynced = False
        last = self.last_seq
        if last is None or last < seq <= last + self.max_gap:
            self._candidate.clear()
            self.last_seq = seq
            return 0 if last is None else seq - last - 1
        cand = self._candidate
        if cand and cand[-1] < seq <= cand[-1] + self.max_gap:
            cand.append(seq)
        else:
            cand[:] = [seq]
        if len(cand) >= self.resync_after:
            cand.clear()
            self.last_seq = seq
            self.resynced = True
            self.resyncs += 1
            return 0
        if seq <= last:
            raise MessageRejected("stale_seq", f"seq {seq} <= last accepted {last}")
        raise MessageRejected("seq_jump", f"seq {seq} > last accepted {last} + max_gap {self.max_gap}")


def key(rig: str, stream: str) -> str:
    """Key expression hil/<rig>/<stream>."""
    return f"hil/{rig}/{stream}"


Topic = Literal[
    "sensors/wheels", "cmd/wheel_torque", "plant/truth", "plant/applied", "controller/telemetry", "events"
]
TOPIC_MODELS: dict[str, type[Header]] = {
    "sensors/wheels": WheelSensors,
    "cmd/wheel_torque": TorqueCommand,
    "plant/truth": PlantTruth,
    "plant/applied": CommandApplied,
    "controller/telemetry": ControllerTelemetry,
    "events": Event,
}
