"""One clock for the evaluation: the clock-exchange server's time stamps mapped into the client's clock.

The controller (the client of the clock exchange, ``harness.wire.clock_sync``) compares its own time
stamps with those of the node publishing the sensor stream (the server: the plant). Across hosts the
two CLOCK_MONOTONIC clocks differ by an arbitrary offset, so before any figure compares the two, the
evaluation maps every server time stamp into the client's clock: + the offset the controller applied
(``ClockSyncResult.applied_offset_ns`` on its ``t0`` event: the measured one with
``transport.clock_offset_ns = "auto"``, else the configured one). The orchestrator's clock (the run
window, ``t_start_ns``/``t_stop_ns``) is taken to be the client's (orchestrator and controller on the
host PC, the plant on the robot); clocks of other nodes are taken to be the client's too.

What is mapped (+ offset): every time stamp of messages the server publishes (WheelSensors,
PlantTruth with its ``held_meas_t_sample_ns``, CommandApplied with its ``meas_t_sample_ns`` and stage
times, its events and NodeStats); ``TorqueCommand.meas_t_sample_ns`` (the server's sample time, echoed); the
``t0_ns`` of every ``t0`` event (the plant's clock by definition). Not mapped: the client's own time
stamps, ``CommandApplied.cmd_t_pub_ns`` (the client's, echoed), ``ClockEcho.t1_ns`` (the client's).

Figures this changes when the offset is not 0: ``measurement_age_s`` (controller sample − plant
sample time) and ``command_path_s`` (plant apply − controller sample): they compare the two clocks;
the run window's cut of plant messages (commands_applied, loop_latency_s, effective_delay_s and
the tracking samples at the window's edges; the message accounting's baselines); ``t0_ns`` and the
events' times in summary.json (then on the controller's clock). ``loop_latency_s`` and
``effective_delay_s`` themselves compare plant time stamps only and do not change. With offset 0
(one host) the data is returned unchanged.
"""

from __future__ import annotations

from typing import Any

from harness.evaluate.data import RunData
from harness.evaluate.source import Received
from harness.wire.clock_sync import clock_pair
from harness.wire.enums import EventKind
from harness.wire.messages import (
    ClockEcho,
    ClockSyncResult,
    CommandApplied,
    Event,
    Header,
    NodeStats,
    PlantTruth,
    TorqueCommand,
)
from harness.wire.plan import RunPlan


def clock_sync_of(data: RunData) -> ClockSyncResult | None:
    """The clock-exchange result the client reported on its ``t0`` event (None: no exchange)."""
    for m in data.of_type(Event):
        if m.kind == EventKind.T0 and m.clock_sync is not None:
            return m.clock_sync
    return None


def applied_offset(data: RunData, plan: RunPlan, configured: int | str) -> tuple[int, str | None, str]:
    """(offset_ns, server, source): the client − server offset the run's time stamps are mapped by.

    The offset the controller applied (its t0 event), else the configured ``transport.clock_offset_ns``
    ("auto" without a reported result: 0)."""
    sync = clock_sync_of(data)
    if sync is not None:
        how = "measured by the clock exchange" if sync.used else "configured (transport.clock_offset_ns)"
        return sync.applied_offset_ns, sync.server, how
    pair = clock_pair(plan)
    server = pair[1] if pair is not None else None
    if isinstance(configured, int):
        return configured, server, "configured (transport.clock_offset_ns)"
    return 0, server, "auto, but no clock exchange result was reported: 0"


def _shift(msg: Header, off: int, names: tuple[str, ...]) -> Header:
    update: dict[str, Any] = {}
    for name in names:
        v = getattr(msg, name)
        if isinstance(v, int) and v >= 0:
            update[name] = v + off
    return msg.model_copy(update=update) if update else msg


def _publisher(stream: str, msg: Header, plan: RunPlan) -> str | None:
    if isinstance(msg, Event):
        return msg.node
    if isinstance(msg, NodeStats):
        return msg.node
    if isinstance(msg, ClockEcho):
        return msg.server
    return plan.publisher_of(stream)


def to_client_clock(data: RunData, plan: RunPlan, server: str | None, offset_ns: int) -> RunData:
    """``data`` with the server's time stamps mapped into the client's clock (module docstring)."""
    if offset_ns == 0 or server is None:
        return data
    items: list[Received] = []
    for r in data.items:
        msg = r.msg
        if _publisher(r.stream, msg, plan) == server:
            names: tuple[str, ...] = ("t_sample_ns", "t_pub_ns")
            if isinstance(msg, PlantTruth):
                names += ("held_meas_t_sample_ns",)
            elif isinstance(msg, CommandApplied):
                names += ("meas_t_sample_ns", "cmd_t_recv_ns", "t_integrated_ns")
            msg = _shift(msg, offset_ns, names)
        if isinstance(msg, TorqueCommand):
            msg = _shift(msg, offset_ns, ("meas_t_sample_ns",))
        if isinstance(msg, Event) and msg.kind == EventKind.T0 and msg.t0_ns is not None:
            msg = msg.model_copy(update={"t0_ns": msg.t0_ns + offset_ns})
        items.append(Received(r.stream, msg, r.t_recv_ns) if msg is not r.msg else r)
    return RunData(data.rig, items, data.undecodable, data.frame_commands)


class ClockSyncSummary(ClockSyncResult):
    """summary.json ``clock_sync``: the clock exchange controller <-> plant (``ClockSyncResult``), and
    how the evaluation used it: every plant time stamp is mapped into the controller's clock by
    ``mapped_by_ns`` (``harness.evaluate.clocks``); ``note`` when the configured offset disagrees with
    the measurement by more than the round trip (a multi-host run with the wrong offset)."""

    mapped_by_ns: int
    mapped_by: str
    note: str | None = None


def evaluation_clock(data: RunData, plan: RunPlan, configured: int | str) -> tuple[RunData, ClockSyncSummary | None]:
    """(data on the client's clock, summary.json ``clock_sync``) of a run; ``configured``: the
    scenario's ``transport.clock_offset_ns``."""
    offset, server, how = applied_offset(data, plan, configured)
    mapped = to_client_clock(data, plan, server, offset)
    sync = clock_sync_of(data)
    if sync is None:
        return mapped, None
    note = None
    if not sync.used and sync.offset_ns is not None and sync.round_trip_ns is not None:
        gap = abs(sync.offset_ns - sync.applied_offset_ns)
        if gap > max(sync.round_trip_ns, 1_000_000):
            note = (f"transport.clock_offset_ns = {sync.applied_offset_ns} ns but the clock exchange measured "
                    f"{sync.offset_ns} ns ± {sync.round_trip_ns // 2} ns: cross-host figures use the configured value; "
                    'set it to "auto" (or to the measured value)')
    return mapped, ClockSyncSummary(**sync.model_dump(), mapped_by_ns=offset, mapped_by=how, note=note)
