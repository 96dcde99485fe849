"""The skeleton every node process shares: ports, counters, heartbeat, events and the lifecycle.

A node is a thin adapter — read → update a pure domain object → write — over a ``Transport`` and
an ``Executor`` (``harness.transport``): the same class runs as its own process over Zenoh in real
time and, with the in-memory transport, in one process on simulated time (lockstep).

Lifecycle (``harness.transport.lifecycle``): ``configure`` declares the ports, subscribes to
``events`` and to the orchestrator's liveliness token, starts the heartbeat (every
``transport.heartbeat_s``, independent of h) and the start timeout; ``ready`` declares the node's
token ``hil/<rig>/alive/<node>`` and publishes ``ready`` (what it is and what it waits for); the
first ``start`` event activates it (t0 = its receipt time; a second one is counted,
``duplicate_start``); a stop is requested by a ``stop`` event from another node, by the
orchestrator's token vanishing after start (``orchestrator_lost``), by the start timeout or an
error, or by SIGINT/SIGTERM; the executor then runs ``deactivate`` once: the node's own
``on_deactivate`` (actuators safe), a ``stopping`` event naming the cause and the final NodeStats
(both reliable), the token undeclared. Heartbeats and events from inside the loop are LIFECYCLE
QoS (drop, never block).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar

from controller.errors import SupervisionError, TarcHilError
from harness.nodes.stats import TopicCounters
from harness.scenario import Scenario
from harness.transport.base import Handle, Publisher, Sample, Transport
from harness.transport.executor import Executor, Timer
from harness.transport.lifecycle import LifecycleState
from harness.transport.realtime import CpuBudget, GcPauses, demote
from harness.wire.codec import MessageRejected, decode, encode
from harness.wire.enums import Counter, EventKind, RejectReason, Role
from harness.wire.messages import ClockSyncResult, Event, Header, Scheduling
from harness.wire.plan import RunPlan
from harness.wire.topics import EVENTS, STATS, Qos, Topic, alive_key, hears_key, topic_of_stream

SampleHandler = Callable[[list[Sample]], None]

HEARD_POLL_S = 0.002
"""How often a node that is ready checks that it is heard (``NodeBase._announce_when_heard``), s."""
HEARD_WAIT_S = 2.0
"""How long it waits to be heard before announcing readiness anyway, s (seen here: 0-20 ms on loopback)."""


def scheduling_text(s: Scheduling | None) -> str:
    """``sched=SCHED_FIFO/50,mlocked`` for the ready event and the log ("" when not asked)."""
    if s is None:
        return ""
    return (f"sched={s.policy}/{s.priority}" + (",mlocked" if s.mlocked else "")
            + ("" if s.cpu_latency_us is None else f",cpu_latency={s.cpu_latency_us}us"))


@dataclass
class NodeContext:
    """Everything a node is given: a resolved scenario, the plan, a transport, an executor.

    name: the node's name in the plan (its role's name for the standard nodes); run_id: shown in
    the ready event and the log; pid: the OS process id (None in lockstep, where nodes share one);
    run_dir: the run directory (where the recorder writes ``run.mcap``; None without one, e.g. lockstep);
    scheduling: what the process got from ``harness.transport.realtime`` (None: not asked, e.g. lockstep),
    reported in every NodeStats and in the ready event; gc: the garbage collector's watch of a node that
    owns its process (None otherwise): frozen at readiness, its counts since start in every NodeStats;
    cpu_time_ns: the CPU clock of the process of a node that owns it (``time.process_time_ns``: every
    thread of it; None otherwise: in lockstep the process is every node's), read into counter ``cpu_us``
    (µs since start) by every NodeStats — what the node cost, beside the machine's CPUs.
    """

    scenario: Scenario
    plan: RunPlan
    name: str
    transport: Transport
    executor: Executor
    run_id: str | None = None
    pid: int | None = None
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("tarc-hil.node"))
    run_dir: Path | None = None
    scheduling: Scheduling | None = None
    gc: GcPauses | None = None
    cpu_time_ns: Callable[[], int] | None = None


class NodeBase:
    """Base of every node (see the module docstring). Subclasses implement the ``on_*`` hooks."""

    role: ClassVar[Role]
    realtime: ClassVar[bool] = False
    """True for the nodes in the control loop (plant, controller, bridge): their process asks for
    ``transport.realtime_priority`` (``harness.nodes.runner``)."""
    max_pending: ClassVar[int | None] = None
    """The bound of the node's sample queue when ``harness.nodes.runner`` runs it (None: ``RealtimeExecutor.MAX_PENDING``)."""
    wake_period_ns: ClassVar[int | None] = None
    """Samples wait up to this long for the node's executor to wake (``RealtimeExecutor``; None: each
    sample wakes it)."""

    def __init__(self, ctx: NodeContext) -> None:
        if not ctx.scenario.is_resolved:
            ctx = NodeContext(**{**ctx.__dict__, "scenario": ctx.scenario.resolved()})
        self.ctx = ctx
        self.sc = ctx.scenario
        self.plan = ctx.plan
        self.name = ctx.name
        self.rig = ctx.scenario.rig
        self.transport = ctx.transport
        self._keep_sent = getattr(ctx.transport, "in_process", False) is True  # decode gets our message back
        self.executor = ctx.executor
        self.clock = ctx.executor.clock
        self.log = ctx.log
        self.counters = TopicCounters()
        self.state = LifecycleState.UNCONFIGURED
        self.t0_ns: int | None = None
        self.peer_t0_ns: dict[str, int] = {}
        self.stop_cause: str | None = None
        self._pubs: dict[tuple[str, Qos], Publisher] = {}
        self._stream_qos: dict[str, Qos] = {}  # stream -> its topic's QoS (put's default)
        self._seq: dict[str, int] = {}
        self._handles: list[Handle] = []
        self._token: Handle | None = None
        self._timers: list[Timer | Periodic] = []
        self._stats_stream = STATS.stream(self.name)
        self._deactivated = False
        self._ready_pending = False
        self._shut = False
        self.last_put_ns: tuple[int, int] = (0, 0)
        self._budget: CpuBudget | None = None
        self._cpu0_ns: int | None = None  # the process's CPU clock at the start snapshot (NodeContext.cpu_time_ns)

    # ================================================================ ports
    def now(self) -> int:
        return self.clock.now_ns()

    def output(self, topic: Topic, stream: str | None = None, qos: Qos | None = None) -> str:
        """Declare a publisher for ``topic`` on ``stream`` (default: the plan's port of this node)."""
        if stream is None:
            stream = self.plan.published_by(self.name, topic.name)
        q = qos if qos is not None else topic.qos
        self._publisher(stream, q)
        self._seq.setdefault(stream, 0)
        return stream

    def input(self, topic: Topic, handler: SampleHandler, stream: str | None = None) -> str:
        """Subscribe ``handler`` to ``topic`` (default stream: the plan's port this node consumes).

        Samples reach the handler on the executor, batched; samples a flood pushed out of the
        executor's queue are counted as received and rejected (``overflow``)."""
        if stream is None:
            stream = self.plan.consumed_by(self.name, topic.name)

        def on_batch(samples: list[Sample]) -> None:
            lost = self.executor.overflowed(on_batch)
            if lost:
                self.counters.received(stream, lost)
                self.counters.rejected(stream, RejectReason.OVERFLOW, lost)
            handler(samples)

        executor = self.executor
        self._handles.append(self.transport.subscribe(self.plan.key(stream), lambda s: executor.deliver(on_batch, s)))
        return stream

    def next_seq(self, stream: str) -> int:
        return self._seq.get(stream, 0)

    def put(self, stream: str, msg: Header, qos: Qos | None = None) -> None:
        """Publish ``msg`` (built with ``next_seq(stream)``) and count it; ``last_put_ns`` = (encoded,
        put returned), the stage times of this put."""
        q = qos if qos is not None else self._stream_qos.get(stream)
        if q is None:
            q = self._stream_qos[stream] = (topic_of_stream(stream) or EVENTS).qos
        pub = self._publisher(stream, q)
        data = encode(msg, self._keep_sent)
        t_encoded = self.now()
        pub.put(data)
        self.last_put_ns = (t_encoded, self.now())
        self._seq[stream] = msg.seq + 1
        if stream != self._stats_stream:  # a NodeStats cannot count itself: its seqs do
            self.counters.sent(stream, msg.seq)

    def _publisher(self, stream: str, qos: Qos) -> Publisher:
        pub = self._pubs.get((stream, qos))
        if pub is None:
            pub = self._pubs[(stream, qos)] = self.transport.publisher(self.plan.key(stream), qos)
        return pub

    def event(self, kind: EventKind, detail: str = "", t0_ns: int | None = None, reliable: bool = False,
              clock_sync: ClockSyncResult | None = None) -> None:
        """Publish an Event on ``events`` (LIFECYCLE QoS: never blocks; ``reliable`` at shutdown only)."""
        now = self.now()
        ev = Event(seq=self.next_seq(EVENTS.name), t_sample_ns=now, t_pub_ns=now, node=self.name, kind=kind,
                   detail=detail, t0_ns=t0_ns, clock_sync=clock_sync)
        self.put(EVENTS.name, ev, Qos.RELIABLE if reliable else Qos.LIFECYCLE)

    def publish_stats(self, final: bool = False, start: bool = False) -> None:
        """Publish NodeStats now (stamped when the counters are read); ``start``: the snapshot taken at
        activation, the baseline of the run window's accounting."""
        gc_watch = self.ctx.gc
        if gc_watch is not None and self.t0_ns is not None:  # counted from the start on
            self.counters.set(Counter.GC_FULL_COLLECTIONS, gc_watch.full)
            self.counters.set(Counter.GC_PAUSES_OVER_1MS, gc_watch.over_1ms)
            self.counters.set(Counter.GC_MAX_PAUSE_US, gc_watch.max_pause_ns // 1000)
        cpu_time = self.ctx.cpu_time_ns
        if cpu_time is not None and self.t0_ns is not None:  # from the start snapshot on (0 in it)
            cpu_ns = cpu_time()
            if start or self._cpu0_ns is None:
                self._cpu0_ns = cpu_ns
            self.counters.set(Counter.CPU_US, (cpu_ns - self._cpu0_ns) // 1000)
        msg = self.counters.snapshot(self.name, self.next_seq(self._stats_stream), self.now(), self.ctx.pid, final,
                                     start, self.ctx.scheduling)
        self.put(self._stats_stream, msg, Qos.RELIABLE if final else Qos.LIFECYCLE)

    def at(self, t_ns: int, fn: Callable[[int], None]) -> Timer:
        """Call ``fn(now)`` once at ``t_ns`` (cancelled on deactivate, like every timer of the node)."""
        timer = self.executor.call_at(t_ns, fn)
        self._timers.append(timer)
        return timer

    def every(self, period_ns: int, fn: Callable[[int], None], first_ns: int | None = None) -> "Periodic":
        """Call ``fn(now)`` at first_ns (default now + period) and then every period (no drift;
        whole periods are skipped when it fell behind, keeping the phase)."""
        periodic = Periodic(self.executor, period_ns, fn, self.now() + period_ns if first_ns is None else first_ns)
        self._timers.append(periodic)
        return periodic

    # ================================================================ lifecycle
    def configure(self) -> None:
        """Declare ports, events, heartbeat and start timeout (lifecycle: configure)."""
        self.executor.on_stop = self.deactivate
        self.input(EVENTS, self._on_events, stream=EVENTS.name)
        executor = self.executor
        self._handles.append(self.transport.watch_tokens(
            alive_key(self.rig, Role.ORCHESTRATOR),
            lambda key, alive, t_ns: executor.deliver(self._on_orchestrator, Sample(key, b"+" if alive else b"-", t_ns))))
        self.on_configure()
        tr = self.sc.transport
        sched = self.ctx.scheduling
        if sched is not None and sched.policy == "SCHED_FIFO":
            self._budget = CpuBudget(self.now())
        self.every(int(round(tr.heartbeat_s * 1e9)), self._heartbeat)
        if tr.start_timeout_s is not None:
            self._timers.append(self.executor.call_at(self.now() + int(tr.start_timeout_s * 1e9), self._start_timeout))
        self.state = LifecycleState.CONFIGURED

    def ready(self) -> None:
        """Declare the liveliness token, publish ``ready`` and a first heartbeat — or, while
        ``defer_ready()`` holds (the controller measuring the clock offset it needs), once the node
        calls ``ready_now()``."""
        if self.defer_ready():
            self._ready_pending = True
            return
        self._announce_when_heard(self.now())

    def ready_now(self) -> None:
        """Announce a deferred readiness (no-op if not deferred, already announced, or stopping)."""
        if self._ready_pending and self.stop_cause is None and not self._deactivated:
            self._ready_pending = False
            self._announce_when_heard(self.now())

    def listeners(self) -> list[str]:
        """The nodes this one must be heard by before it is ready: the run's recorder (it records
        every message, and it is ready before any other node starts). Not the consumers: a node
        alone, or one whose consumer is external and comes later, would wait for nothing."""
        return [name for name in self.plan.recorders() if name != self.name]

    def _announce_when_heard(self, first_ns: int) -> None:
        """Announce once this session is heard (``Transport.probe``: other sessions' subscribers,
        not its own): it knows a subscriber of the node's stats (the orchestrator's collector) and
        the own key (``hears_key``) of each of its ``listeners()`` (the recorder), whose declaration
        reaching us means our puts reach it. A fresh Zenoh session learns remote subscriptions some
        ms after it opens, and the router forwards nothing between peers until their direct link is
        up: the ``ready`` event and first NodeStats put before that went unrecorded (seen here: run
        summaries without the bridge's or the plant's ``ready``). Polled every ``HEARD_POLL_S``;
        after ``HEARD_WAIT_S`` the node announces anyway (warning logged, ``unheard_ready``
        counted), and at once if a ``start`` came first."""
        probes = [self.transport.probe(self.plan.key(self._stats_stream))] + [
            self.transport.probe(hears_key(self.rig, name)) for name in self.listeners()]
        poll: list[Periodic] = []

        def done() -> bool:
            for p in probes:  # their work is over: undeclared, not left until the session closes
                p.close()
            return True

        def attempt(now: int) -> bool:
            """True when done (announced, or nothing left to announce)."""
            if self.stop_cause is not None or self._deactivated:
                return done()
            unheard = [p.key for p in probes if not p.heard()]
            waiting = bool(unheard) and self.state == LifecycleState.CONFIGURED  # a start that came first ends it
            if waiting and now - first_ns < int(HEARD_WAIT_S * 1e9):
                return False
            if waiting:
                self.counters.count(Counter.UNHEARD_READY)
                self.log.warning("%s: no subscriber of %s known after %g s; announcing readiness anyway", self.name,
                                 ", ".join(unheard), HEARD_WAIT_S)
            self._announce_ready()  # heard, waited long enough, or already started (a start came first)
            return done()

        def tick(now: int) -> None:
            if attempt(now) and poll:
                poll[0].cancel()

        if not attempt(first_ns):
            poll.append(self.every(int(HEARD_POLL_S * 1e9), tick))

    def _heartbeat(self, now: int) -> None:
        """NodeStats; a real-time node over its CPU budget first gives real-time scheduling up."""
        if self._budget is not None and self.ctx.scheduling is not None:
            share = self._budget.check(now)
            if share is not None:
                self._budget = None
                self.ctx.scheduling = demote(self.ctx.scheduling, share)
                self.log.warning("%s scheduling: %s", self.name, self.ctx.scheduling.reason)
        self.publish_stats()

    def _announce_ready(self) -> None:
        if self.ctx.gc is not None and self.state == LifecycleState.CONFIGURED:  # not once running: a
            self.ctx.gc.freeze()  # full collection then would stall the loop; what exists now lives for the run
        self._token = self.transport.declare_token(alive_key(self.rig, self.name))
        parts = [f"pid={self.ctx.pid}" if self.ctx.pid is not None else "pid=-",
                 f"run_id={self.ctx.run_id}" if self.ctx.run_id else "", self.describe(), self.transport.describe(),
                 scheduling_text(self.ctx.scheduling)]
        self.event(EventKind.READY, " ".join(p for p in parts if p))
        self.publish_stats()
        timeout = self.sc.transport.start_timeout_s
        self.log.info("%s ready: scenario %r, rig %s; waiting for start on %s (%s; start timeout %s)", self.name,
                      self.sc.name, self.rig, self.plan.key(EVENTS.name), self.transport.describe(),
                      "none" if timeout is None else f"{timeout:g} s")

    def _on_events(self, samples: list[Sample]) -> None:
        for sample in samples:
            self.counters.received(EVENTS.name)
            try:
                ev = decode(Event, sample.payload)
            except MessageRejected as exc:
                self.counters.rejected(EVENTS.name, exc.reason)
                continue
            if ev.node == self.name:
                continue
            if ev.kind == EventKind.START:
                if self.state == LifecycleState.CONFIGURED and self.stop_cause is None:
                    # t0: now, when the node takes the event (its receipt within µs when delivered inline),
                    # not the sample's receive stamp: node code that ran between the two (a sensing timer)
                    # has already used a later time, and the plant's time must not go backwards
                    self.activate(self.now())
                else:
                    self.counters.count(Counter.DUPLICATE_START)
            elif ev.kind == EventKind.STOP:
                self.request_stop(f"stop event from {ev.node}" + (f" ({ev.detail})" if ev.detail else ""))
            elif ev.kind == EventKind.T0 and ev.t0_ns is not None and ev.node not in self.peer_t0_ns:
                self.peer_t0_ns[ev.node] = ev.t0_ns
                self.on_peer_t0(ev.node, ev.t0_ns)

    @property
    def running(self) -> bool:
        """Active and not asked to stop: the state in which a lost peer is a fault to act on."""
        return self.state == LifecycleState.ACTIVE and self.stop_cause is None

    def _on_orchestrator(self, samples: list[Sample]) -> None:
        """The orchestrator's token went away (payload b"-") after start: stop safely."""
        for s in samples:
            if s.payload == b"-" and self.running:
                self.counters.count(Counter.ORCHESTRATOR_LOST)
                self.request_stop("orchestrator_lost")

    def _start_timeout(self, now: int) -> None:
        if self.state == LifecycleState.CONFIGURED:
            raise SupervisionError(f"{self.name}: no start event on {self.plan.key(EVENTS.name)} within "
                                   f"{self.sc.transport.start_timeout_s:g} s (transport.start_timeout_s)")

    def activate(self, t0_ns: int) -> None:
        """Lifecycle: activate at t0 (when the node takes the ``start`` event)."""
        self.t0_ns = t0_ns
        self.state = LifecycleState.ACTIVE
        if self._budget is not None:  # the CPU budget judges the run, not the idle wait before it
            self._budget = CpuBudget(t0_ns)
        if self.ctx.gc is not None:
            self.ctx.gc.reset()
        self.publish_stats(start=True)  # the baseline of the run window: nothing before it counts
        self.log.info("%s start: t0_ns=%d", self.name, t0_ns)
        self.on_activate(t0_ns)

    def request_stop(self, cause: str) -> None:
        """Ask for a stop (safe from any thread and from a signal handler: a flag and a wake-up)."""
        if self.stop_cause is None:
            self.stop_cause = cause
        self.executor.request_stop()

    def deactivate(self) -> None:
        """Lifecycle: deactivate once — actuators safe, ``stopping`` and the final NodeStats sent."""
        if self._deactivated:
            return
        self._deactivated = True
        for t in self._timers:
            t.cancel()
        error = getattr(self.executor, "error", None)
        cause = self.stop_cause or (f"error: {error}" if error is not None else "stopped")
        if error is not None and self.stop_cause is None:
            self.stop_cause = cause
        try:
            self.on_deactivate(self.now())
        finally:
            try:
                if error is not None:
                    text = str(error) if isinstance(error, TarcHilError) else f"{type(error).__name__}: {error}"
                    self.event(EventKind.ERROR, text[:500], reliable=True)
                self.event(EventKind.STOPPING, cause, reliable=True)
                self.publish_stats(final=True)
            except TarcHilError as exc:  # the link is gone: the actuators are safe all the same
                self.log.warning("%s: final messages not sent (%s)", self.name, exc)
            if self._token is not None:
                self._token.close()
                self._token = None
            self.state = LifecycleState.INACTIVE
            self.log.info("%s stopped: %s", self.name, cause)

    def shutdown(self) -> None:
        """Lifecycle: shut down — deactivate if not done yet, undeclare everything, close the transport."""
        if self._shut:
            return
        self._shut = True
        try:
            self.deactivate()
        finally:
            for h in self._handles:
                h.close()
            self._handles.clear()
            self.transport.close()
            self.state = LifecycleState.FINALIZED

    # ================================================================ hooks
    def describe(self) -> str:
        """One line for the ready event: what this node is (overridden)."""
        return f"role={self.role}"

    def on_configure(self) -> None:
        """Declare the node's own ports (overridden)."""

    def defer_ready(self) -> bool:
        """True while the node must not announce readiness yet (overridden; see ``ready``)."""
        return False

    def on_activate(self, t0_ns: int) -> None:
        """The run starts at t0 (overridden)."""

    def on_peer_t0(self, node: str, t0_ns: int) -> None:
        """Another node reported its time origin (overridden)."""

    def on_deactivate(self, now_ns: int) -> None:
        """Leave the actuators safe (overridden)."""


class Periodic:
    """A timer re-armed at start + k·period on the executor (one pending Timer at a time)."""

    def __init__(self, executor: Executor, period_ns: int, fn: Callable[[int], None], start_ns: int) -> None:
        self.executor = executor
        self.period_ns = int(period_ns)
        self.fn = fn
        self.start_ns = int(start_ns)
        self.k = 0
        self.cancelled = False
        self._timer = executor.call_at(self.start_ns, self._tick)

    def _tick(self, now: int) -> None:
        if self.cancelled:
            return
        self.fn(now)
        self.k += 1
        t_next = self.start_ns + self.k * self.period_ns
        if t_next <= now:
            self.k = (now - self.start_ns) // self.period_ns + 1
            t_next = self.start_ns + self.k * self.period_ns
        self._timer = self.executor.call_at(t_next, self._tick)

    def cancel(self) -> None:
        self.cancelled = True
        self._timer.cancel()
