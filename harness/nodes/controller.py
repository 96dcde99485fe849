"""The controller node: one law of the control core, sampled at h, over the transport.

Ports (keys from the run plan):
- in  ``sensors/wheels``        WheelSensors — every payload decoded and validated (decode reasons,
  ``future_timestamp``, ``stale_time``: not newer than the latest accepted sample, then the
  SeqGuard's ``stale_seq``/``seq_jump``; a resync is counted as ``seq_resync``); the freshest
  valid one is kept;
- out ``cmd/wheel_torque``      TorqueCommand — once per sample, carrying meas_seq/meas_t_sample_ns;
- out ``controller/telemetry``  ControllerTelemetry — once per sample.

Clock offset (``transport.clock_offset_ns``, controller clock − plant clock). From configure on the
controller runs the clock exchange with the sensor publisher (``harness.nodes.clock_sync``,
``transport.clock_sync_rounds`` rounds) and stops it at ``start`` at the latest. With a configured
offset the measurement is only reported; with ``"auto"`` the best estimate so far is the offset
(the sensor subscription opens at the first answered round: before it no plant time stamp can be
judged), readiness waits for every round, and at ``start`` whatever was measured is used (nothing:
0, counted ``clock_sync_missing``). The ``t0`` event carries the result (``clock_sync``).

Timing. t_start = the receipt time of ``start``; right after it the node publishes its ``t0``
event (t0_ns = t_start − clock_offset_ns, on the plant's clock): the origin of the reference time
the evaluation uses. The sampling grid is anchored on the plant's own ``t0`` event (its sensing
instants are t0 + j/rate), mapped by ``clock_offset_ns``, waited for at most max(4·h, 4 sensing
periods, 50 ms) — else on t_start (``anchor_fallback``). Sampling modes (``transport.sampling``):

- ``timer``: sample k runs at the absolute deadline anchor + φ + k·h (φ = controller_phase_s),
  just after the sensing instant, so the measurement taken then is the one used; the grid starts
  at the instant in progress when the anchor arrives (instants already over: ``grid_late_start``).
  Compute on arrival, release on the grid (``transport.run_ahead``; by default in real time only:
  in lockstep the law's work takes no time): a measurement that the next instant T will most likely
  sample — sensed (not in the future) at most half a sensing period, and at most
  ``max_measurement_age_s``, before T, so no newer one is due first — has the law run on it as it
  arrives, when the last law run would end before T; at T only the command is built and put
  (``precomputed``). T still samples as above: should it find a newer measurement (irregular
  sensing, a wake later than a sensing period, a clock offset set wrong) or the computed one too
  old by then, the law's step is taken back (``ControlLaw.checkpoint``) and the sample runs as it
  would have (``precompute_undone``). Commands, time stamps and the law's state are those of runs
  at the instants; only the law's work has moved off the command path;
- ``on_sensor``: the law runs on the arriving measurement itself, on the first one sampled at or
  after each grid instant anchor + k·h (a quarter period of tolerance for jitter): the
  measurement age is the transport latency alone.

The law runs at the measurement's sample time t = (t_sample_ns + offset − t_start)/1e9 with the
reference evaluated there (clamped to t >= 0). A measurement already used is not fed again: the
held torque is re-sent (new seq, same meas_seq; ``stale_measurement``). Until a first measurement
arrives nothing is sent (``no_measurement``). Once the freshest measurement is older than
``transport.max_measurement_age_s`` zero-torque commands answering it are sent (``stale_zero``).
A law producing a non-finite value sends nothing (the plant's watchdog zeroes the torque) and
publishes telemetry marked ``non_finite`` (``law_non_finite``). On any stop one zero-torque command
is sent (``stop_zero``). A deadline miss is a sample whose work finished after the next deadline;
deadlines already past are skipped (``skipped_samples``), keeping the phase.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import numpy as np

from controller.errors import TarcHilError
from controller.types import LawTelemetry, RefSample
from harness.nodes.base import NodeBase
from harness.nodes.clock_sync import ClockSyncClient
from harness.scenario.build import build_law, build_reference
from harness.transport.base import Sample
from harness.transport.executor import Timer
from harness.wire.clock_sync import clock_pair
from harness.wire.codec import MessageRejected, decode
from harness.wire.enums import Counter, EventKind, RejectReason, Role
from harness.wire.guards import SeqGuard, check_not_future
from harness.wire.messages import ControllerTelemetry, TorqueCommand, WheelSensors
from harness.wire.topics import CMD, SENSORS, TELEMETRY


def _vector(v: np.ndarray | None) -> tuple[list[float] | None, bool]:
    """(list, finite): None stays None; a vector holding a non-finite value becomes None."""
    if v is None:
        return None, True
    values: list[float] = np.asarray(v, dtype=float).ravel().tolist()
    if not all(map(math.isfinite, values)):
        return None, False
    return values, True


class _LawRun(NamedTuple):
    """One step of the law on measurement ``m``: ``tau`` None when a value was not finite."""

    m: WheelSensors
    tau: list[float] | None
    tel: LawTelemetry
    ref: RefSample
    compute_ns: int
    law_t_start_ns: int


class _Ahead(NamedTuple):
    """A law run ahead of its instant, and how to take it back (the law's checkpoint, used_seq before)."""

    run: _LawRun
    undo: Callable[[], None]
    used_seq: int | None


class ControllerNode(NodeBase):
    role = Role.CONTROLLER
    realtime = True  # in the control loop: SCHED_FIFO where permitted (transport.realtime_priority)

    def on_configure(self) -> None:
        sc = self.sc
        tr = sc.transport
        self.n = sc.n
        self.reference = build_reference(sc)
        self.law = build_law(sc)
        self.h_ns = int(round(sc.h_s * 1e9))
        self.phase_ns = int(round(tr.controller_phase_s * 1e9))
        self.max_age_ns = int(round(tr.max_measurement_age_s * 1e9))
        self.sensing_period_ns = int(round(1e9 / tr.sensing_rate_hz))
        self.auto_offset = tr.clock_offset_ns == "auto"
        self.clock_offset_ns = 0 if self.auto_offset else int(tr.clock_offset_ns)  # controller clock − plant clock
        self.on_sensor = tr.sampling == "on_sensor"
        ahead = tr.run_ahead if tr.run_ahead is not None else not self.executor.simulated
        self.run_ahead = ahead and not self.on_sensor  # timer mode: the law as the instant's measurement arrives
        self.guard = SeqGuard()
        self.latest: WheelSensors | None = None
        self.latest_stages: tuple[int, int, int, int] | None = None  # seq, received, woken, decoded (ns)
        self._prepared: tuple[WheelSensors, tuple[float, RefSample, np.ndarray]] | None = None  # _law_inputs
        self.used_seq: int | None = None
        self._ahead: _Ahead | None = None  # timer mode: the law run on the next instant's measurement
        self._law_run_ns = 0  # how long the last law run took (_run_law; compared with the time left before an instant)
        self.held: tuple[list[float], WheelSensors] | None = None
        self.last_tel: LawTelemetry | None = None
        self.last_ref: RefSample | None = None
        self.deadline_misses = 0
        self.t_start: int | None = None
        self.grid0: int | None = None  # the sampling grid's origin (anchor + φ in timer mode)
        self.k = 0
        self._timer: Timer | None = None
        self._fallback: Timer | None = None
        self.s_sensors = self.plan.consumed_by(self.name, SENSORS.name)
        self.s_cmd = self.output(CMD)
        self.s_tel = self.output(TELEMETRY)
        self.anchor_node = self.plan.publisher_of(self.s_sensors) or Role.PLANT
        self.clock_sync: ClockSyncClient | None = None
        pair = clock_pair(self.plan)  # (us, the node whose samples we get: upstream of any link)
        if tr.clock_sync_rounds > 0 and pair is not None and pair[0] == self.name:
            self.clock_sync = ClockSyncClient(self, pair[1], tr.clock_sync_rounds,
                                              int(round(tr.clock_sync_interval_s * 1e9)), on_round=self._clock_round,
                                              on_done=self.ready_now)
        self._sensors_open = False
        if not (self.auto_offset and self.clock_sync is not None):
            self._open_sensors()  # with "auto": once a first round has given an offset to judge them by
        if self.clock_sync is not None:
            self.clock_sync.start()

    def _open_sensors(self) -> None:
        if not self._sensors_open:
            self._sensors_open = True
            self.input(SENSORS, self._on_sensors, stream=self.s_sensors)

    def defer_ready(self) -> bool:
        """With clock_offset_ns = "auto" the controller is ready once it has measured the offset."""
        return self.auto_offset and self.clock_sync is not None and not self.clock_sync.done

    def ready(self) -> None:
        """As every node; a deferred readiness says what it waits for (else the log is silent while the
        orchestrator reports only the missing token — e.g. with the sensor publisher never started)."""
        if self.defer_ready():
            assert self.clock_sync is not None
            self.log.info("%s: readiness waits for the clock exchange: %d rounds answered by %s (probes on %s; "
                          "transport.clock_offset_ns = auto)", self.name, self.clock_sync.rounds_wanted,
                          self.clock_sync.server, self.plan.key(self.clock_sync.s_probe))
        super().ready()

    def _clock_round(self) -> None:
        """A round answered: with "auto", the best estimate so far is the offset (until start)."""
        assert self.clock_sync is not None
        offset = self.clock_sync.estimator.offset_ns
        if self.auto_offset and self.t_start is None and offset is not None:
            self.clock_offset_ns = offset
            self._open_sensors()

    def describe(self) -> str:
        return (f"role=controller law={self.law.name} h_ns={self.h_ns} sampling={self.sc.transport.sampling} "
                f"phase_ns={self.phase_ns}")

    # ------------------------------------------------------------------ lifecycle
    def on_activate(self, t0_ns: int) -> None:
        self.t_start = t0_ns
        sync = None
        if self.clock_sync is not None:
            self.clock_sync.stop()  # the exchange never runs beside the loop
            measured = self.clock_sync.estimator.offset_ns
            if self.auto_offset and not self.clock_sync.done:
                if measured is None:
                    self.counters.count(Counter.CLOCK_SYNC_MISSING)
                    self.log.warning("controller: clock_offset_ns = auto but no clock round answered by %s before "
                                     "start: using 0", self.anchor_node)
                else:
                    self.clock_offset_ns = measured
            sync = self.clock_sync.result(used=self.auto_offset and measured is not None,
                                          applied_offset_ns=self.clock_offset_ns)
        self.event(EventKind.T0, t0_ns=t0_ns - self.clock_offset_ns, clock_sync=sync)
        self._open_sensors()
        anchor = self.peer_t0_ns.get(self.anchor_node)
        if anchor is not None:
            self._start_grid(anchor + self.clock_offset_ns)
            return
        period_ns = int(round(1e9 / self.sc.transport.sensing_rate_hz))
        wait = max(4 * self.h_ns, 4 * period_ns, 50_000_000)
        self._fallback = self.executor.call_at(t0_ns + wait, self._anchor_fallback)

    def on_peer_t0(self, node: str, t0_ns: int) -> None:
        if node == self.anchor_node and self.t_start is not None and self.grid0 is None:
            if self._fallback is not None:
                self._fallback.cancel()
            self._start_grid(t0_ns + self.clock_offset_ns)

    def _anchor_fallback(self, now: int) -> None:
        if self.grid0 is None and self.t_start is not None:
            self.counters.count(Counter.ANCHOR_FALLBACK)
            self.log.warning("controller: no t0 event from %s: sampling grid anchored on the start event", self.anchor_node)
            self._start_grid(self.t_start)

    def _start_grid(self, anchor_ns: int) -> None:
        """Sample k at anchor + φ + k·h (timer), or on the first measurement at/after anchor + k·h.

        Timer mode: the grid starts at the instant in progress when the anchor arrives. The anchor
        (the plant's or bridge's t0 event) can arrive after anchor + φ — at 1 kHz φ is 0.25 ms, and
        over CAN the bridge relays it — and an instant whose deadline (the next instant) had passed
        was never the controller's to meet: counted as ``grid_late_start``, neither sampled late nor
        a deadline miss. The instant in progress is sampled at once, its deadline still ahead."""
        if self.on_sensor:
            self.grid0 = anchor_ns
            self.k = 0
            m = self.latest
            if m is not None and self._due(m):
                self._sample(self.now(), m)
        else:
            self.grid0 = anchor_ns + self.phase_ns
            late_ns = self.now() - self.grid0
            self.k = max(0, late_ns // self.h_ns)  # instants whose deadline passed before the grid was known
            if self.k:
                self.counters.count(Counter.GRID_LATE_START, self.k)
            self._timer = self.executor.call_at(self.grid0 + self.k * self.h_ns, self._on_timer)

    def on_deactivate(self, now_ns: int) -> None:
        """One zero-torque command answering the latest measurement (if any)."""
        for t in (self._timer, self._fallback):
            if t is not None:
                t.cancel()
        if self._ahead is not None:  # never released: as if never run
            self._take_back(self._ahead)
            self._ahead = None
        m = self.latest
        if m is None or self.t_start is None:
            return
        try:
            self._send(now_ns, [0.0] * self.n, m, None, None, 0, stale=False)
            self.counters.count(Counter.STOP_ZERO)
        except TarcHilError:
            pass

    # ------------------------------------------------------------------ input
    def _on_sensors(self, samples: list[Sample]) -> None:
        counters = self.counters
        now = self.now()
        fresh: WheelSensors | None = None
        for sample in samples:
            counters.received(self.s_sensors)
            try:
                m = decode(WheelSensors, sample.payload, self.n)
                counters.decoded(self.s_sensors, m.seq)
                check_not_future(m, now, offset_ns=self.clock_offset_ns)
                if self.latest is not None and m.t_sample_ns <= self.latest.t_sample_ns:
                    raise MessageRejected(RejectReason.STALE_TIME, f"t_sample_ns {m.t_sample_ns} <= that of the "
                                          f"latest accepted sample {self.latest.t_sample_ns}")
                gap = self.guard.check(m.seq)
            except MessageRejected as exc:
                counters.rejected(self.s_sensors, exc.reason)
                continue
            if self.guard.resynced:
                counters.count(Counter.SEQ_RESYNC)
            if gap:
                counters.count(Counter.SENSORS_SEQ_GAPS, gap)
            self.latest = fresh = m
            self.latest_stages = (m.seq, sample.t_recv_ns, now, self.now())
        if fresh is None:
            return
        if self.on_sensor:
            if self.grid0 is not None and self._due(fresh):
                self._sample(now, fresh)
        elif self.t_start is not None:
            if self.run_ahead and self._ahead is None and self._for_next_instant(fresh):
                t_begin = self.now()  # the checkpoint counts in what the next run ahead expects to take
                undo, used = self.law.checkpoint(), self.used_seq
                self._ahead = _Ahead(self._run_law(fresh, t_begin), undo, used)
            else:
                self._law_inputs(fresh)  # ready before the sampling instant, off the command path

    def _law_inputs(self, m: WheelSensors) -> tuple[float, RefSample, np.ndarray]:
        """(t_s, the reference at t_s, q) of measurement m for the law, computed once per measurement
        (a pure function of m after start: timer mode prepares it when m arrives)."""
        prepared = self._prepared
        if prepared is not None and prepared[0] is m:
            return prepared[1]
        assert self.t_start is not None
        t_s = (m.t_sample_ns + self.clock_offset_ns - self.t_start) / 1e9
        inputs = (t_s, self.reference.sample(max(t_s, 0.0)), np.asarray(m.q_rad, dtype=float))
        self._prepared = (m, inputs)
        return inputs

    def _for_next_instant(self, m: WheelSensors) -> bool:
        """Timer mode: m is most likely the measurement the next instant T will sample, and the law
        has time to run on it now — m claims no time after now, T is at most half a sensing period
        and at most the measurement age limit after m was sensed (no newer one due before T), and a
        run as long as the last one (its checkpoint included, when it ran ahead) ends before T.
        Only a guess: the instant checks, and takes the step back when it samples another."""
        if self.grid0 is None or m.seq == self.used_seq:
            return False
        instant = self.grid0 + self.k * self.h_ns
        t_meas = m.t_sample_ns + self.clock_offset_ns
        ahead = instant - t_meas
        now = self.now()
        return (0 <= ahead <= self.sensing_period_ns // 2 and ahead <= self.max_age_ns and t_meas <= now
                and now + self._law_run_ns < instant)

    def _due(self, m: WheelSensors) -> bool:
        """on_sensor: m is the first measurement at or after grid instant k (¼ h tolerance)."""
        assert self.grid0 is not None
        t_meas = m.t_sample_ns + self.clock_offset_ns
        return t_meas >= self.grid0 + self.k * self.h_ns - self.h_ns // 4 and m.seq != self.used_seq

    # ------------------------------------------------------------------ sampling
    def _on_timer(self, now: int) -> None:
        m = self.latest
        if m is None:
            self.counters.count(Counter.NO_MEASUREMENT)
            self._after_sample(now)
            return
        self._sample(now, m)

    def _sample(self, t_wake: int, m: WheelSensors) -> None:
        counters = self.counters
        assert self.t_start is not None
        ahead, self._ahead = self._ahead, None
        stale = t_wake - (m.t_sample_ns + self.clock_offset_ns) > self.max_age_ns
        if ahead is not None and (ahead.run.m is not m or stale):  # not this sample's: as if never run
            self._take_back(ahead)
            counters.count(Counter.PRECOMPUTE_UNDONE)
            ahead = None
        if stale:
            counters.count(Counter.STALE_ZERO)  # the sensor path is dead or late: hold no torque
            self._send(t_wake, [0.0] * self.n, m, self.last_tel, self.last_ref, 0, stale=True)
        elif ahead is not None:
            counters.count(Counter.PRECOMPUTED)
            self._release(t_wake, ahead.run)
        elif m.seq == self.used_seq:
            counters.count(Counter.STALE_MEASUREMENT)
            if self.held is not None:
                self._send(t_wake, self.held[0], self.held[1], self.last_tel, self.last_ref, 0, stale=True)
        else:
            self._release(t_wake, self._run_law(m))
        if self.on_sensor:  # the next grid instant after this measurement's
            assert self.grid0 is not None
            t_meas = m.t_sample_ns + self.clock_offset_ns
            self.k = max(self.k + 1, (t_meas - self.grid0 + self.h_ns // 4) // self.h_ns + 1)
        else:
            self._after_sample(t_wake)

    def _run_law(self, m: WheelSensors, t_begin: int | None = None) -> _LawRun:
        """The law's step on m (the measurement is used from here on); the time from ``t_begin``
        (default: now) to its end, wherever it ran, is what the next run ahead expects to take."""
        if t_begin is None:
            t_begin = self.now()
        t_s, ref, q = self._law_inputs(m)
        c0 = self.now()
        tau = self.law.step(t_s, q, ref)
        compute_ns = self.now() - c0
        self.used_seq = m.seq
        values: list[float] = tau.tolist()
        finite = all(math.isfinite(v) for v in values)
        run = _LawRun(m, values if finite else None, self.law.telemetry, ref, compute_ns, c0)
        self._law_run_ns = self.now() - t_begin
        return run

    def _take_back(self, ahead: _Ahead) -> None:
        """The law run ahead as if never run: the law's step undone, its measurement unused again."""
        ahead.undo()
        self.used_seq = ahead.used_seq

    def _release(self, t_wake: int, run: _LawRun) -> None:
        """Sample t_wake's output: the command of ``run`` and its telemetry."""
        if run.tau is None:
            self.counters.count(Counter.LAW_NON_FINITE)  # nothing sent: the plant's watchdog zeroes torque
            self._telemetry(t_wake, run.m, run.tel, run.ref, run.compute_ns, stale=False)
            return
        self.last_tel, self.last_ref = run.tel, run.ref
        self.held = (run.tau, run.m)
        self._send(t_wake, run.tau, run.m, run.tel, run.ref, run.compute_ns, stale=False,
                   law_t_start_ns=run.law_t_start_ns)

    def _after_sample(self, t_wake: int) -> None:
        """Timer mode: deadline accounting and the next sample."""
        assert self.grid0 is not None
        h, t0 = self.h_ns, self.grid0
        t_done = self.now()
        if t_done > t0 + (self.k + 1) * h:
            self.deadline_misses += 1
            self.counters.count(Counter.DEADLINE_MISSES)
        k_next = max(self.k + 1, (t_done - t0) // h + 1)
        if k_next > self.k + 1:
            self.counters.count(Counter.SKIPPED_SAMPLES, int(k_next - self.k - 1))
        self.k = int(k_next)
        self._timer = self.executor.call_at(t0 + self.k * h, self._on_timer)

    # ------------------------------------------------------------------ output
    def _send(self, t_sample: int, tau: list[float], m: WheelSensors, tel: LawTelemetry | None,
              ref: RefSample | None, compute_ns: int, stale: bool, law_t_start_ns: int | None = None) -> None:
        cmd = TorqueCommand(seq=self.next_seq(self.s_cmd), t_sample_ns=t_sample, t_pub_ns=self.now(), tau_nm=tau,
                            meas_seq=m.seq, meas_t_sample_ns=m.t_sample_ns)
        self.put(self.s_cmd, cmd)
        if tel is not None and ref is not None:
            t_encoded, t_put = self.last_put_ns
            stages = {"cmd_seq": cmd.seq, "law_t_start_ns": law_t_start_ns, "cmd_t_pub_ns": cmd.t_pub_ns,
                      "cmd_t_encoded_ns": t_encoded, "cmd_t_put_ns": t_put}
            self._telemetry(t_sample, m, tel, ref, compute_ns, stale, tau, stages)

    def _telemetry(self, t_sample: int, m: WheelSensors, tel: LawTelemetry, ref: RefSample, compute_ns: int,
                   stale: bool, tau: list[float] | None = None, stages: dict[str, int | None] | None = None) -> None:
        """Publish ControllerTelemetry; ``stages``: the command's stage times (ControllerTelemetry)."""
        fields = {}
        finite = True
        for name, v in (("e_rad", tel.e), ("edot_hat_rad_s", tel.edot_hat), ("qdot_hat_rad_s", tel.qdot_hat),
                        ("qddot_hat_rad_s2", tel.qddot_hat), ("s", tel.s), ("du", tel.du),
                        ("tau_nm", tau if tau is not None else tel.tau_nm)):
            fields[name], ok = _vector(v)
            finite = finite and ok
        q_ref, ok = _vector(ref.q)
        c_hat = tel.c_hat
        if c_hat is not None and not math.isfinite(c_hat):
            c_hat, finite = None, False
        stages = dict(stages or {})
        ls = self.latest_stages
        if ls is not None and ls[0] == m.seq:
            stages.update(meas_t_recv_ns=ls[1], meas_t_wake_ns=ls[2], meas_t_decoded_ns=ls[3])
        msg = ControllerTelemetry(
            seq=self.next_seq(self.s_tel), t_sample_ns=t_sample, t_pub_ns=self.now(), meas_seq=m.seq,
            q_ref_rad=q_ref or [0.0] * self.n, c_hat=c_hat, compute_time_ns=max(0, compute_ns),
            deadline_misses=self.deadline_misses, stale_measurement=stale, non_finite=not (finite and ok), **fields,
            **stages,
        )
        self.put(self.s_tel, msg)
