"""Wire messages (DESIGN §3): pydantic models, JSON on the wire, integer-ns timestamps.

Every message carries ``seq`` (per publisher, from 0), ``t_sample_ns`` (when the quantity was
sampled) and ``t_pub_ns`` (when it was sent), integer nanoseconds of the publisher's clock
(``time.monotonic_ns()``, CLOCK_MONOTONIC, in real time; simulated ns in lockstep). Commands also
carry the ``meas_seq``/``meas_t_sample_ns`` of the measurement they answer, so loop latency and
effective delay are measured, never assumed. A field that is None is absent on the wire (its
default is None; ``harness.wire.codec.encode``), so the wire's JSON Schema of each model
(``harness.wire.schema``) doubles as the MCAP schema and Foxglove reads recordings directly.
Topics and their models: ``harness.wire.topics``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from harness.wire.enums import EventKind

_STRICT = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)
"""allow_inf_nan=False rejects NaN and ±inf in every float field, list items included ("Input should be a
finite number": the codec's ``non_finite`` reason)."""


class Header(BaseModel):
    model_config = _STRICT
    seq: int = Field(ge=0, description="per-publisher sequence number, from 0")
    t_sample_ns: int = Field(ge=0, description="when the quantity was sampled, monotonic ns")
    t_pub_ns: int = Field(ge=0, description="when the message was published, monotonic ns")


class WheelSensors(Header):
    """hil/<rig>/sensors/wheels: encoder positions only (quantised), rad; ticks as integers."""

    q_rad: list[float]
    ticks: list[int]


class TorqueCommand(Header):
    """hil/<rig>/cmd/wheel_torque: torque per axis, N·m, answering measurement meas_seq."""

    tau_nm: list[float]
    meas_seq: int = Field(ge=0)
    meas_t_sample_ns: int = Field(ge=0)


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


class CommandApplied(Header):
    """hil/<rig>/plant/applied: the plant applied command cmd_seq at t_sample_ns.

    Over CAN (a plan with ``can``) the robot never sees the controller's seq: cmd_seq is then the
    index of the TorqueCmd frame (the robot's unwrapped E2E counter), which the bridge's
    ``can/frames`` record maps to the TorqueCommand it carried (``CanFrameMessage.cmd_seq``).
    """

    cmd_seq: int = Field(ge=0)
    meas_seq: int = Field(ge=0)
    meas_t_sample_ns: int = Field(ge=0)
    cmd_t_pub_ns: int = Field(ge=0)
    cmd_t_recv_ns: int | None = Field(None, ge=0, description="stage time: the plant's transport callback "
                                      "received the command (t_sample_ns is the plant's wake-up)")
    t_integrated_ns: int | None = Field(None, ge=0, description="stage time: the plant physics integrated up to "
                                        "the wake-up (then decode, checks and apply; t_pub_ns: applied)")


class ControllerTelemetry(Header):
    """hil/<rig>/controller/telemetry: what the law computed at sample t_sample_ns.

    non_finite: the law produced a non-finite value at this sample (a diverging law): the vectors
    holding one are null and no command was sent; the evaluation counts it as divergence. The
    ``*_ns`` stage times (controller clock) name the steps of the loop through this node, from the
    measurement's arrival to the command's put (``harness.evaluate.timing.loop_stages``).
    """

    meas_seq: int
    q_ref_rad: list[float]
    e_rad: list[float] | None = None
    edot_hat_rad_s: list[float] | None = None
    qdot_hat_rad_s: list[float] | None = None
    qddot_hat_rad_s2: list[float] | None = None
    tau_nm: list[float] | None = None
    s: list[float] | None = None
    c_hat: float | None = None
    du: list[float] | None = None
    compute_time_ns: int = Field(ge=0)
    deadline_misses: int = Field(ge=0)
    stale_measurement: bool = False
    non_finite: bool = False
    cmd_seq: int | None = Field(None, ge=0, description="the TorqueCommand sent with this sample (None: none)")
    meas_t_recv_ns: int | None = Field(None, ge=0, description="stage time: the transport callback received "
                                       "measurement meas_seq")
    meas_t_wake_ns: int | None = Field(None, ge=0, description="stage time: the executor handed it to the node")
    meas_t_decoded_ns: int | None = Field(None, ge=0, description="stage time: decoded and checked")
    law_t_start_ns: int | None = Field(None, ge=0, description="stage time: the law's step began (it took "
                                       "compute_time_ns)")
    cmd_t_pub_ns: int | None = Field(None, ge=0, description="stage time: the command was built (its t_pub_ns)")
    cmd_t_encoded_ns: int | None = Field(None, ge=0, description="stage time: the command was encoded")
    cmd_t_put_ns: int | None = Field(None, ge=0, description="stage time: the transport's put returned")


class Scheduling(BaseModel):
    """The CPU scheduling a node process got (``harness.transport.realtime``; ``transport.realtime_priority``).

    policy: the kernel's policy of the node's threads (``SCHED_FIFO``, ``SCHED_OTHER``, …); priority:
    their real-time priority (0 outside the real-time policies); requested_priority: what the
    scenario asked for (0: nothing); mlocked: mlockall(MCL_CURRENT | MCL_FUTURE) succeeded; reason:
    why the node got less than it asked for, or that it asked for nothing (None: it got all of it);
    cpu_latency_us: the CPU wake-up latency limit the process holds (``transport.cpu_latency_us``,
    PM QoS ``/dev/cpu_dma_latency``; None: none held — not asked, or refused and ``reason`` says why).
    """

    model_config = ConfigDict(frozen=True)
    policy: str
    priority: int = Field(ge=0)
    requested_priority: int = Field(ge=0)
    mlocked: bool
    reason: str | None = None
    cpu_latency_us: int | None = Field(None, ge=0)


class NodeStats(Header):
    """hil/<rig>/stats/<node>: per-topic counters, published periodically and at shutdown."""

    node: str
    sent: dict[str, int] = Field(default_factory=dict)
    received: dict[str, int] = Field(default_factory=dict)
    rejected: dict[str, dict[str, int]] = Field(default_factory=dict, description="topic -> reason -> count")
    counters: dict[str, int] = Field(
        default_factory=dict,
        description="node-level counts (harness.wire.enums.Counter): overruns, deadline_misses, watchdog_trips, …",
    )
    last_seq: dict[str, int] = Field(default_factory=dict, description="stream -> seq of the last message published")
    last_received_seq: dict[str, int] = Field(
        default_factory=dict, description="stream -> highest seq of the messages received and decoded")
    pid: int | None = Field(None, description="OS process id of the node")
    scheduling: Scheduling | None = Field(None, description="the scheduling the node process got (None: not "
                                          "asked, e.g. nodes sharing one process in lockstep)")
    start: bool = Field(False, description="the snapshot taken when the node activated (the run window's baseline)")
    final: bool = False


CanSignal = int | float | bool | str


class CanFrameMessage(Header):
    """hil/<rig>/can/frames: one CAN frame the bridge sent (``tx``) or received (``rx``).

    t_sample_ns: when it was sent / received (the bridge's clock; python-can's wall-clock stamp is
    never used). arbitration_id/is_extended_id/dlc/data: the frame as on the bus (data in hex);
    channel: the bus (``vcan0``, ``can0``, ``udp_multicast``). frame: its name in the frame set and
    signals: its decoded values (SI units, as ``can_bridge.frames`` names them), both None for a
    frame that does not decode. outcome: ``sent`` for a frame sent, else the receive outcome
    (``ok``, ``bad_crc``, ``bad_dlc``, ``unknown_id``, …: ``can_bridge.outcomes.FrameOutcome``).
    frame_index / cmd_seq (TorqueCmd frames sent): the frame's index among the TorqueCmd frames the
    bridge sent (from 0) and the seq of the TorqueCommand it carries (None for the bridge's own
    zero-torque frames). The field names are those the recorder reads (``arbitration_id``, ``data``
    as hex, ``is_extended_id``, ``direction``, ``dlc``, ``channel``); it re-records each frame as
    its own CAN frame record, so the bridge does not count this stream in its NodeStats.
    """

    node: str
    direction: Literal["tx", "rx"]
    arbitration_id: int = Field(ge=0, le=0x1FFFFFFF)
    is_extended_id: bool = False
    dlc: int = Field(ge=0, le=64)
    data: str = Field(pattern=r"^([0-9a-f]{2})*$", description="payload bytes, lower-case hex")
    channel: str = ""
    frame: str | None = None
    signals: dict[str, CanSignal] | None = None
    outcome: str
    detail: str = ""
    frame_index: int | None = Field(None, ge=0)
    cmd_seq: int | None = Field(None, ge=0)


class CanStatus(Header):
    """hil/<rig>/can/status/<node>: a CAN node's bus and frame counters, cumulative since it started.

    Published with every heartbeat, once at activation (``start``: the run window's baseline) and
    at shutdown (``final``). side: ``host`` (the bridge) or ``robot`` (the emulator's CAN front).
    frames_tx/frames_rx: frames this node sent / received on the bus (received includes its own
    echoes on udp_multicast). outcomes: received frames by outcome (``can_bridge.outcomes``) plus
    ``received`` and ``malformed``. counters: the side's own counts (host: saturated_commands,
    samples_lost, estops_sent, …; robot: watchdog_trips, estops, frames_lost, …). robot_state: the
    robot's state (the robot's own; the host: from the last Heartbeat it received, None before).
    """

    node: str
    side: Literal["host", "robot"]
    bus: str
    interface: str
    channel: str
    frames_tx: int = Field(ge=0)
    frames_rx: int = Field(ge=0)
    outcomes: dict[str, int] = Field(default_factory=dict)
    counters: dict[str, int] = Field(default_factory=dict)
    robot_state: str | None = None
    log: str | None = Field(None, description="the candump log this node writes (None: none)")
    start: bool = False
    final: bool = False


LinkDirection = Literal["sensors", "commands"]


class LinkTimes(Header):
    """hil/<rig>/link/<name>/times: per-message times through one direction of a link, batched.

    One entry per copy the link forwarded, in forwarding order: ``msg_seq`` and ``msg_t_pub_ns``
    are the forwarded message's own seq and publication time (−1 when its payload did not decode:
    it was forwarded all the same), ``t_in_ns`` when it reached the link (the model's send time),
    ``t_due_ns`` when the model said to deliver it, ``t_out_ns`` when the link put it on the
    consumer's key (≥ t_due_ns; the difference is the link's own scheduling lateness), ``copy_index`` 0
    for a message's first copy and 1 for its duplicate. Lost copies are listed apart with the
    model's cause (``random``, ``burst``, ``outage``, ``queue``, ``trace``) or ``stopped`` (in
    flight when the link stopped). Times are ns of the link's clock; the delay of a copy is
    t_out_ns − msg_t_pub_ns (producer to the link's release; one host or a shared clock).
    """

    link: str
    direction: LinkDirection
    topic: str = Field(description="the impaired topic (sensors/wheels, cmd/wheel_torque)")
    msg_seq: list[int] = Field(default_factory=list)
    msg_t_pub_ns: list[int] = Field(default_factory=list)
    t_in_ns: list[int] = Field(default_factory=list)
    t_due_ns: list[int] = Field(default_factory=list)
    t_out_ns: list[int] = Field(default_factory=list)
    copy_index: list[int] = Field(default_factory=list)
    lost_msg_seq: list[int] = Field(default_factory=list)
    lost_t_in_ns: list[int] = Field(default_factory=list)
    lost_cause: list[str] = Field(default_factory=list)

    @model_validator(mode="after")
    def _one_entry_per_copy(self) -> LinkTimes:
        n = len(self.t_out_ns)
        for name in ("msg_seq", "msg_t_pub_ns", "t_in_ns", "t_due_ns", "copy_index"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries, t_out_ns {n}: one per forwarded copy")
        m = len(self.lost_cause)
        for name in ("lost_msg_seq", "lost_t_in_ns"):
            if len(getattr(self, name)) != m:
                raise ValueError(f"{name} has {len(getattr(self, name))} entries, lost_cause {m}: one per lost copy")
        return self


class LinkDirectionStats(BaseModel):
    """What one direction of a link did since the run started (cumulative; the model's counters).

    offered: messages that reached the link after start; scheduled: copies the model decided to
    deliver; forwarded: copies the link actually put on the consumer's key; duplicated: messages
    the model duplicated; reordered: messages overtaken by a later one (RFC 4737, the model's
    count); lost: copies lost, by cause (plus ``stopped``: in flight when the link stopped);
    in_flight: copies held now; undecodable: payloads forwarded although they did not decode
    (the link does not judge payloads; the consumer rejects them); passed_before_start: messages
    forwarded unimpaired before the run started; sent_at_once, delay_clamped: netem's reorder
    sends and negative delays raised to 0.
    """

    model_config = ConfigDict(frozen=True)
    offered: int = 0
    scheduled: int = 0
    forwarded: int = 0
    duplicated: int = 0
    reordered: int = 0
    lost: dict[str, int] = Field(default_factory=dict)
    in_flight: int = 0
    undecodable: int = 0
    passed_before_start: int = 0
    sent_at_once: int = 0
    delay_clamped: int = 0


class LinkStats(Header):
    """hil/<rig>/link/<name>/stats: a link's counters per direction, with every heartbeat and at stop."""

    link: str
    directions: dict[str, LinkDirectionStats] = Field(default_factory=dict)
    final: bool = False


class ProcessInfo(BaseModel):
    """One node of a run: pid (None for an external node until its NodeStats name it), exit code
    (None while running / external; −N: killed by signal N), the scheduling it reported in its
    NodeStats (None: it reported none)."""

    model_config = ConfigDict(frozen=True)
    pid: int | None = None
    exit_code: int | None = None
    external: bool = False
    scheduling: Scheduling | None = None


class HostInfo(BaseModel):
    """The machine a run ran on (recorded at start; load average again at the end, and how busy its
    CPUs were over the run window: ``cpu_busy_fraction``, all CPUs together, 1.0 = every CPU busy the
    whole time, from the CPUs' idle time (``harness.run.host.cpu_times``); None where that cannot be
    read — unlike the load average, a minute's decaying average, it describes the run's seconds)."""

    model_config = ConfigDict(frozen=True)
    hostname: str
    cpus: int | None = None
    load_average_start: list[float] | None = None
    load_average_end: list[float] | None = None
    cpu_busy_fraction: float | None = Field(None, ge=0.0, le=1.0)
    python: str
    platform: str
    packages: dict[str, str] = Field(default_factory=dict, description="distribution -> version")


class RunInfo(BaseModel):
    """Event ``run_info``: what a run is, published by the orchestrator before ``start``."""

    model_config = ConfigDict(frozen=True)
    run_id: str
    scenario: dict[str, object] = Field(description="the resolved scenario (every auto value written out)")
    plan: dict[str, object] = Field(description="nodes and ports of the run (harness.run.plan.RunPlan)")
    topology: str
    host: HostInfo


class RunEnd(BaseModel):
    """Event ``run_end``: how a run ended, published by the orchestrator after the nodes stopped."""

    model_config = ConfigDict(frozen=True)
    run_id: str
    t_start_ns: int | None = Field(None, description="the orchestrator's start event (None: never started)")
    t_stop_ns: int | None = Field(None, description="when the run window ended")
    stop_reason: Literal["completed", "failure", "interrupted", "not_started"]
    interrupt_signal: str | None = None
    failures: list[str] = Field(default_factory=list, description="supervision reasons, each naming its node")
    processes: dict[str, ProcessInfo] = Field(default_factory=dict)
    theory: dict[str, object] | None = None
    theory_reason: str | None = None
    wall_time_s: float | None = None
    load_average_end: list[float] | None = None
    cpu_busy_fraction: float | None = Field(None, ge=0.0, le=1.0, description="HostInfo.cpu_busy_fraction")


class ClockProbe(Header):
    """hil/<rig>/clock/probe/<server>: one round of the NTP-style clock exchange, client → server.

    t_sample_ns = t_pub_ns = t1, the client's send time (its clock). offset_ns / round_trip_ns:
    the client's estimate so far (client clock − server clock, None before a first answered round),
    so the server learns the offset it must subtract from the client's time stamps; ``final``: the
    exchange is over and offset_ns is the result (harness.wire.clock_sync).
    """

    client: str
    offset_ns: int | None = None
    round_trip_ns: int | None = Field(None, ge=0)
    final: bool = False


class ClockEcho(Header):
    """hil/<rig>/clock/echo/<client>: the server's answer to probe ``probe_seq``.

    t1_ns: the probe's send time (client clock, echoed); t_sample_ns = t2, when the server received
    the probe; t_pub_ns = t3, when it sent this echo (server clock). The client stamps t4 on receipt.
    """

    server: str
    probe_seq: int = Field(ge=0)
    t1_ns: int = Field(ge=0)


class ClockSyncResult(BaseModel):
    """What a clock exchange measured (on the client's ``t0`` event and in summary.json).

    offset_ns: client clock − server clock from the answered round with the smallest round trip
    (``transport.clock_offset_ns`` has the same sign: controller − plant); the true offset lies within
    ±round_trip_ns/2 of it. used: the client mapped the server's time stamps by this measurement
    (``clock_offset_ns = "auto"``); applied_offset_ns: the offset it actually used (measured or
    configured).
    """

    model_config = ConfigDict(frozen=True)
    client: str
    server: str
    offset_ns: int | None = None
    round_trip_ns: int | None = Field(None, ge=0)
    rounds: int = Field(ge=0, description="answered rounds")
    probes: int = Field(ge=0, description="probes sent")
    discarded: int = Field(0, ge=0, description="answers discarded (negative round trip: inconsistent stamps)")
    used: bool
    applied_offset_ns: int


class Event(Header):
    """hil/<rig>/events: lifecycle and fault events; the typed fields belong to their kinds."""

    node: str
    kind: EventKind
    detail: str = Field("", description="human-readable text")
    t0_ns: int | None = Field(None, gt=0, description="kind t0: the node's time origin, on the plant's clock")
    run: RunInfo | None = Field(None, description="kind run_info")
    end: RunEnd | None = Field(None, description="kind run_end")
    clock_sync: ClockSyncResult | None = Field(None, description="kind t0 of a clock-exchange client: the measured offset")
