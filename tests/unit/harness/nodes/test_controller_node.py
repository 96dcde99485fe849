"""The controller node alone on a MemoryBus (simulated time), fed measurements by hand: timer mode
with ``transport.run_ahead`` runs the law as the instant's measurement arrives and releases its
command at the instant, with the same command as a law run at the instant."""

from __future__ import annotations

import numpy as np

from harness.nodes.base import NodeContext
from harness.nodes.controller import ControllerNode
from harness.run.plan import build_plan
from harness.scenario import Scenario
from harness.scenario.build import build_law, build_reference
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus
from harness.wire import Event, EventKind
from harness.wire.codec import decode, encode
from harness.wire.enums import Counter
from harness.wire.messages import ControllerTelemetry, TorqueCommand, WheelSensors
from harness.wire.topics import key

MS = 1_000_000


class Rig:
    """The controller on a MemoryBus; the test plays the plant (its t0 event and measurements)."""

    def __init__(self, **transport: object) -> None:
        self.sc = Scenario(transport={"clock_sync_rounds": 0, "run_ahead": True, **transport}).resolved()
        self.sched = SimScheduler()
        self.bus = MemoryBus(self.sched)
        self.node = ControllerNode(NodeContext(scenario=self.sc, plan=build_plan(self.sc), name="controller",
                                               transport=self.bus.transport("controller"),
                                               executor=self.sched.executor()))
        plant = self.bus.transport("plant")
        self.sensors = plant.publisher(key(self.sc.rig, "sensors/wheels"), "control")
        self.events = self.bus.transport("orchestrator").publisher(key(self.sc.rig, "events"), "reliable")
        self.cmds: list[TorqueCommand] = []
        self.tel: list[ControllerTelemetry] = []
        watch = self.bus.transport("watch")
        watch.subscribe(key(self.sc.rig, "cmd/wheel_torque"), lambda s: self.cmds.append(decode(TorqueCommand, s.payload)))
        watch.subscribe(key(self.sc.rig, "controller/telemetry"),
                        lambda s: self.tel.append(decode(ControllerTelemetry, s.payload)))
        self.node.configure()
        self.node.ready()
        self.seq = 0

    def now(self) -> int:
        return self.sched.clock.now_ns()

    def until(self, t_ns: int) -> None:
        self.sched.run_until(t_ns)

    def event(self, kind: EventKind, node: str, t0_ns: int | None = None) -> None:
        now = self.now()
        self.events.put(encode(Event(seq=self.seq, t_sample_ns=now, t_pub_ns=now, node=node, kind=kind, t0_ns=t0_ns)))
        self.seq += 1

    def start(self) -> int:
        """Start, and the plant's t0 event (the sampling grid's anchor) at the same instant: t0."""
        self.until(self.now() + MS)
        t0 = self.now()
        self.event(EventKind.START, "orchestrator")
        self.event(EventKind.T0, "plant", t0_ns=t0)
        self.until(t0)
        return t0

    def measure(self, seq: int, t_sample_ns: int, q: tuple[float, float]) -> None:
        """A measurement sensed at t_sample_ns, put now."""
        self.sensors.put(encode(WheelSensors(seq=seq, t_sample_ns=t_sample_ns, t_pub_ns=self.now(), q_rad=list(q),
                                             ticks=[0, 0])))

    def counter(self, name: Counter) -> int:
        return int(self.node.counters.snapshot("controller", 0, self.now(), None, False, False, None)
                   .counters.get(name, 0))


def q_of(j: int) -> tuple[float, float]:
    return (0.01 * j + 0.002 * j * j, -0.015 * j)


def test_timer_mode_runs_the_law_on_arrival_and_releases_the_command_at_the_instant() -> None:
    r = Rig()
    h, phi, period = r.node.h_ns, r.node.phase_ns, r.node.sensing_period_ns
    assert (h, phi, period) == (10 * MS, MS, 5 * MS)  # the defaults this test is written for
    t0 = r.start()
    arrival = 200_000  # the measurement reaches the controller 0.2 ms after it was sensed
    for j in range(12):
        t_meas = t0 + j * period
        r.until(t_meas + arrival)
        r.measure(j, t_meas, q_of(j))
    r.until(t0 + 12 * period)
    cmds = r.cmds
    assert [c.t_sample_ns for c in cmds] == [t0 + phi + k * h for k in range(6)]  # released on the grid
    assert [c.meas_seq for c in cmds] == [0, 2, 4, 6, 8, 10]  # each instant's own measurement
    tel = {t.cmd_seq: t for t in r.tel}
    for c in cmds:  # the law ran when its measurement arrived, before the instant
        assert tel[c.seq].law_t_start_ns == c.meas_t_sample_ns + arrival < c.t_sample_ns
    assert r.counter(Counter.PRECOMPUTED) == 6 and r.counter(Counter.PRECOMPUTE_UNDONE) == 0
    assert r.counter(Counter.STALE_MEASUREMENT) == 0 and r.counter(Counter.DEADLINE_MISSES) == 0
    # the torques are those of the law run at each instant on the same measurements
    law, ref = build_law(r.sc), build_reference(r.sc)
    for c in cmds:
        t_s = (c.meas_t_sample_ns - t0) / 1e9
        want = law.step(t_s, np.asarray(q_of(c.meas_seq)), ref.sample(t_s)).tolist()
        assert c.tau_nm == want


