"""harness.evaluate.facts: a run interrupted before it started (SIGINT while the nodes came up) stays
interrupted in a summary rebuilt from its events (a recording), as the live run's summary has it."""

from __future__ import annotations

import pytest

from harness.evaluate.data import RunData
from harness.evaluate.facts import RunFacts, record_from_events
from harness.evaluate.source import Received
from harness.wire import Event, EventKind
from harness.wire.messages import HostInfo, RunEnd, RunInfo

HOST = HostInfo(hostname="h", cpus=2, python="3.11", platform="linux")


def events(end: RunEnd) -> RunData:
    info = RunInfo(run_id="r1", scenario={"rig": "rig0", "duration_s": 2.0}, plan={}, topology="local", host=HOST)
    msgs = [Event(seq=0, t_sample_ns=5, t_pub_ns=5, node="orchestrator", kind=EventKind.RUN_INFO, run=info),
            Event(seq=1, t_sample_ns=50, t_pub_ns=50, node="orchestrator", kind=EventKind.RUN_END, end=end)]
    return RunData("rig0", [Received("events", m, m.t_pub_ns) for m in msgs])


@pytest.mark.parametrize("signal", ["SIGINT", None])
def test_an_interrupt_before_start_survives_the_run_end_event(signal: str | None) -> None:
    """`tarc-hil run` stopped by SIGINT before start: its summary.json (rebuilt from run.mcap) gave only
    "no commands were applied", never "interrupted by SIGINT": run_end said not_started and nothing else."""
    live = RunFacts(run_id="r1", t_start_ns=None, t_stop_ns=40, interrupted=True, interrupt_signal=signal)
    facts = record_from_events(events(live.run_end())).facts
    assert facts.interrupted and facts.interrupt_signal == signal and facts.t_start_ns is None


def test_a_recording_of_before_the_fix_with_a_signal_reads_as_interrupted() -> None:
    old = RunEnd(run_id="r1", t_start_ns=None, t_stop_ns=40, stop_reason="not_started", interrupt_signal="SIGTERM")
    facts = record_from_events(events(old)).facts
    assert facts.interrupted and facts.interrupt_signal == "SIGTERM"


def test_a_run_that_never_started_without_an_interrupt_is_not_one() -> None:
    live = RunFacts(run_id="r1", t_start_ns=None, t_stop_ns=40, failures=["node plant not ready"])
    assert live.run_end().stop_reason == "not_started"
    assert not record_from_events(events(live.run_end())).facts.interrupted
