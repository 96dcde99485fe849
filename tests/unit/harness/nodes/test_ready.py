"""Readiness waits until the node's session knows another session's subscriber of its stats and the
recorder's own key (a fresh Zenoh session learns remote subscriptions a few ms after it opens; puts
before that reach nobody)."""

from __future__ import annotations

from harness.nodes.base import HEARD_POLL_S, HEARD_WAIT_S, NodeContext
from harness.nodes.link import LinkNode
from harness.run.plan import build_plan
from harness.scenario import Scenario
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus
from harness.wire import Event, EventKind
from harness.wire.codec import MessageRejected, decode, encode
from harness.wire.enums import Counter
from harness.wire.topics import alive_key, hears_key, key


class Rig:
    """A link node alone on a MemoryBus, with the orchestrator's token watch (its ready signal)."""

    def __init__(self, record: bool = False) -> None:
        self.sc = Scenario(links=[{"name": "zero", "direction": "sensors"}]).resolved()
        self.sched = SimScheduler()
        self.bus = MemoryBus(self.sched)
        self.node = LinkNode(NodeContext(scenario=self.sc, plan=build_plan(self.sc, record=record), name="link",
                                         transport=self.bus.transport("link"), executor=self.sched.executor()))
        self.alive_ns: list[int] = []
        self.bus.transport("watch").watch_tokens(alive_key(self.sc.rig, "link"),
                                                 lambda k, up, t: self.alive_ns.append(t) if up else None)
        self.heard: list[bytes] = []

    def collector(self) -> None:
        self.bus.transport("orchestrator").subscribe(key(self.sc.rig, "**"), lambda s: self.heard.append(s.payload))

    def listener(self, name: str) -> None:
        """``name``'s own key, as the recorder declares it at configure."""
        self.bus.transport(name).subscribe(hears_key(self.sc.rig, name), lambda s: None)

    def advance_s(self, dt_s: float) -> None:
        self.sched.run_until(self.sched.clock.now_ns() + int(dt_s * 1e9))

    def ready_events(self) -> list[Event]:
        out = []
        for p in self.heard:
            try:
                ev = decode(Event, p)
            except MessageRejected:  # NodeStats and the rest
                continue
            if ev.kind == EventKind.READY:
                out.append(ev)
        return out


def test_a_node_heard_by_the_collector_and_its_listeners_announces_at_once() -> None:
    r = Rig()
    assert r.node.listeners() == []  # no recorder in this plan; consumers are not waited for
    r.collector()
    r.node.configure()
    t0 = r.sched.clock.now_ns()
    r.node.ready()
    r.advance_s(0.0)  # deliver what was put at t0
    assert r.alive_ns == [t0] and len(r.ready_events()) == 1
    assert r.node.counters.snapshot("link", 0, t0, None, False, False, None).counters.get(Counter.UNHEARD_READY, 0) == 0


def test_a_node_waits_for_a_subscriber_of_its_stats_and_then_announces() -> None:
    r = Rig()
    r.node.configure()
    r.node.ready()
    r.advance_s(0.1)
    assert r.alive_ns == []  # nobody would hear it: not announced yet
    r.collector()
    t_sub = r.sched.clock.now_ns()
    r.advance_s(2 * HEARD_POLL_S)
    assert len(r.alive_ns) == 1 and t_sub <= r.alive_ns[0] <= t_sub + int(HEARD_POLL_S * 1e9) + 1
    assert len(r.ready_events()) == 1  # the collector heard the ready event


def test_with_a_recorder_in_the_plan_a_node_also_waits_for_the_recorders_own_key() -> None:
    r = Rig(record=True)
    assert r.node.listeners() == ["recorder"]
    r.collector()  # the orchestrator's subscription (hil/<rig>/**) is known, the recorder's is not yet
    r.node.configure()
    r.node.ready()
    r.advance_s(0.1)
    assert r.alive_ns == []
    r.listener("recorder")
    t_sub = r.sched.clock.now_ns()
    r.advance_s(2 * HEARD_POLL_S)
    assert len(r.alive_ns) == 1 and r.alive_ns[0] >= t_sub


def test_a_node_nobody_hears_announces_after_the_wait_and_counts_it() -> None:
    r = Rig()
    r.node.configure()
    t0 = r.sched.clock.now_ns()
    r.node.ready()
    r.advance_s(HEARD_WAIT_S - 0.01)
    assert r.alive_ns == []
    r.advance_s(0.02)
    assert len(r.alive_ns) == 1 and r.alive_ns[0] >= t0 + int(HEARD_WAIT_S * 1e9)
    snap = r.node.counters.snapshot("link", 0, r.sched.clock.now_ns(), None, False, False, None)
    assert snap.counters[Counter.UNHEARD_READY] == 1


def test_a_start_that_came_first_ends_the_wait() -> None:
    r = Rig()
    r.node.configure()
    r.node.ready()
    r.advance_s(0.1)
    assert r.alive_ns == []
    now = r.sched.clock.now_ns()
    r.bus.transport("orchestrator").publisher(key(r.sc.rig, "events"), "reliable").put(
        encode(Event(seq=0, t_sample_ns=now, t_pub_ns=now, node="orchestrator", kind=EventKind.START)))
    r.advance_s(2 * HEARD_POLL_S)
    assert len(r.alive_ns) == 1 and r.alive_ns[0] < now + int(HEARD_WAIT_S * 1e9)


def test_a_stop_while_waiting_never_announces() -> None:
    r = Rig()
    r.node.configure()
    r.node.ready()
    r.node.request_stop("test")
    r.advance_s(HEARD_WAIT_S + 0.1)
    assert r.alive_ns == []


def test_the_readiness_probes_are_closed_once_the_node_announced() -> None:
    r = Rig(record=True)
    made = []
    probe = r.node.transport.probe

    def spy(k: str):  # type: ignore[no-untyped-def]
        made.append(probe(k))
        return made[-1]

    r.node.transport.probe = spy  # type: ignore[method-assign]
    r.collector()
    r.listener("recorder")
    r.node.configure()
    r.node.ready()
    r.advance_s(0.0)
    assert len(r.ready_events()) == 1 and len(made) == 2  # stats and the recorder's own key
    assert all(not p.open for p in made)