def test_a_measurement_sensed_long_before_the_instant_is_not_precomputed() -> None:
    """Sensed more than half a sensing period before the next instant: a newer one is due first, so
    the law waits for the instant (here the measurement arrives 7 ms late, after its own instant)."""
    r = Rig()
    t0 = r.start()
    h, phi = r.node.h_ns, r.node.phase_ns
    r.until(t0 + 7 * MS)
    r.measure(0, t0, q_of(0))  # instant 0 (t0 + 1 ms) is over: no measurement then
    r.until(t0 + phi + h)
    assert [c.meas_seq for c in r.cmds] == [0] and r.cmds[0].t_sample_ns == t0 + phi + h
    tel = {t.cmd_seq: t for t in r.tel}
    assert tel[r.cmds[0].seq].law_t_start_ns >= r.cmds[0].t_sample_ns  # run at the instant
    assert r.counter(Counter.PRECOMPUTED) == 0 and r.counter(Counter.NO_MEASUREMENT) == 1


def fresh_torques(r: Rig, t0: int, seqs: list[int]) -> list[list[float]]:
    """The torques of a law that ran on measurements ``seqs`` (sensed at t0 + seq·period) only."""
    law, ref = build_law(r.sc), build_reference(r.sc)
    out = []
    for j in seqs:
        t_s = j * r.node.sensing_period_ns / 1e9
        out.append(law.step(t_s, np.asarray(q_of(j)), ref.sample(t_s)).tolist())
    return out


