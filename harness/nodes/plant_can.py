"""The plant emulator's CAN front: the robot's motor controller on the bus instead of Zenoh cmd/sensors.

Used by ``harness.nodes.plant.PlantNode`` when the plan has a CAN link with the emulator
(``RunPlan.can.emulator``); the plant still publishes ``plant/truth`` and ``plant/applied`` on
Zenoh for the evaluation. ``can_bridge.robot.RobotCanFront`` keeps the robot's frame rules and
feeds ``plant_emulator.actuator.Actuator``, which holds the torque the physics integrates:

- **sensing instants** (the plant's ``transport.sensing_rate_hz``): SampleTime + EncoderCount
  frames with the encoder ticks (``sense``), the sample remembered by the actuator under its
  index (0, 1, … — the bridge's ``sensors/wheels`` seq, echoed back as the command's
  MeasCounter mod 2^16); then the Status (every 100 ms) and Heartbeat (every 200 ms) frames due;
- **received frames** (on the node's executor, each batch at the time it is handled): every frame
  through ``RobotCanFront.receive`` — bad DLC, CRC, counter, range, unknown IDs are counted
  (``can_malformed``) and ignored; commands refused by the robot's rules (unknown / stale /
  expired measurement, e-stop latched) are counted (``can_rejected``); of a batch, the torque the
  robot holds at its end is applied (``cmd_superseded`` counts the others) through the actuator
  (saturated to the plant's limit; its data time re-arms the watchdog) and published on
  ``plant/applied`` with ``cmd_seq`` = the TorqueCmd frame's index (the robot's unwrapped E2E
  counter; ``CanFrameMessage.cmd_seq`` of the bridge maps it to the controller's command);
- **watchdog**: the actuator's data-age watchdog zeroes the torque exactly as in a direct run
  (the integration is split at the expiry; ``watchdog`` event); the robot front's own watchdog,
  with the same timeout on the same data time, sets Status.FaultWatchdog on the bus;
- **e-stop**: a STOP (or any frame on the Estop ID that is not a valid CLEAR) latches zero
  torque at once (``estops``, an ``estop`` event); commands are refused until a valid CLEAR.

Its counters go to the plant's NodeStats and to ``can/status/plant`` (``CanStatus``, side robot).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from can_bridge.frames import SAMPLE_COUNTER_MODULUS, CmdId
from can_bridge.outcomes import MALFORMED, REJECTED, FrameOutcome
from can_bridge.robot import RobotCanFront, RobotConfig
from harness.nodes.can_io import NodeCanBus, RxFrame
from harness.wire.enums import ESTOP_LATCHED, Counter, EventKind
from harness.wire.messages import CanStatus, CommandApplied
from harness.wire.topics import CAN_STATUS, Qos

if TYPE_CHECKING:
    from harness.nodes.plant import PlantNode

STATUS_PERIOD_NS = 100_000_000
HEARTBEAT_PERIOD_NS = 200_000_000
_COUNTER_TRACKED = frozenset({
    FrameOutcome.OK, FrameOutcome.COUNTER_REPEAT, FrameOutcome.COUNTER_JUMP, FrameOutcome.OUT_OF_RANGE,
    FrameOutcome.UNKNOWN_MEASUREMENT, FrameOutcome.STALE_MEASUREMENT, FrameOutcome.EXPIRED_MEASUREMENT,
    FrameOutcome.ESTOP_LATCHED,
})
"""TorqueCmd outcomes after the E2E CRC passed: the frame came from the bridge, its counter counts."""


class PlantCanFront:
    """The plant node's CAN side (see the module docstring)."""

    def __init__(self, node: "PlantNode") -> None:
        can = node.plan.can
        assert can is not None
        self.node = node
        pc = node.sc.plant_config
        self.config = RobotConfig(node_id=can.node_id, torque_limit_nm=pc.torque_limit_nm,
                                  watchdog_timeout_ns=node.actuator.watchdog_ns, status_period_ns=STATUS_PERIOD_NS,
                                  heartbeat_period_ns=HEARTBEAT_PERIOD_NS)
        self.robot = RobotCanFront(self.config, node.now())
        self.sample_index = -1
        self._tq_index: int | None = None
        self._tq_counter = 0
        self.s_status = CAN_STATUS.stream(node.name)
        self.bus = NodeCanBus(can, node.executor, self._on_frames, on_overflow=self._overflow)

    def describe(self) -> str:
        return f"can={self.node.plan.can.bus if self.node.plan.can else '-'} node_id={self.config.node_id}"

    # ------------------------------------------------------------------ sensing
    def sense(self, now: int) -> None:
        """A sensing instant: encoder frames out (the sample remembered), then Status/Heartbeat due."""
        node = self.node
        ticks = node.plant.measure_ticks()
        frames = self.robot.sense(now, int(ticks[0]), int(ticks[1]))
        self.sample_index += 1
        node.actuator.record_sample(self.sample_index, now)
        for f in frames:
            self._send(f)
        for f in self.robot.step(now).frames:
            self._send(f)

    def _send(self, frame) -> None:  # type: ignore[no-untyped-def]
        self.bus.send(frame)
        self.node.counters.count(Counter.CAN_FRAMES_TX)

    # ------------------------------------------------------------------ frames in
    def _overflow(self, lost: int) -> None:
        self.node.counters.count(Counter.CAN_RX_OVERFLOW, lost)

    def _meas_seq(self, meas_counter: int) -> int:
        """The sample index whose counter is ``meas_counter`` (the latest such index)."""
        last = self.sample_index
        return last - ((last - meas_counter) % SAMPLE_COUNTER_MODULUS)

    def _track_torque_index(self, rx: RxFrame, outcome: FrameOutcome) -> int | None:
        data = rx.frame.data
        if outcome not in _COUNTER_TRACKED or len(data) < 2:
            return None
        c = data[1] & 0x0F
        self._tq_index = c if self._tq_index is None else self._tq_index + (c - self._tq_counter) % 16
        self._tq_counter = c
        return self._tq_index

    def _on_frames(self, batch: list[RxFrame]) -> None:
        node = self.node
        now = node.now()
        robot, counters = self.robot, node.counters
        held_before = robot.held
        applied: tuple[int, int] | None = None  # (frame index, receive time) of the last command the robot took
        integrated = False
        for rx in batch:
            r = robot.receive(rx.frame, now)
            if r.outcome is FrameOutcome.OWN_ECHO:  # udp_multicast hands our own frames back
                counters.count(Counter.CAN_OWN_ECHO)
                continue
            if not integrated:  # the physics reach now before anything this batch brings acts (echoes bring nothing)
                integrated = True
                if node.started:
                    node._integrate(now)
            counters.count(Counter.CAN_FRAMES_RX)
            index = self._track_torque_index(rx, r.outcome) if r.cmd is CmdId.TORQUE_CMD else None
            if r.outcome in MALFORMED:
                counters.count(Counter.CAN_MALFORMED)
                node.log.debug("plant CAN: %s frame %s ignored: %s", r.outcome.value, rx.frame, r.detail)
            elif r.outcome in REJECTED:
                counters.count(Counter.CAN_REJECTED)
            if r.applied and index is not None:
                if applied is not None:
                    counters.count(Counter.CMD_SUPERSEDED)
                applied = (index, rx.t_rx_ns)
            if r.estop_latched:
                self._estop(now, r.detail)
                applied = None
            if r.estop_cleared:
                node.event(EventKind.ESTOP, f"robot e-stop cleared ({r.detail})")
                node.log.warning("plant CAN: e-stop cleared")
        held = robot.held
        if applied is not None and held is not None and held is not held_before:
            self._apply(now, applied[0], applied[1])
        if node.started and integrated:
            node._check_watchdog(now)

    def _apply(self, now: int, frame_index: int, t_rx_ns: int) -> None:
        node, held = self.node, self.robot.held
        assert held is not None
        meas_seq = self._meas_seq(held.meas_counter)
        if node.actuator.apply([held.torque_r_nm, held.torque_l_nm], frame_index, meas_seq, held.meas_t_ns):
            node.counters.count(Counter.WATCHDOG_RECOVERIES)
        node.plant.advance(node.actuator.torque_nm, 0.0)  # latch (saturates) from this instant on
        msg = CommandApplied(seq=node.next_seq(node.s_applied), t_sample_ns=now, t_pub_ns=node.now(),
                             cmd_seq=frame_index, meas_seq=meas_seq, meas_t_sample_ns=held.meas_t_ns,
                             cmd_t_pub_ns=t_rx_ns)
        node.put(node.s_applied, msg)

    def _estop(self, now: int, detail: str) -> None:
        node = self.node
        node.actuator.deactivate()
        node.plant.advance(node.actuator.torque_nm, 0.0)  # zero torque from this instant on
        node.counters.count(Counter.ESTOPS)
        node.event(EventKind.ESTOP, f"{ESTOP_LATCHED}: {detail}")
        node.log.warning("plant CAN: %s: torque zero, commands refused until a valid CLEAR", detail)

    # ------------------------------------------------------------------ status
    def status(self, start: bool = False, final: bool = False) -> CanStatus:
        node, can = self.node, self.node.plan.can
        assert can is not None
        now = node.now()
        stats = self.robot.stats()
        outcomes = self.robot.counts.as_dict()
        counters = {k: v for k, v in stats.items() if k not in outcomes}
        return CanStatus(seq=node.next_seq(self.s_status), t_sample_ns=now, t_pub_ns=now, node=node.name, side="robot",
                         bus=can.bus, interface=can.interface, channel=can.channel, frames_tx=self.bus.frames_tx,
                         frames_rx=self.bus.frames_rx, outcomes=outcomes, counters=counters,
                         robot_state=self.robot.state.name, start=start, final=final)

    def start(self, t0_ns: int) -> None:
        """The run starts: the robot's watchdog counts from t0 (``RobotCanFront.start``), then the
        status snapshot the run window's counts start from."""
        self.robot.start(t0_ns)
        self.publish_status(start=True)

    def publish_status(self, start: bool = False, final: bool = False) -> None:
        self.node.put(self.s_status, self.status(start, final), Qos.RELIABLE if final else Qos.LIFECYCLE)

    def close(self, now_ns: int) -> None:
        """Final status, then the bus closed (idempotent; the torque is zero already)."""
        if self.bus.closed:
            return
        self.bus.close_after(lambda: self.publish_status(final=True), self.node.log, "plant CAN")
