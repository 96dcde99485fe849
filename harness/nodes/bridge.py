"""The CAN bridge node: the controller's Zenoh commands onto the robot's CAN bus, its feedback back.

Ports (keys from the run plan, ``harness.wire.plan.can_plan``):

- in  ``cmd/wheel_torque``  TorqueCommand — decoded and validated (the codec's reasons,
  ``future_timestamp``, the SeqGuard's ``stale_seq``/``seq_jump``); of a batch the newest valid
  one is sent (``cmd_superseded`` counts the others) as a TorqueCmd frame through
  ``can_bridge.host.HostCanFront``: **saturated to the plant's torque limit whatever the
  controller asks** (``saturated_commands``), quantised to 0.001 N·m, with the rolling counter,
  the CRC and MeasCounter = the command's meas_seq mod 2^16;
- out ``sensors/wheels``    WheelSensors — one per EncoderCount frame the robot sent:
  ``seq`` = the robot's sample counter unwrapped (what the controller echoes as meas_seq),
  ``t_sample_ns`` on **this node's clock** (python-can's wall-clock stamp is never used): by
  default (``can.sample_time = robot``) the robot's sampling instant from its SampleTime frame,
  mapped onto this clock by the least one-way delay (``can_bridge.host.RobotClock``; the
  receive time when the SampleTime frame is missing); with ``receive``, the EncoderCount frame's
  receive time — which carries the bus and scheduling jitter into the controller's derivative
  estimates (``docs/can.md`` shows what that costs); ``q_rad`` = ticks·2π/ticks_per_rev,
  ``ticks`` unwrapped from 24 bits;
- out ``can/frames``        CanFrameMessage — every frame sent or received (id, dlc, data,
  direction, decoded signals, outcome); TorqueCmd frames sent carry their index and the
  command's seq. Its own frames echoed back by udp_multicast are dropped (``can_own_echo``).
  Not counted in the bridge's NodeStats: the recorder re-records this stream in its own record
  type (the frame counts are in CanStatus and the recorder's).
- out ``can/status/bridge`` CanStatus — the host side's counters with every heartbeat.

Frames are read by a reader thread that hands them to the executor (``harness.nodes.can_io``):
reading the bus never blocks the executor. Malformed frames (bad DLC, CRC, counter jump,
unknown ID, …) are counted (``can_malformed``, and per outcome in CanStatus) and dropped.

E-stop (one zero-torque TorqueCmd answering the latest sample, then an Estop STOP frame; the
robot latches zero torque; later commands are not sent, ``cmd_dropped_estop``):

- on an ``estop`` event from any other node (the orchestrator publishes one when a run fails);
- when the controller is lost: its liveliness token vanished while the run was active (unless it
  announced an ordered stop or the run's own stop arrives within ``TOKEN_GRACE_NS``: the token's
  end and those events travel different routes, so at a run's end the token may come first; the
  torque is zeroed at once either way), or no command for ``can.controller_timeout_ns`` (counted
  from the start; ``controller_lost``);
- on stopping by SIGINT/SIGTERM, an error, the orchestrator lost, or a ``stop`` that is not
  ``completed``. A completed run ends with one zero-torque frame and no latch.

Timing: the controller runs its clock exchange with this node (it publishes the sensors: a
``ClockSyncServer`` answers before start) and anchors its sampling grid on this node's ``t0`` event: with an emulator the plant's own ``t0`` (its sensing grid) is relayed; without one the
receive time of the first sample after ``start``. ``can.clear_estop``: a robot reporting a latched
e-stop (Heartbeat state ESTOP) before the run is sent a CLEAR naming its latest sample at start.
"""

from __future__ import annotations

import dataclasses
import functools
from enum import Enum

from can_bridge.frames import AnyFrame, CanFrame, CmdId, FrameDecodeError, RobotState
from can_bridge.host import EncoderSample, HostCanFront, HostConfig, HostRx, RobotClock
from can_bridge.outcomes import MALFORMED, FrameOutcome
from can_bridge.port import log_channel
from controller.errors import BusError, ConfigError, TarcHilError
from harness.nodes.base import NodeBase
from harness.nodes.can_io import NodeCanBus, RxFrame
from harness.nodes.clock_sync import ClockSyncServer, offset_at_start
from harness.nodes.commands import newest_valid_command
from harness.transport.base import Sample
from harness.transport.lifecycle import LifecycleState
from harness.wire.codec import MessageRejected, decode, encode
from harness.wire.enums import Counter, EventKind, Role
from harness.wire.guards import SeqGuard
from harness.wire.messages import CanFrameMessage, CanSignal, CanStatus, Event, WheelSensors
from harness.wire.topics import CAN_FRAMES, CAN_STATUS, CMD, SENSORS, Qos, alive_key

