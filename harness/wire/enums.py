"""Names that travel on the wire or key a counter: roles, event kinds, reject reasons, counters.

StrEnums, so a typo is an AttributeError instead of a silent zero, while the wire (JSON) and
``NodeStats`` dictionaries keep plain strings (a StrEnum member equals and hashes as its value).
"""

from __future__ import annotations

from enum import StrEnum


class Role(StrEnum):
    """A process of a run (the only list of roles; ``harness.nodes.registry`` says which exist)."""

    PLANT = "plant"
    CONTROLLER = "controller"
    BRIDGE = "bridge"
    LINK = "link"
    RECORDER = "recorder"
    ORCHESTRATOR = "orchestrator"


class EventKind(StrEnum):
    """``Event.kind`` on hil/<rig>/events."""

    READY = "ready"  # a node declared its liveliness token (detail: what it is and waits for)
    START = "start"  # the orchestrator: every node is ready, run
    STOP = "stop"  # the orchestrator (or a node): stop now (detail: completed / failure / interrupted)
    STOPPING = "stopping"  # a node is shutting down (detail: the cause)
    T0 = "t0"  # a node's time origin (``t0_ns``, on the plant's clock)
    WATCHDOG = "watchdog"  # the plant's command watchdog zeroed the torque
    ERROR = "error"  # a node stopped on an error (detail: the message)
    RUN_INFO = "run_info"  # the orchestrator: run id, resolved scenario, plan, topology, host (``run``)
    FAILURE = "failure"  # the orchestrator: a supervised node died / hung / was not ready (detail)
    RUN_END = "run_end"  # the orchestrator: processes, failures, stop reason, timing (``end``)
    ESTOP = "estop"  # stop the robot now (a request from the orchestrator or any node; the bridge sends
    # an Estop STOP frame) or a CAN node reporting an e-stop it sent / latched (detail: the cause; the
    # emulator's robot latching one: ESTOP_LATCHED, then what latched it)


ESTOP_LATCHED = "robot e-stop latched"
"""The start of the plant's ``estop`` event detail when its robot (the emulator's CAN front) latched an
e-stop: torque zero, commands refused until a valid CLEAR (``harness.evaluate.safety``: the verdict)."""


class RejectReason(StrEnum):
    """Why a consumer rejected a payload (``NodeStats.rejected[topic][reason]``)."""

    INVALID_JSON = "invalid_json"
    SCHEMA = "schema"
    NON_FINITE = "non_finite"
    DIMENSION = "dimension"
    FUTURE_TIMESTAMP = "future_timestamp"
    STALE_SEQ = "stale_seq"
    SEQ_JUMP = "seq_jump"
    STALE_TIME = "stale_time"
    STALE_MEASUREMENT = "stale_measurement"
    UNKNOWN_MEASUREMENT = "unknown_measurement"
    EXPIRED_MEASUREMENT = "expired_measurement"
    OVERFLOW = "overflow"
    UNKNOWN_PROBE = "unknown_probe"  # a clock echo answering no probe this client has outstanding


class Counter(StrEnum):
    """Node-level counters (``NodeStats.counters``), cumulative since the node started."""

    # controller
    DEADLINE_MISSES = "deadline_misses"
    SKIPPED_SAMPLES = "skipped_samples"
    NO_MEASUREMENT = "no_measurement"
    STALE_MEASUREMENT = "stale_measurement"
    STALE_ZERO = "stale_zero"
    STOP_ZERO = "stop_zero"
    LAW_NON_FINITE = "law_non_finite"
    ANCHOR_FALLBACK = "anchor_fallback"
    GRID_LATE_START = "grid_late_start"  # sampling instants already past when the grid's anchor arrived: not sampled
    PRECOMPUTED = "precomputed"  # timer mode: samples whose law ran as their measurement arrived (before the instant)
    PRECOMPUTE_UNDONE = "precompute_undone"  # ... taken back: the instant sampled a newer measurement, or found it too old
    CLOCK_SYNC_ROUNDS = "clock_sync_rounds"  # answered rounds of the clock exchange
    CLOCK_SYNC_MISSING = "clock_sync_missing"  # clock_offset_ns = "auto" but no round answered by start
    CLOCK_ECHOES_LATE = "clock_echoes_late"  # echoes after the exchange ended (rounds reached, or start): not used
    SENSORS_SEQ_GAPS = "sensors_seq_gaps"
    # plant
    OVERRUNS = "overruns"
    CATCH_UP_OVERRUNS = "catch_up_overruns"
    DROPPED_NS = "dropped_ns"
    WATCHDOG_TRIPS = "watchdog_trips"
    WATCHDOG_RECOVERIES = "watchdog_recoveries"
    CMD_SEQ_GAPS = "cmd_seq_gaps"
    CMD_SUPERSEDED = "cmd_superseded"
    CLOCK_PROBES_LATE = "clock_probes_late"  # clock probes arriving after start: not answered
    # CAN nodes (bridge, and the plant's CAN front)
    CAN_FRAMES_TX = "can_frames_tx"
    CAN_FRAMES_RX = "can_frames_rx"
    CAN_MALFORMED = "can_malformed"
    CAN_REJECTED = "can_rejected"
    CAN_OWN_ECHO = "can_own_echo"
    CAN_RX_OVERFLOW = "can_rx_overflow"
    ESTOPS = "estops"
    SATURATED_COMMANDS = "saturated_commands"
    CONTROLLER_LOST = "controller_lost"
    ROBOT_LOST = "robot_lost"
    ROBOT_WATCHDOG_TRIPS = "robot_watchdog_trips"
    ROBOT_MOTORS_ENABLED = "robot_motors_enabled"  # Status frames received with MotorsEnabled set
    CMD_DROPPED_ESTOP = "cmd_dropped_estop"
    # every node
    SEQ_RESYNC = "seq_resync"
    DUPLICATE_START = "duplicate_start"
    ORCHESTRATOR_LOST = "orchestrator_lost"
    UNHEARD_READY = "unheard_ready"  # readiness announced before the collector and recorder were known to hear it
    # a node owning its process (harness.transport.realtime.GcPauses; since start, set, not added)
    GC_FULL_COLLECTIONS = "gc_full_collections"
    GC_PAUSES_OVER_1MS = "gc_pauses_over_1ms"
    GC_MAX_PAUSE_US = "gc_max_pause_us"
    CPU_US = "cpu_us"  # the process's CPU time (every thread of it), µs since start: NodeContext.cpu_time_ns
    # recorder
    RECORDED = "recorded"  # messages written to the recording (every channel, the recorder's own included)
    RECORDER_FLUSHED = "recorder_flushed"  # messages on disk at the last flush (what survives a SIGKILL)
    RECORDER_DROPPED = "recorder_dropped"  # samples lost before they reached the writer (queue overflow)
    RECORDER_UNDECODABLE = "recorder_undecodable"  # payloads recorded on recorder/undecodable
    RECORDER_BAD_CAN = "recorder_bad_can"  # CAN frame payloads that break the frame record's rules
