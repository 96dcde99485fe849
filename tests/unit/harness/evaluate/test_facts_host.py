"""harness.evaluate.facts: the run_end event carries the end of the run's host facts (load average,
how busy the CPUs were) into a summary rebuilt from events (a recording), as the live run has them."""

from __future__ import annotations

from harness.evaluate.data import RunData
from harness.evaluate.facts import RunFacts, record_from_events
from harness.evaluate.source import Received
from harness.wire import Event, EventKind
from harness.wire.messages import HostInfo, RunInfo

HOST = HostInfo(hostname="h", cpus=2, python="3.11", platform="linux", load_average_start=[0.5, 0.4, 0.3])


def events(end_host: HostInfo | None) -> RunData:
    info = RunInfo(run_id="r1", scenario={"rig": "rig0", "duration_s": 2.0}, plan={}, topology="local", host=HOST)
    facts = RunFacts(run_id="r1", t_start_ns=10, t_stop_ns=20, host=end_host)
    msgs = [Event(seq=0, t_sample_ns=5, t_pub_ns=5, node="orchestrator", kind=EventKind.RUN_INFO, run=info),
            Event(seq=1, t_sample_ns=50, t_pub_ns=50, node="orchestrator", kind=EventKind.RUN_END, end=facts.run_end())]
    return RunData("rig0", [Received("events", m, m.t_pub_ns) for m in msgs])


def test_the_run_end_facts_reach_the_host_of_a_summary_rebuilt_from_events() -> None:
    live = HOST.model_copy(update={"load_average_end": [1.5, 0.6, 0.4], "cpu_busy_fraction": 0.73})
    host = record_from_events(events(live)).facts.host
    assert host is not None and host.load_average_end == [1.5, 0.6, 0.4] and host.cpu_busy_fraction == 0.73
    assert host.load_average_start == [0.5, 0.4, 0.3]  # from run_info


def test_a_run_end_without_them_leaves_the_host_of_run_info() -> None:
    host = record_from_events(events(None)).facts.host
    assert host == HOST