ORDERLY_STOP = "stop event from"
"""A ``stopping`` event whose cause starts so: the node was told to stop (not lost)."""
TOKEN_GRACE_NS = 100_000_000
"""How long the e-stop for a vanished controller token waits for the stop or orderly-stopping event."""


def _signals(decoded: object) -> dict[str, CanSignal]:
    out: dict[str, CanSignal] = {}
    for name in _field_names(type(decoded)):
        v = getattr(decoded, name)
        out[name] = v.name if isinstance(v, Enum) else v
    return out


@functools.cache
def _field_names(frame_type: type) -> tuple[str, ...]:
    """A frame dataclass's field names, read once (``dataclasses.fields`` on every record cost ~0.5 µs)."""
    return tuple(f.name for f in dataclasses.fields(frame_type))


class BridgeNode(NodeBase):
    role = Role.BRIDGE
    realtime = True  # in the control loop: SCHED_FIFO where permitted (transport.realtime_priority)

    def on_configure(self) -> None:
        can = self.plan.can
        if can is None:
            raise ConfigError("plan.can", None, "a bridge needs a plan with a CAN link (--can <bus>)")
        self.bus: NodeCanBus | None = None  # until it is open (a bus that cannot open stops the node here)
        sc = self.sc
        self.n = sc.n
        pc = sc.plant_config
        tr = sc.transport
        self.auto_offset = tr.clock_offset_ns == "auto"
        self.clock_offset_ns = 0 if self.auto_offset else int(tr.clock_offset_ns)  # controller clock − ours
        # the controller's clock exchange runs with the sensor publisher: us (harness.wire.clock_sync.clock_pair)
        self.clock_server = ClockSyncServer(self) if tr.clock_sync_rounds > 0 else None
        self.robot_clock = RobotClock() if can.sample_time == "robot" else None
        self.host = HostCanFront(HostConfig(node_id=can.node_id, torque_limit_nm=pc.torque_limit_nm,
                                            ticks_per_rev=pc.ticks_per_rev, robot_timeout_ns=can.robot_timeout_ns),
                                 self.now())
        self.guard = SeqGuard()
        self.estopped = False
        self.robot_lost = False
        self.last_sample: EncoderSample | None = None
        self.last_cmd_ns: int | None = None
        self.torque_frames = 0
        # None until the first Status: a fault the robot already had then (its watchdog runs while it idles
        # before any bridge talks to it) is the state first heard of, not a trip (a rising edge) seen here
        self._robot_fault_watchdog: bool | None = None
        self._robot_state: RobotState | None = None
        self._t0_sent = False
        self._controller_leaving = False
        self._token_gone: tuple[int, str] | None = None  # (when, key) the controller's token vanished
        self.s_sensors = self.output(SENSORS)
        # can/frames is recorded by the recorder in its own record type, so the bridge's NodeStats do not
        # count it (the accounting of a summary rebuilt from a recording would call every frame lost)
        self.s_frames = self.plan.published_by(self.name, CAN_FRAMES.name)
        self._frames_pub = self.transport.publisher(self.plan.key(self.s_frames), CAN_FRAMES.qos)
        self._frames_seq = 0
        self.s_status = CAN_STATUS.stream(self.name)
        self.s_cmd = self.input(CMD, self._on_commands)
        self.controller = next((n.name for n in self.plan.nodes if n.role == Role.CONTROLLER), str(Role.CONTROLLER))
        self.has_plant = any(n.role == Role.PLANT for n in self.plan.nodes)
        executor = self.executor
        self._handles.append(self.transport.watch_tokens(
            alive_key(self.rig, self.controller),
            lambda k, alive, t: executor.deliver(self._on_controller_token, Sample(k, b"+" if alive else b"-", t))))
        self.bus = NodeCanBus(can, self.executor, self._on_frames, log_path=can.log, on_overflow=self._overflow)
        self._channel = log_channel(can.bus)
        hb = int(round(sc.transport.heartbeat_s * 1e9))
        self.every(hb, self._on_heartbeat)
        self.timeout_ns = can.controller_timeout_ns
        self.every(max(1_000_000, min(self.timeout_ns // 4, 50_000_000)), self._check_timeouts)

    def describe(self) -> str:
        c = self.plan.can
        assert c is not None
        return (f"role=bridge can={c.bus} node_id={c.node_id} torque_limit_nm={self.host.config.torque_limit_nm:g} "
                f"controller_timeout_ns={c.controller_timeout_ns}" + (f" log={c.log}" if c.log else ""))

    # ------------------------------------------------------------------ lifecycle
    def on_activate(self, t0_ns: int) -> None:
        if self.auto_offset:
            self.clock_offset_ns = offset_at_start(self.clock_server, self.clock_offset_ns, self)
        self.publish_status(start=True)
        plant_t0 = self.peer_t0_ns.get(str(Role.PLANT))
        if plant_t0 is not None:
            self._send_t0(plant_t0)
        c = self.plan.can
        assert c is not None
        if c.clear_estop and self._robot_state is RobotState.ESTOP and self.last_sample is not None:
            self._send(self.host.clear_frame(self.last_sample.sample_index), self.now())
            self.estopped = False  # the operator's choice (--can-clear-estop): commands go out again
            self.event(EventKind.ESTOP, f"robot e-stop latched before the run: CLEAR sent (sample "
                                        f"{self.last_sample.sample_index}; --can-clear-estop)")
            self.log.warning("bridge: the robot's e-stop was latched before the run: CLEAR sent (--can-clear-estop)")

    def on_peer_t0(self, node: str, t0_ns: int) -> None:
        if node == Role.PLANT and self.state == LifecycleState.ACTIVE:
            self._send_t0(t0_ns)

    def _send_t0(self, t0_ns: int) -> None:
        if not self._t0_sent:
            self._t0_sent = True
            self.event(EventKind.T0, t0_ns=t0_ns)

    def on_deactivate(self, now_ns: int) -> None:
        if self.bus is None:
            return  # configure failed before the bus opened: nothing was sent, nothing to close
        cause = self.stop_cause or ""
        try:
            if cause.startswith(ORDERLY_STOP) and "(completed)" in cause:
                self._zero_torque(now_ns)
            else:
                self.estop(f"bridge stopping: {cause or 'stopped'}", now_ns)
        except TarcHilError as exc:
            self.log.warning("bridge: final frames not sent (%s)", exc)
        self.bus.close_after(lambda: self.publish_status(final=True), self.log, "bridge")

    def _on_events(self, samples: list[Sample]) -> None:
        super()._on_events(samples)
        for sample in samples:
            try:
                ev = decode(Event, sample.payload)
            except MessageRejected:
                continue  # counted by the base
            if ev.node == self.name:
                continue
            if ev.kind == EventKind.ESTOP and ev.node != str(Role.PLANT):  # the plant's are reports, not requests
                self.estop(f"estop event from {ev.node}" + (f" ({ev.detail})" if ev.detail else ""))
            elif ev.kind == EventKind.STOPPING and ev.node == self.controller:
                if ev.detail.startswith(ORDERLY_STOP):
                    self._controller_leaving = True
                elif self.running:
                    self._controller_lost(f"controller stopping: {ev.detail}")

    # ------------------------------------------------------------------ controller
    def _on_controller_token(self, samples: list[Sample]) -> None:
        for s in samples:
            if s.payload == b"-" and self.running and not self._controller_leaving and self._token_gone is None:
                now = self.now()
                self._zero_torque(now)  # safe at once; the e-stop waits for a stop that may be in flight
                self._token_gone = (now, s.key)
                self.executor.call_at(now + TOKEN_GRACE_NS, self._token_grace_over)

    def _token_grace_over(self, now: int) -> None:
        if self._token_gone is not None and self.running and not self._controller_leaving:
            self._controller_lost(f"its liveliness token {self._token_gone[1]} vanished")

    def _controller_lost(self, why: str) -> None:
        if self.estopped:
            return
        self.counters.count(Counter.CONTROLLER_LOST)
        self.estop(f"controller {self.controller} lost: {why}")

    def _check_timeouts(self, now: int) -> None:
        if not self.running:
            return
        since = self.last_cmd_ns if self.last_cmd_ns is not None else self.t0_ns
        if not self.estopped and since is not None and now - since > self.timeout_ns:
            what = "no command" if self.last_cmd_ns is None else "no command since the last one"
            self._controller_lost(f"{what} for {(now - since) / 1e9:.3f} s > the bridge's timeout "
                                  f"{self.timeout_ns / 1e9:g} s")
        if not self.robot_lost and self.host.robot_lost(now):
            self.robot_lost = True
            self.counters.count(Counter.ROBOT_LOST)
            self.log.warning("bridge: robot lost: no valid frame for more than %g s",
                             self.host.config.robot_timeout_ns / 1e9)
        elif self.robot_lost and not self.host.robot_lost(now):
            self.robot_lost = False

    def _on_commands(self, samples: list[Sample]) -> None:
        now = self.now()
        counters = self.counters
        accepted = newest_valid_command(samples, stream=self.s_cmd, n=self.n, now_ns=now,
                                        offset_ns=-self.clock_offset_ns, guard=self.guard, counters=counters)
        if accepted is None:
            return
        newest = accepted.cmd
        self.last_cmd_ns = now
        if self.estopped or self._token_gone is not None:  # e-stopped, or the controller's token is gone
            counters.count(Counter.CMD_DROPPED_ESTOP)
            return
        tx = self.host.torque_frame(newest.tau_nm[0], newest.tau_nm[1], newest.meas_seq)
        if any(tx.saturated) or any(tx.non_finite):
            counters.count(Counter.SATURATED_COMMANDS)
        self._send(tx.frame, now, cmd_seq=newest.seq)

    # ------------------------------------------------------------------ frames out
    def _send(self, frame: CanFrame, now: int, cmd_seq: int | None = None) -> None:
        assert self.bus is not None
        t = self.bus.send(frame)
        self.counters.count(Counter.CAN_FRAMES_TX)
        index = None
        if self.host.codec.cmd_of(frame.arbitration_id) is CmdId.TORQUE_CMD:
            index = self.torque_frames
            self.torque_frames += 1
        self._record("tx", frame, t, "sent", frame_index=index, cmd_seq=cmd_seq)

    def _zero_torque(self, now: int) -> None:
        if self.last_sample is not None:
            self._send(self.host.torque_frame(0.0, 0.0, self.last_sample.sample_index).frame, now)

    def estop(self, cause: str, now: int | None = None) -> None:
        """Zero torque, then an Estop STOP frame; count it and say why (event ``estop``)."""
        now = self.now() if now is None else now
        first = not self.estopped
        self.estopped = True
        self.counters.count(Counter.ESTOPS)
        try:
            if first:
                self._zero_torque(now)
            self._send(self.host.estop_frame(), now)
        finally:
            self.log.warning("bridge: e-stop sent: %s", cause)
            self.event(EventKind.ESTOP, f"e-stop sent: {cause}"[:500], reliable=self._deactivated)  # at shutdown

    # ------------------------------------------------------------------ frames in
    def _overflow(self, lost: int) -> None:
        self.counters.count(Counter.CAN_RX_OVERFLOW, lost)

    def _on_frames(self, batch: list[RxFrame]) -> None:
        """Control first (the sensor messages go out as each frame is handled), the records after."""
        counters = self.counters
        records: list[tuple[RxFrame, HostRx]] = []
        for rx in batch:
            r = self.host.receive(rx.frame, rx.t_rx_ns)
            if r.outcome is FrameOutcome.OWN_ECHO:
                counters.count(Counter.CAN_OWN_ECHO)
                continue
            counters.count(Counter.CAN_FRAMES_RX)
            if r.outcome in MALFORMED:
                counters.count(Counter.CAN_MALFORMED)
            if r.sample is not None and r.sample.resynced and self.robot_clock:
                self.robot_clock.reset()  # the robot restarted: its clock too
            if r.sample is not None:
                self._publish_sample(r.sample)
            records.append((rx, r))
            if r.status is not None:
                if r.status.motors_enabled:
                    counters.count(Counter.ROBOT_MOTORS_ENABLED)
                fault = r.status.fault_watchdog
                if fault and self._robot_fault_watchdog is False:
                    counters.count(Counter.ROBOT_WATCHDOG_TRIPS)
                self._robot_fault_watchdog = fault
            if r.heartbeat is not None and r.heartbeat.state is not self._robot_state:
                self.log.info("bridge: robot state %s -> %s", self._robot_state.name if self._robot_state else "-",
                              r.heartbeat.state.name)
                self._robot_state = r.heartbeat.state
        for rx, r in records:
            self._record("rx", rx.frame, rx.t_rx_ns, r.outcome.value, detail=r.detail, decoded=r.decoded)

    def _publish_sample(self, s: EncoderSample) -> None:
        # the first frame received at or after our t0 (one read while start was being taken is older)
        first_after_start = (self.state == LifecycleState.ACTIVE and not self._t0_sent and not self.has_plant
                             and self.t0_ns is not None and s.t_rx_ns >= self.t0_ns)
        self.last_sample = s
        t_sample = s.t_rx_ns
        if self.robot_clock is not None and s.robot_time_ns is not None:
            t_sample = self.robot_clock.map(s.robot_time_ns, s.t_rx_ns)
        msg = WheelSensors(seq=s.sample_index, t_sample_ns=t_sample, t_pub_ns=self.now(), q_rad=list(s.q_rad),
                           ticks=list(s.ticks))
        self.put(self.s_sensors, msg)
        if first_after_start:  # no emulator: the sensing grid as it arrives here
            self._send_t0(s.t_rx_ns)

    def _record(self, direction: str, frame: CanFrame, t_ns: int, outcome: str, detail: str = "",
                frame_index: int | None = None, cmd_seq: int | None = None, decoded: AnyFrame | None = None) -> None:
        """Publish the frame on can/frames, with its name and signals when it decodes (``decoded``: as the
        frame checks already decoded it)."""
        name = signals = None
        if decoded is None and outcome in ("sent", "ok"):
            try:
                decoded = self.host.codec.decode(frame)
            except FrameDecodeError:
                pass
        if decoded is not None:
            name, signals = type(decoded).__name__, _signals(decoded)
        msg = CanFrameMessage(seq=self._frames_seq, t_sample_ns=t_ns, t_pub_ns=self.now(), node=self.name,
                              direction=direction, arbitration_id=frame.arbitration_id,
                              is_extended_id=frame.is_extended_id, dlc=len(frame.data), data=bytes(frame.data).hex(),
                              channel=self._channel, frame=name, signals=signals,
                              outcome=outcome, detail=detail[:200], frame_index=frame_index, cmd_seq=cmd_seq)
        self._frames_pub.put(encode(msg))
        self._frames_seq += 1

    # ------------------------------------------------------------------ status
    def _on_heartbeat(self, now: int) -> None:
        self.publish_status()
        try:
            if self.bus is not None:
                self.bus.flush()
        except BusError as exc:
            self.log.warning("bridge: %s", exc)

    def status(self, start: bool = False, final: bool = False) -> CanStatus:
        c = self.plan.can
        assert c is not None
        now = self.now()
        stats = self.host.stats()
        outcomes = self.host.counts.as_dict()
        counters = {k: v for k, v in stats.items() if k not in outcomes}
        counters.update(estops_sent=self.counters.get(Counter.ESTOPS),
                        controller_lost=self.counters.get(Counter.CONTROLLER_LOST),
                        robot_lost=self.counters.get(Counter.ROBOT_LOST),
                        robot_watchdog_trips=self.counters.get(Counter.ROBOT_WATCHDOG_TRIPS),
                        robot_motors_enabled=self.counters.get(Counter.ROBOT_MOTORS_ENABLED),
                        torque_frames=self.torque_frames)
        assert self.bus is not None
        return CanStatus(seq=self.next_seq(self.s_status), t_sample_ns=now, t_pub_ns=now, node=self.name, side="host",
                         bus=c.bus, interface=c.interface, channel=c.channel, frames_tx=self.bus.frames_tx,
                         frames_rx=self.bus.frames_rx, outcomes=outcomes, counters=counters,
                         robot_state=self._robot_state.name if self._robot_state is not None else None,
                         log=c.log, start=start, final=final)

    def publish_status(self, start: bool = False, final: bool = False) -> None:
        self.put(self.s_status, self.status(start, final), Qos.RELIABLE if final else Qos.LIFECYCLE)


__all__ = ["BridgeNode"]
