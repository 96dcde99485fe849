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


def _stats(seq: int, pid: int) -> bytes:
    return encode(NodeStats(seq=seq, t_sample_ns=seq + 1, t_pub_ns=seq + 1, node="plant", pid=pid))


def test_a_second_process_running_as_a_node_is_noticed() -> None:
    """A second `tarc-hil node plant` joining a run (by hand, on another host) went unnoticed: its
    sensors at rest reached the controller and the run failed as 'diverged'. Its NodeStats show it: another
    pid, or (two hosts, the same pid) a seq lower than the last."""
    sched, col, _, stats = _rig()
    for seq in range(3):
        stats.put(_stats(seq, 40))
    stats.put(_stats(3, 40))
    sched.run_until(sched.clock.now_ns())
    col.drain()
    assert col.second_process == {}
    stats.put(_stats(0, 77))
    stats.put(_stats(4, 40))
    sched.run_until(sched.clock.now_ns())
    col.drain()
    assert col.second_process == {"plant": "NodeStats from pid 77 after pid 40"}  # the first sign kept

    sched, col, _, stats = _rig()
    for seq in (5, 6, 2):
        stats.put(_stats(seq, 1))  # pid 1 in two containers
    sched.run_until(sched.clock.now_ns())
    col.drain()
    assert col.second_process == {"plant": "NodeStats seq 2 after seq 6 (pid 1 both)"}
