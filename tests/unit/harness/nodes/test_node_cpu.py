"""A node that owns its process reads the process's CPU clock into its NodeStats (counter ``cpu_us``,
µs since start); one sharing its process (lockstep: no ``cpu_time_ns``) reports none."""

from __future__ import annotations

from harness.nodes.base import NodeContext
from harness.nodes.controller import ControllerNode
from harness.run.plan import build_plan
from harness.scenario import Scenario
from harness.transport.executor import SimScheduler
from harness.transport.memory import MemoryBus
from harness.wire import Event, EventKind
from harness.wire.codec import decode, encode
from harness.wire.messages import NodeStats
from harness.wire.topics import key

MS = 1_000_000


def stats_of(cpu_time_ns: object) -> list[NodeStats]:
    sc = Scenario(transport={"clock_sync_rounds": 0}).resolved()
    sched = SimScheduler()
    bus = MemoryBus(sched)
    node = ControllerNode(NodeContext(scenario=sc, plan=build_plan(sc), name="controller",
                                      transport=bus.transport("controller"), executor=sched.executor(),
                                      cpu_time_ns=cpu_time_ns))  # type: ignore[arg-type]
    got: list[NodeStats] = []
    bus.transport("watch").subscribe(key(sc.rig, "stats/controller"), lambda s: got.append(decode(NodeStats, s.payload)))
    events = bus.transport("orchestrator").publisher(key(sc.rig, "events"), "reliable")
    node.configure()
    node.ready()
    sched.run_until(sched.clock.now_ns() + MS)
    now = sched.clock.now_ns()
    events.put(encode(Event(seq=0, t_sample_ns=now, t_pub_ns=now, node="orchestrator", kind=EventKind.START)))
    sched.run_until(now + 1000 * MS)
    return got


def test_the_cpu_time_since_start_is_in_every_nodestats_from_the_start_snapshot_on() -> None:
    clock = iter(range(5_000_000, 10**12, 3_000_000))  # the process's CPU clock: 3 ms more at each reading
    got = stats_of(lambda: next(clock))
    start = [m for m in got if m.start]
    assert len(start) == 1 and start[0].counters["cpu_us"] == 0  # read at activation: the baseline
    later = [m for m in got if not m.start and m.t_sample_ns > start[0].t_sample_ns]
    assert len(later) >= 3  # heartbeats over the second that follows
    values = [m.counters["cpu_us"] for m in later]
    assert values == [3_000 * (i + 1) for i in range(len(values))]  # one reading per NodeStats, since start
    assert all("cpu_us" not in m.counters for m in got if m.t_sample_ns < start[0].t_sample_ns)


def test_a_node_sharing_its_process_reports_no_cpu_time() -> None:
    got = stats_of(None)
    assert got and all("cpu_us" not in m.counters for m in got)
