"""The CAN part of a run's summary (summary.json ``can``), from the CAN nodes' own records.

Pure: read from ``can/status/<node>`` (``CanStatus``: the bridge's host side, the emulator's robot
side) and ``can/frames`` (``CanFrameMessage``: every frame the bridge sent or received).

``can`` (None for a run without a CAN link):

- interface, channel, bus: the plan's bus; log: the bridge's candump log (None: none);
- frames_tx / frames_rx: frames the **bridge** sent / received (its own udp_multicast echoes
  excluded), from its activation (``CanStatus.start``) to its last status (the shutdown's
  zero-torque or e-stop frames included);
- malformed: frames dropped as bad in themselves (bad DLC, CRC, counter repeat or jump, unknown
  ID, out of range, unsupported, a foreign sender on our IDs) at the bridge **plus** at the robot;
- watchdog_trips: the robot's data-age watchdog trips: the emulator's CAN front (its own count),
  or without an emulator the rising edges of Status.FaultWatchdog the bridge received;
- estops: e-stops the bridge sent; controller_lost, robot_lost, saturated_commands: its counts;
  robot_motors_enabled: Status frames it received with MotorsEnabled set;
- bridge / robot: every receive outcome of each side (``can_bridge.outcomes``), same window.

Counts are differences of cumulative counters: last status minus the node's start snapshot (the
whole cumulative count when it never activated). ``can_command_path`` joins the robot's applied
commands to the controller's through the frame that carried them (over CAN the robot knows the
frame, not the controller's seq): ``RunData.frame_commands``, which the bridge's ``can/frames``
messages give live and the recording's CAN frame records give a rebuilt summary (the same map,
so the same figures).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from harness.evaluate.data import RunData, in_window
from harness.evaluate.stats import Percentiles, percentiles
from harness.evaluate.timing import can_frame_command
from harness.wire.messages import CanStatus, CommandApplied, TorqueCommand
from harness.wire.plan import RunPlan

MALFORMED_KEY = "malformed"


class CanSummary(BaseModel):
    """summary.json ``can`` (see the module docstring)."""

    model_config = ConfigDict(frozen=True)
    interface: str
    channel: str
    bus: str
    frames_tx: int | None
    frames_rx: int | None
    malformed: int | None
    watchdog_trips: int | None
    estops: int | None = None
    controller_lost: int | None = None
    robot_lost: int | None = None
    saturated_commands: int | None = None
    robot_motors_enabled: int | None = None
    emulator: bool = True
    log: str | None = None
    bridge: dict[str, int] | None = None
    robot: dict[str, int] | None = None
    note: str | None = None


def _statuses(data: RunData, node: str) -> tuple[CanStatus | None, CanStatus | None]:
    """(start snapshot, last status) of a node."""
    start = last = None
    for m in data.of_type(CanStatus):
        if m.node != node:
            continue
        if m.start and start is None:
            start = m
        if last is None or (m.final, m.seq) >= (last.final, last.seq):
            last = m
    return start, last


def _delta(last: dict[str, int], start: dict[str, int] | None) -> dict[str, int]:
    return {k: int(v) - int((start or {}).get(k, 0)) for k, v in last.items()}


def can_summary(data: RunData, plan: RunPlan) -> CanSummary | None:
    """The ``can`` field of a run over CAN (None without a CAN link)."""
    c = plan.can
    if c is None:
        return None
    bridge = next((n.name for n in plan.nodes if n.role == "bridge"), "bridge")
    plant = next((n.name for n in plan.nodes if n.role == "plant"), None)
    b0, b1 = _statuses(data, bridge)
    r0, r1 = _statuses(data, plant) if plant is not None and c.emulator else (None, None)
    notes = []
    b_out = b_cnt = r_out = r_cnt = None
    frames_tx = frames_rx = None
    if b1 is not None:
        b_out = _delta(b1.outcomes, b0.outcomes if b0 else None)
        b_cnt = _delta(b1.counters, b0.counters if b0 else None)
        frames_tx = b1.frames_tx - (b0.frames_tx if b0 else 0)
        frames_rx = b_out.get("received", 0) - b_out.get("own_echo", 0)
        if b0 is None:
            notes.append("no start snapshot from the bridge: counts since it started")
    else:
        notes.append(f"no can/status/{bridge} received: the bridge's counts are unknown")
    if r1 is not None:
        r_out = _delta(r1.outcomes, r0.outcomes if r0 else None)
        r_cnt = _delta(r1.counters, r0.counters if r0 else None)
    elif c.emulator:
        notes.append(f"no can/status/{plant} received: the robot side's counts are unknown")
    malformed = None
    if b_out is not None:
        malformed = b_out.get(MALFORMED_KEY, 0) + (r_out.get(MALFORMED_KEY, 0) if r_out is not None else 0)
    if r_cnt is not None:
        watchdog = r_cnt.get("watchdog_trips")
    else:
        watchdog = b_cnt.get("robot_watchdog_trips") if b_cnt is not None else None
    return CanSummary(
        interface=c.interface, channel=c.channel, bus=c.bus, frames_tx=frames_tx, frames_rx=frames_rx,
        malformed=malformed, watchdog_trips=watchdog,
        estops=None if b_cnt is None else b_cnt.get("estops_sent"),
        controller_lost=None if b_cnt is None else b_cnt.get("controller_lost"),
        robot_lost=None if b_cnt is None else b_cnt.get("robot_lost"),
        saturated_commands=None if b_cnt is None else b_cnt.get("saturated_commands"),
        robot_motors_enabled=None if b_cnt is None else b_cnt.get("robot_motors_enabled"),
        emulator=c.emulator, log=c.log, bridge=b_out, robot=r_out, note="; ".join(notes) or None)


def can_command_path(data: RunData, t_start_ns: int | None, t_stop_ns: int | None) -> Percentiles | None:
    """command_path_s over CAN: the robot's CommandApplied.t_sample_ns − the t_sample_ns of the
    controller's TorqueCommand it carried. Over CAN the robot knows the frame, not the controller's
    seq (CommandApplied.cmd_seq is the frame's index): the command is the one the bridge sent in
    that frame (``harness.evaluate.timing.can_frame_command``); the bridge's own zero-torque frames
    answer no command and are left out. Where the map cannot tell (a recording made before it was
    recorded) the command is found by what both carry: the latest TorqueCommand answering the same
    measurement (meas_seq) published no later than the application — exact while the controller
    sends one command per measurement; when it re-sends the held torque for one measurement
    (``stale_measurement``), the latest one before the application is taken."""
    by_seq: dict[int, TorqueCommand] = {}
    by_meas: dict[int, list[TorqueCommand]] = {}
    for c in data.of_type(TorqueCommand):
        by_seq[c.seq] = c
        by_meas.setdefault(c.meas_seq, []).append(c)
    path = []
    for m in data.of_type(CommandApplied):
        if not in_window(m.t_sample_ns, t_start_ns, t_stop_ns):
            continue
        joined = can_frame_command(data.frame_commands, by_seq, m)
        if isinstance(joined, TorqueCommand):
            path.append((m.t_sample_ns - joined.t_sample_ns) / 1e9)
            continue
        if joined == "zero_torque":
            continue
        cands = by_meas.get(m.meas_seq)
        if not cands:
            continue
        before = [c for c in cands if c.t_pub_ns <= m.t_sample_ns]
        cmd = max(before, key=lambda c: (c.t_pub_ns, c.seq)) if before else min(cands, key=lambda c: c.t_pub_ns)
        path.append((m.t_sample_ns - cmd.t_sample_ns) / 1e9)
    return percentiles(path)


def no_emulator_reasons(can: CanSummary | None, watchdog_s: float, fail_on_watchdog: bool) -> list[str]:
    """Verdict reasons a run on a real robot can still judge from the bus (the bridge's counts): the
    robot's watchdog trips (Status.FaultWatchdog rising edges) and whether it ever reported its
    motors enabled (a Status frame with MotorsEnabled during the run)."""
    if can is None or can.bridge is None:
        return ["no CAN status from the bridge: the robot's side of the run is unknown"]
    reasons = []
    if fail_on_watchdog and can.watchdog_trips:
        reasons.append(f"robot watchdog tripped {can.watchdog_trips} time(s) (Status.FaultWatchdog rising edges on "
                       f"the bus; no fresh command for {watchdog_s:g} s; verdict.fail_on_watchdog_trip = true)")
    if not can.robot_motors_enabled:
        reasons.append("the robot never reported its motors enabled during the run "
                       "(no Status frame with MotorsEnabled)")
    return reasons


NO_EMULATOR_NOTE = ("no emulator (a real robot): no plant/truth or plant/applied, so tracking, cross-track, effective "
                    "delay, loop latency and commands applied are not judged; judged: supervision, the law's finite "
                    "values, the robot's watchdog (Status frames) and its motors enabled")
