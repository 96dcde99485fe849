"""Lockstep runs: the real node classes in one process, on simulated time, over the in-memory transport.

No thread, no sleep: a ``SimScheduler`` jumps from event to event; every message is delivered at
its simulated arrival time (the publication time plus the link delay of an optional ``delay`` hook:
the impairment models of a sweep). The run is orchestrated like a real one — ``run_info``, the
nodes' readiness, ``start`` after ``settle_s``, ``stop`` after ``duration_s``, ``run_end`` — and is
judged by the same ``harness.evaluate.summarize``. Deterministic: the same scenario and hook give
the same messages, byte for byte.

With zero delay and the controller sampling at the sensing instant (``transport.controller_phase_s
= 0``, or ``transport.sampling = "on_sensor"``) the loop is exactly the one of ``harness.sim``:
same samples, same torques (the scheduler runs a sensing instant before a controller sample at the
same instant, and deliveries before timers).

Links. ``links="node"`` (default): the plan (``harness.run.plan.build_plan``) carries the
scenario's ``[[links]]`` and the run includes the link node, as a real run does: its models decide
in simulated time and its executor ranks before every other node, so a copy due at an instant is
delivered before that instant's timers — a zero-impairment link leaves the loop exactly as above.
``links="hook"``: the same models applied by the MemoryBus delay hook (``harness.run.link_hook``),
no link node and the standard plan — the same truth, cheaper (sweeps use it).

Safe stop. The truth is watched as it is published (``harness.evaluate.safety.DivergenceWatch``):
‖e1‖ beyond ``sim.divergence_error_rad`` (or a law producing non-finite values) ends the run at
that instant with a failure naming the value and the time, as the real orchestrator does.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Literal, Mapping

from controller.errors import ConfigError
from controller.types import shared_in_process

from harness.evaluate.facts import RunFacts
from harness.evaluate.safety import DivergenceWatch
from harness.evaluate.source import ListSource, Received
from harness.evaluate.summary import RunSummary, summarize
from harness.nodes.base import NodeBase, NodeContext
from harness.nodes.registry import node_class
from harness.run.host import host_info
from harness.run.link_hook import LinkHook
from harness.run.plan import build_plan
from harness.scenario import Scenario, build_reference
from harness.transport.base import Sample
from harness.transport.executor import Executor, SimExecutor, SimScheduler
from harness.transport.skew import ShiftedSimExecutor
from harness.transport.memory import DelayHook, MemoryBus
from harness.wire.codec import MessageRejected, decode, encode
from harness.wire.enums import EventKind, Role
from harness.wire.messages import ControllerTelemetry, Event, PlantTruth, ProcessInfo, RunInfo
from harness.wire.plan import RunPlan, standard_plan
from harness.wire.topics import EVENTS, Qos, Topic, alive_key, key, stream_of, topic_of_stream

STOP_AFTER_NS = 1_000
"""The ``stop`` event follows the end of the run window by 1 µs (the real orchestrator records the
window's end, then publishes ``stop``): what the nodes send while stopping is outside the window."""

TOPOLOGY = "lockstep: every node in one process on simulated time, in-memory transport"


@dataclass
class LockstepResult:
    summary: RunSummary
    source: ListSource
    node_errors: dict[str, str] = field(default_factory=dict)
    events: int = 0
    wall_time_s: float = 0.0


def decode_samples(rig: str, samples: list[Sample]) -> tuple[list[Received], dict[str, int]]:
    """Raw samples of hil/<rig>/** decoded against the topic registry (undecodable ones counted)."""
    collector = _Collector(rig)
    for s in samples:
        collector.on_sample(s)
    return collector.items, collector.undecodable


class _Collector:
    """Every message on hil/<rig>/**, decoded at its arrival against the topic registry (the
    undecodable ones counted by stream); the truth, the non-finite telemetry and the t0 events feed
    the divergence watch. Decoding at arrival, not after the run: a node decoding the same payload
    gets the codec's kept message (``harness.wire.codec.decode``)."""

    def __init__(self, rig: str, watch: DivergenceWatch | None = None) -> None:
        self.rig = rig
        self.watch = watch
        self.items: list[Received] = []
        self.undecodable: dict[str, int] = {}
        self._streams: dict[str, tuple[str, Topic | None]] = {}  # key -> (stream, its topic)

    def on_sample(self, s: Sample) -> None:
        known = self._streams.get(s.key)
        if known is None:
            stream = stream_of(s.key, self.rig)
            known = self._streams[s.key] = (stream, topic_of_stream(stream))
        stream, topic = known
        if topic is None:
            return
        try:
            msg = decode(topic.model, s.payload)
        except MessageRejected:
            self.undecodable[stream] = self.undecodable.get(stream, 0) + 1
            return
        item = Received(stream, msg, s.t_recv_ns)
        self.items.append(item)
        watch = self.watch
        if watch is None or watch.reason is not None:
            return
        if isinstance(msg, PlantTruth):
            watch.feed_truth(msg)
        elif (isinstance(msg, ControllerTelemetry) and msg.non_finite) or (isinstance(msg, Event) and msg.kind == EventKind.T0):
            watch.feed([item])


_gc_lock = threading.Lock()
_gc_pausers = 0
_gc_was_enabled = False


@contextlib.contextmanager
def cyclic_gc_paused() -> Iterator[None]:
    """The cyclic garbage collector off while a lockstep run runs (on again, if it was, after the last of
    concurrent runs): the run's objects — bus, nodes, every message kept for the evaluation — hold one
    another until it returns, so a collection during the run frees nothing of it, yet each one walks
    every message kept so far (~15 % of a default run's time here). Reference counting frees the rest
    as usual. A run that ends while others still run (threads: a Dask worker's cells) collects once
    on its way out: its objects are garbage then, and the collector may stay off for a whole sweep."""
    global _gc_pausers, _gc_was_enabled
    with _gc_lock:
        if _gc_pausers == 0:
            _gc_was_enabled = gc.isenabled()
            gc.disable()
        _gc_pausers += 1
    try:
        yield
    finally:
        with _gc_lock:
            _gc_pausers -= 1
            others = _gc_pausers > 0
            if not others and _gc_was_enabled:
                gc.enable()
        if others and _gc_was_enabled:
            gc.collect()


class _Orchestrator:
    """The run's own events on the bus (run_info, start, stop, run_end), like the real orchestrator."""

    def __init__(self, bus: MemoryBus, rig: str) -> None:
        self.transport = bus.transport(str(Role.ORCHESTRATOR))
        self.pub = self.transport.publisher(key(rig, EVENTS.name), Qos.RELIABLE)
        self.clock = bus.scheduler.clock
        self.seq = 0

    def event(self, kind: EventKind, detail: str = "", **fields: object) -> int:
        now = self.clock.now_ns()
        ev = Event(seq=self.seq, t_sample_ns=now, t_pub_ns=now, node=str(Role.ORCHESTRATOR), kind=kind, detail=detail,
                   **fields)  # type: ignore[arg-type]
        self.seq += 1
        self.pub.put(encode(ev, keep=True))
        return now


def run_lockstep(scenario: Scenario, *, delay: DelayHook | None = None, plan: RunPlan | None = None,
                 run_id: str = "lockstep", settle_s: float = 0.02, grace_s: float = 0.5,
                 links: Literal["node", "hook"] = "node",
                 clock_shift_ns: Mapping[str, int] | None = None) -> LockstepResult:
    """Run ``scenario`` in lockstep and judge it (see the module docstring).

    clock_shift_ns: node name -> a constant added to that node's clock (``harness.transport.skew``),
    as a node on another host would read CLOCK_MONOTONIC."""
    with cyclic_gc_paused(), shared_in_process():
        return _run_lockstep(scenario, delay, plan, run_id, settle_s, grace_s, links, clock_shift_ns)


def _run_lockstep(scenario: Scenario, delay: DelayHook | None, plan: RunPlan | None, run_id: str, settle_s: float,
                  grace_s: float, links: Literal["node", "hook"], clock_shift_ns: Mapping[str, int] | None) -> LockstepResult:
    wall0 = time.perf_counter()
    sc = scenario.resolved()
    rig = sc.rig
    sched = SimScheduler()
    t_start = sched.clock.now_ns() + int(round(settle_s * 1e9))
    hook: LinkHook | None = None
    if links == "hook" and sc.links:
        if delay is not None or plan is not None:
            raise ConfigError("links", links, "the delay hook of the scenario's links replaces delay= and plan=")
        hook = delay = LinkHook(sc, t_start)
        plan = standard_plan(rig)
    elif links not in ("node", "hook"):
        raise ConfigError("links", links, "must be 'node' (the link node in the loop) or 'hook' (the bus delay hook)")
    plan = plan or build_plan(sc)
    bus = MemoryBus(sched, delay)
    orch = _Orchestrator(bus, rig)
    watch = DivergenceWatch(sc, build_reference(sc))
    collector = _Collector(rig, watch)
    orch.transport.subscribe(key(rig, "**"), collector.on_sample)
    token = orch.transport.declare_token(alive_key(rig, Role.ORCHESTRATOR))
    quiet = logging.getLogger("tarc-hil.lockstep")
    quiet.setLevel(logging.WARNING)
    nodes: dict[str, tuple[NodeBase, SimExecutor]] = {}
    shifts = dict(clock_shift_ns or {})
    # links first: their timers rank before every other node's (a copy due now beats this instant's timers)
    for pn in sorted(plan.nodes, key=lambda n: n.role != Role.LINK):
        ex = sched.executor()
        node_ex: Executor = ShiftedSimExecutor(ex, shifts[pn.name]) if shifts.get(pn.name) else ex
        node = node_class(pn.role)(NodeContext(scenario=sc, plan=plan, name=pn.name, transport=bus.transport(pn.name),
                                               executor=node_ex, run_id=run_id, pid=None, log=quiet))
        node.configure()
        node.ready()
        nodes[pn.name] = (node, ex)
    info = RunInfo(run_id=run_id, scenario=sc.model_dump(mode="json"), plan=plan.model_dump(mode="json"),
                   topology=TOPOLOGY, host=host_info())
    orch.event(EventKind.RUN_INFO, run=info)
    sched.run_until(t_start - 1)
    sched.clock.advance_to(t_start)
    orch.event(EventKind.START, f"run_id={run_id} duration_s={sc.duration_s:g}")
    watch.start(t_start)
    t_stop = t_start + int(round(sc.duration_s * 1e9))
    failures: list[str] = []
    sched.run_until(t_stop, stop=lambda: watch.reason is not None or sched.failed > 0)
    for name, (_, ex) in nodes.items():
        if ex.error is not None:
            failures.append(f"node {name} failed: {ex.error}")
    if watch.reason is not None:
        failures.append(watch.reason)
    t_end = sched.clock.now_ns()
    if failures:
        t_stop = t_end
    sched.run_until(t_end + STOP_AFTER_NS)  # like the real orchestrator: the window closes, then `stop`
    if hook is not None:
        hook.stop(t_end + STOP_AFTER_NS)
    orch.event(EventKind.STOP, "failure" if failures else "completed")
    sched.run_until(t_end + int(round(grace_s * 1e9)))
    for node, _ in nodes.values():
        node.shutdown()
    processes = {name: ProcessInfo(pid=None, exit_code=1 if ex.error is not None else 0) for name, (_, ex) in nodes.items()}
    facts = RunFacts(run_id=run_id, t_start_ns=t_start, t_stop_ns=t_stop, processes=processes, failures=failures,
                     topology=TOPOLOGY, theory_reason="not computed in lockstep runs", host=info.host,
                     wall_time_s=time.perf_counter() - wall0)
    orch.event(EventKind.RUN_END, end=facts.run_end())
    sched.run_until(sched.clock.now_ns())
    token.close()
    source = ListSource(rig, collector.items, collector.undecodable)
    summary = summarize(source, scenario=sc, plan=plan, facts=facts)
    if hook is not None:
        summary = summary.model_copy(update={"links": hook.summaries(t_end + STOP_AFTER_NS)})
    errors = {name: str(ex.error) for name, (_, ex) in nodes.items() if ex.error is not None}
    return LockstepResult(summary=summary, source=source, node_errors=errors, events=sched.events,
                          wall_time_s=time.perf_counter() - wall0)