def test_a_newer_measurement_before_the_instant_takes_the_computed_step_back() -> None:
    """Irregular sensing: after the law ran on the instant's measurement, a newer one arrives before
    the instant; the instant samples the newer one, as it would have, with the first step undone."""
    r = Rig()
    t0 = r.start()
    h, phi, period = r.node.h_ns, r.node.phase_ns, r.node.sensing_period_ns
    r.until(t0 + 100_000)
    r.measure(0, t0, q_of(0))
    r.until(t0 + 300_000)
    r.measure(1, t0 + period // 20, q_of(1))  # sensed off the grid, 0.75 ms before the instant
    r.until(t0 + phi + h - 1)
    assert [(c.t_sample_ns, c.meas_seq) for c in r.cmds] == [(t0 + phi, 1)]
    assert r.counter(Counter.PRECOMPUTED) == 0 and r.counter(Counter.PRECOMPUTE_UNDONE) == 1
    law, ref = build_law(r.sc), build_reference(r.sc)
    t_s = (period // 20) / 1e9  # a law that never saw measurement 0
    assert r.cmds[0].tau_nm == law.step(t_s, np.asarray(q_of(1)), ref.sample(t_s)).tolist()


def hold_instant(r: Rig) -> None:
    """The controller's next instant will wake late (simulated time cannot make a wake-up late):
    its timer is cancelled here and ``late_instant`` runs it."""
    timer = r.node._timer
    assert timer is not None and timer.t_ns > r.now()
    timer.cancel()


def late_instant(r: Rig, t_wake_ns: int) -> None:
    r.until(t_wake_ns)
    r.node._on_timer(r.now())
    r.until(r.now())  # deliver what it sent


def test_a_late_instant_with_a_newer_measurement_samples_it_as_if_nothing_ran_ahead() -> None:
    r = Rig()
    t0 = r.start()
    h, phi, period = r.node.h_ns, r.node.phase_ns, r.node.sensing_period_ns
    r.until(t0 + 200_000)
    r.measure(0, t0, q_of(0))  # computed ahead for the instant at t0 + 1 ms ...
    r.until(t0 + 200_000)
    hold_instant(r)
    r.until(t0 + period + 200_000)
    r.measure(1, t0 + period, q_of(1))
    late_instant(r, t0 + period + 300_000)  # ... which wakes 4.3 ms late: measurement 1 is the freshest
    r.until(t0 + 2 * period + 200_000)
    r.measure(2, t0 + 2 * period, q_of(2))
    r.until(t0 + phi + 2 * h - 1)
    assert [c.meas_seq for c in r.cmds] == [1, 2]
    assert [c.tau_nm for c in r.cmds] == fresh_torques(r, t0, [1, 2])  # measurement 0 never stepped the law
    assert r.counter(Counter.PRECOMPUTE_UNDONE) == 1 and r.counter(Counter.PRECOMPUTED) == 1


def test_a_late_instant_that_finds_the_computed_measurement_too_old_sends_zero_and_undoes_the_step() -> None:
    r = Rig()
    t0 = r.start()
    h, max_age = r.node.h_ns, r.node.max_age_ns
    r.until(t0 + 200_000)
    r.measure(0, t0, q_of(0))
    r.until(t0 + 200_000)
    hold_instant(r)
    late_instant(r, t0 + max_age + MS)  # the sensors path is silent meanwhile
    assert [(c.meas_seq, c.tau_nm) for c in r.cmds] == [(0, [0.0, 0.0])]
    assert r.counter(Counter.STALE_ZERO) == 1 and r.counter(Counter.PRECOMPUTE_UNDONE) == 1
    j = (r.now() - t0) // r.node.sensing_period_ns + 1  # the sensors come back
    r.until(t0 + j * r.node.sensing_period_ns + 200_000)
    r.measure(j, t0 + j * r.node.sensing_period_ns, q_of(j))
    r.until(r.now() + h)
    assert r.cmds[-1].meas_seq == j and r.cmds[-1].tau_nm == fresh_torques(r, t0, [j])[0]


def test_after_a_law_run_too_long_for_the_time_left_the_law_waits_for_the_instant_once() -> None:
    """The precompute expects the last law run's duration: a 0.9 ms run leaves the next measurement
    (0.8 ms before its instant) to the instant, whose quick run lets the one after precompute again."""
    r = Rig()
    t0 = r.start()
    h, phi, period = r.node.h_ns, r.node.phase_ns, r.node.sensing_period_ns
    step = r.node.law.step
    slow_ns = {0: 900_000}  # measurement seq -> simulated time its law step takes

    def timed_step(t_s, q, ref):
        j = next(j for j in range(10) if np.array_equal(q, np.asarray(q_of(j))))
        r.sched.clock.advance_to(r.now() + slow_ns.get(j, 0))
        return step(t_s, q, ref)

    r.node.law.step = timed_step
    for j in range(6):
        t_meas = t0 + j * period
        r.until(t_meas + (50_000 if j == 0 else 200_000))
        r.measure(j, t_meas, q_of(j))
    r.until(t0 + phi + 2 * h)
    tel = {t.cmd_seq: t for t in r.tel}
    assert [c.meas_seq for c in r.cmds] == [0, 2, 4]
    assert [tel[c.seq].law_t_start_ns < c.t_sample_ns for c in r.cmds] == [True, False, True]
    assert r.counter(Counter.PRECOMPUTED) == 2


def test_a_readiness_deferred_for_the_clock_exchange_says_what_it_waits_for() -> None:
    """clock_offset_ns = "auto" with the sensor publisher never started (or not answering): the controller's
    log said nothing while the orchestrator reported only 'controller not ready (no liveliness token)'."""
    import logging

    class Lines(logging.Handler):
        def __init__(self) -> None:
            super().__init__()
            self.lines: list[str] = []

        def emit(self, record: logging.LogRecord) -> None:
            self.lines.append(record.getMessage())

    log = logging.getLogger("test.controller.deferred")
    log.setLevel(logging.INFO)
    lines = Lines()
    log.addHandler(lines)
    sc = Scenario(transport={"clock_offset_ns": "auto"}).resolved()
    sched = SimScheduler()
    node = ControllerNode(NodeContext(scenario=sc, plan=build_plan(sc), name="controller",
                                      transport=MemoryBus(sched).transport("controller"), executor=sched.executor(),
                                      log=log))
    node.configure()
    node.ready()
    assert any("readiness waits for the clock exchange: 8 rounds answered by plant (probes on "
               f"{key(sc.rig, 'clock/probe/plant')}" in line for line in lines.lines), lines.lines
