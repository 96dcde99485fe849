"""The plant emulator node: the Pioneer-3 (or arm) dynamics in real (or simulated) time.

Ports (keys from the run plan, by default under ``hil/<rig>/``):
- in  ``cmd/wheel_torque``  TorqueCommand — every payload decoded and validated, in this order:
  decode (``harness.wire.codec``: schema, n), ``future_timestamp`` (t_sample_ns mapped by the clock
  offset, meas_t_sample_ns on our clock), the actuator's rules (``plant_emulator.actuator``:
  ``stale_measurement``, ``unknown_measurement``, ``expired_measurement``), then the SeqGuard
  (``stale_seq``/``seq_jump``; a resync after 10 consecutive stale seqs is counted as
  ``seq_resync``). Of a batch arriving together the newest valid command is applied
  (``cmd_superseded`` counts the others); rejected ones are counted, never applied.
- out ``sensors/wheels``    WheelSensors — the encoder reading only, at ``transport.sensing_rate_hz``;
- out ``plant/truth``       PlantTruth — ground truth at the sensing rate (evaluation only);
- out ``plant/applied``     CommandApplied — one per applied command.

Dynamics: the plant (``plant_emulator.plant``, RK4 substeps) is integrated up to the current time
at every wake-up (a sensing instant or a command's arrival) with the held torque (zero-order
hold), then the new command acts from that instant; at most ``transport.max_catch_up_s`` of late
time is integrated per wake-up, the rest is dropped and counted (``catch_up_overruns``,
``dropped_ns``). Missed sensing instants are skipped and counted (``overruns``). The watchdog
split: when the held data expires inside an integration interval, the interval is split at the
expiry instant, the torque becomes zero, one ``watchdog`` event is published and truth shows
``watchdog_tripped``; the next fresh valid command clears it (``watchdog_recoveries``).

Over CAN (a plan whose ``can`` link has the emulator) the plant has no sensors/cmd ports: its CAN
front (``harness.nodes.plant_can``) sends the encoder frames at the sensing instants and takes
the torque commands from the bus, with the same actuator rules; truth and applied stay on Zenoh.

Lifecycle: before ``start`` the plant is frozen at rest on the reference start and publishes
sensors and truth, so the controller has a first measurement at t0. On ``start`` plant time runs
from t0 (when it takes the event), sensing instants are t0 + j/sensing_rate and the node
publishes its ``t0`` event (the controller anchors its sampling grid on it). A valid command
arriving before ``start`` is held, not rejected (its data age counts from its measurement). On any
stop the plant integrates up to now, applies zero torque and publishes a last PlantTruth.
"""

from __future__ import annotations

import numpy as np

from controller.errors import TarcHilError
from harness.nodes.base import NodeBase
from harness.nodes.clock_sync import ClockSyncServer, offset_at_start
from harness.nodes.commands import newest_valid_command
from harness.nodes.plant_can import PlantCanFront
from harness.scenario.build import build_plant
from harness.transport.base import Sample
from harness.transport.executor import Timer
from harness.wire.codec import MessageRejected
from harness.wire.enums import Counter, EventKind, RejectReason, Role
from harness.wire.guards import SeqGuard
from harness.wire.messages import CommandApplied, PlantTruth, TorqueCommand, WheelSensors
from harness.wire.topics import APPLIED, CMD, SENSORS, TRUTH
from plant_emulator.actuator import Actuator


