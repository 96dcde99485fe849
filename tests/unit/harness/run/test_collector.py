"""The orchestrator's collector: bounded drains, heartbeats noted at receipt."""

from __future__ import annotations

from harness.run.collector import Collector
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus
from harness.wire.codec import encode
from harness.wire.messages import Event, NodeStats
from harness.wire.enums import EventKind
from harness.wire.topics import EVENTS, Qos, key


def _rig() -> tuple[SimScheduler, Collector, object, object]:
    sched = SimScheduler()
    bus = MemoryBus(sched)
    col = Collector(bus.transport("orchestrator"), "r0")
    node = bus.transport("plant")
    events = node.publisher(key("r0", EVENTS.name), Qos.LIFECYCLE)
    stats = node.publisher(key("r0", "stats/plant"), Qos.LIFECYCLE)
    return sched, col, events, stats


def _event(i: int) -> bytes:
    return encode(Event(seq=i, t_sample_ns=i, t_pub_ns=i, node="plant", kind=EventKind.READY))


def test_a_drain_with_a_budget_leaves_the_rest_for_the_next_call() -> None:
    sched, col, events, _ = _rig()
    for i in range(500):
        events.put(_event(i))
    sched.run_until(sched.clock.now_ns())
    assert col.backlog == 500
    first = col.drain(budget_s=0.0)  # spent at once: one batch of 64, then it stops
    assert len(first) == 64 and col.backlog == 436
    rest = col.drain()
    assert len(rest) == 436 and col.backlog == 0
    assert [r.msg.seq for r in first + rest] == list(range(500)) and len(col.items) == 500


def test_a_heartbeat_counts_from_its_receipt_not_from_its_decoding() -> None:
    sched, col, events, stats = _rig()
    for i in range(200):
        events.put(_event(i))
    t_hb = sched.clock.now_ns() + 1_000
    sched.run_until(t_hb - 1)
    sched.clock.advance_to(t_hb)
    stats.put(encode(NodeStats(seq=0, t_sample_ns=t_hb, t_pub_ns=t_hb, node="plant")))
    sched.run_until(t_hb)
    assert col.heartbeat_ns == {"plant": t_hb}  # before any drain: the backlog does not hide it
    col.drain(budget_s=0.0)
    assert col.backlog > 0 and col.heartbeat_ns == {"plant": t_hb}