class PlantNode(NodeBase):
    role = Role.PLANT
    realtime = True  # in the control loop: SCHED_FIFO where permitted (transport.realtime_priority)

    def on_configure(self) -> None:
        sc = self.sc
        tr = sc.transport
        self.n = sc.n
        self.plant = build_plant(sc)
        self.actuator = Actuator(self.n, sc.plant_config.torque_limit_nm, int(round(tr.watchdog_s * 1e9)))
        self.period_ns = int(round(1e9 / tr.sensing_rate_hz))
        self.max_catch_up_ns = int(round(tr.max_catch_up_s * 1e9))
        self.auto_offset = tr.clock_offset_ns == "auto"
        self.clock_offset_ns = 0 if self.auto_offset else int(tr.clock_offset_ns)  # controller clock − plant clock
        # answers the controller's clock probes before start; with "auto" it learns the offset from them
        self.clock_server = ClockSyncServer(self) if tr.clock_sync_rounds > 0 else None
        self.guard = SeqGuard()
        self.started = False
        self.last_int_ns = 0
        self.can_front: PlantCanFront | None = None
        self.s_truth = self.output(TRUTH)
        self.s_applied = self.output(APPLIED)
        if self.plan.can is not None and self.plan.can.emulator:
            self.can_front = PlantCanFront(self)
            self.every(int(round(tr.heartbeat_s * 1e9)), lambda now: self.can_front.publish_status())
        else:
            self.s_sensors = self.output(SENSORS)
            self.s_cmd = self.input(CMD, self._on_commands)
        self._grid0 = self.now()
        self._k = 0
        self._sense_timer: Timer | None = self.executor.call_at(self._grid0, self._on_sense)

    def describe(self) -> str:
        return (f"role=plant plant={self.sc.plant} core={self.plant.core} "
                f"sensing_rate_hz={self.sc.transport.sensing_rate_hz:g} watchdog_ns={self.actuator.watchdog_ns}" + (f" {self.can_front.describe()}" if self.can_front else ""))

    # ------------------------------------------------------------------ lifecycle
    def on_activate(self, t0_ns: int) -> None:
        if self.auto_offset:
            self.clock_offset_ns = offset_at_start(self.clock_server, self.clock_offset_ns, self)
        self.started = True
        self.last_int_ns = t0_ns
        self.actuator.start(t0_ns)
        if self._sense_timer is not None:
            self._sense_timer.cancel()
        self._grid0, self._k = t0_ns, 0  # first post-start sample at once
        self._sense_timer = self.executor.call_at(t0_ns, self._on_sense)
        if self.can_front is not None:
            self.can_front.start(t0_ns)
        # the controller anchors its sampling grid on this (our sensing instants: t0 + j/rate)
        self.event(EventKind.T0, t0_ns=t0_ns)

    def on_deactivate(self, now_ns: int) -> None:
        """Integrate up to now, zero the torque, publish the truth showing it."""
        if self._sense_timer is not None:
            self._sense_timer.cancel()
        if self.started:
            self._integrate(now_ns)
        self.actuator.deactivate()
        self.plant.advance(self.actuator.torque_nm, 0.0)  # latch zero torque
        try:
            self._publish_truth(now_ns)
        except TarcHilError:  # the link is gone: the torque is zero all the same
            pass
        if self.can_front is not None:
            self.can_front.close(now_ns)

    # ------------------------------------------------------------------ dynamics
    def _integrate(self, now: int) -> None:
        """Integrate [last_int_ns, now] with the held torque, split at a watchdog expiry."""
        start = self.last_int_ns
        if now - start > self.max_catch_up_ns:
            self.counters.count(Counter.CATCH_UP_OVERRUNS)
            self.counters.count(Counter.DROPPED_NS, now - start - self.max_catch_up_ns)
            start = now - self.max_catch_up_ns
        if self.actuator.due_trip(now):
            expiry = self.actuator.expiry_ns()
            if expiry > start:
                self._advance(expiry - start)
                start = expiry
            self._trip(expiry)
        self._advance(now - start)
        self.last_int_ns = now

    def _advance(self, dt_ns: int) -> None:
        if dt_ns > 0:
            self.plant.advance(self.actuator.torque_nm, dt_ns / 1e9)

    def _trip(self, at_ns: int) -> None:
        trip = self.actuator.trip(at_ns)
        self.plant.advance(self.actuator.torque_nm, 0.0)  # latch zero torque
        self.counters.count(Counter.WATCHDOG_TRIPS)
        self.event(EventKind.WATCHDOG, trip.describe())
        self.log.warning("plant watchdog tripped: %s", trip.describe())

    def _check_watchdog(self, now: int) -> None:
        if self.actuator.due_trip(now):
            self._trip(now)

    # ------------------------------------------------------------------ sensing
    def _on_sense(self, now: int) -> None:
        if self.started:
            self._integrate(now)
            self._check_watchdog(now)
        self._publish_sample(now)
        self._k += 1
        t_next = self._grid0 + self._k * self.period_ns
        if t_next <= now:  # missed whole sensing instants
            missed = (now - t_next) // self.period_ns + 1
            self.counters.count(Counter.OVERRUNS, int(missed))
            self._k += int(missed)
            t_next = self._grid0 + self._k * self.period_ns
        self._sense_timer = self.executor.call_at(t_next, self._on_sense)

    def _publish_sample(self, now: int) -> None:
        if self.can_front is not None:
            self.can_front.sense(now)
            self._publish_truth(now)
            return
        p = self.plant
        seq = self.next_seq(self.s_sensors)
        ticks = p.measure_ticks()
        sensors = WheelSensors(seq=seq, t_sample_ns=now, t_pub_ns=self.now(),
                               q_rad=p.ticks_to_rad(ticks).tolist(), ticks=ticks.tolist())
        self.actuator.record_sample(seq, now)
        self.put(self.s_sensors, sensors)
        self._publish_truth(now)

    def _publish_truth(self, now: int) -> None:
        q, qdot, tau, saturated, pose = self.plant.truth_lists()
        held = self.actuator.acting
        truth = PlantTruth(
            seq=self.next_seq(self.s_truth), t_sample_ns=now, t_pub_ns=self.now(),
            q_rad=q, qdot_rad_s=qdot, pose=pose, tau_applied_nm=tau, saturated=saturated,
            held_cmd_seq=-1 if held is None else held.cmd_id,
            held_meas_t_sample_ns=-1 if held is None else held.meas_t_sample_ns,
            watchdog_tripped=self.actuator.tripped,
        )
        self.put(self.s_truth, truth)

    # ------------------------------------------------------------------ commands
    def _on_commands(self, samples: list[Sample]) -> None:
        """Validate every command of the batch (all received before now); apply the newest valid one."""
        now = self.now()
        if self.started:
            self._integrate(now)
        t_integrated = self.now()

        def actuator_rules(cmd: TorqueCommand, newer_than: TorqueCommand | None) -> None:
            ref_meas_ns = None if newer_than is None else newer_than.meas_t_sample_ns
            rejection = self.actuator.check(cmd.meas_seq, cmd.meas_t_sample_ns, now, ref_meas_ns)
            if rejection is not None:
                raise MessageRejected(RejectReason(rejection.reason), rejection.detail)

        newest = newest_valid_command(samples, stream=self.s_cmd, n=self.n, now_ns=now, offset_ns=-self.clock_offset_ns,
                                      guard=self.guard, counters=self.counters, check=actuator_rules)
        if newest is not None:
            self._apply(newest.cmd, now, newest.t_recv_ns, t_integrated)
        if self.started:
            self._check_watchdog(now)

    def _apply(self, cmd: TorqueCommand, now: int, t_recv_ns: int | None = None,
               t_integrated_ns: int | None = None) -> None:
        """Hold ``cmd`` from ``now`` on; its data time (fresh, checked) re-arms the watchdog. The stage
        times (received, integrated) go into CommandApplied."""
        if self.actuator.apply(np.asarray(cmd.tau_nm, dtype=float), cmd.seq, cmd.meas_seq, cmd.meas_t_sample_ns):
            self.counters.count(Counter.WATCHDOG_RECOVERIES)
        self.plant.advance(self.actuator.torque_nm, 0.0)  # latch (saturates) from this instant on
        msg = CommandApplied(seq=self.next_seq(self.s_applied), t_sample_ns=now, t_pub_ns=self.now(), cmd_seq=cmd.seq,
                             meas_seq=cmd.meas_seq, meas_t_sample_ns=cmd.meas_t_sample_ns, cmd_t_pub_ns=cmd.t_pub_ns,
                             cmd_t_recv_ns=t_recv_ns, t_integrated_ns=t_integrated_ns)
        self.put(self.s_applied, msg)
