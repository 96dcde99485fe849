"""What supervision observed beside the messages (run id, window, processes, failures, stop reason),
and how to read it back from the orchestrator's ``run_info``/``run_end`` events — so a summary can
be rebuilt from a recording alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from harness.evaluate.data import RunData
from harness.scenario import Scenario, scenario_from_dict
from harness.wire.enums import EventKind, Role
from harness.wire.messages import Event, HostInfo, ProcessInfo, RunEnd, RunInfo
from harness.wire.plan import RunPlan, standard_plan


@dataclass(frozen=True)
class RunFacts:
    """All times monotonic ns of the orchestrator's host."""

    run_id: str
    t_start_ns: int | None  # the orchestrator's start event (None: never started)
    t_stop_ns: int | None  # when the run window ended (duration reached, failure or interrupt)
    processes: Mapping[str, ProcessInfo] = field(default_factory=dict)
    failures: Sequence[str] = ()  # supervision reasons: died / hung / not ready, naming the node
    interrupted: bool = False
    interrupt_signal: str | None = None  # e.g. "SIGINT"; None = stopped by the caller's stop event
    topology: str = ""
    theory: Mapping[str, Any] | None = None
    theory_reason: str | None = None
    wall_time_s: float | None = None
    host: HostInfo | None = None

    def run_end(self) -> RunEnd:
        """The ``run_end`` event payload carrying these facts."""
        # interrupted first: a signal before start is still the run's interrupt (t_start_ns None says it never started)
        reason = ("interrupted" if self.interrupted else "not_started" if self.t_start_ns is None
                  else "failure" if self.failures else "completed")
        return RunEnd(run_id=self.run_id, t_start_ns=self.t_start_ns, t_stop_ns=self.t_stop_ns, stop_reason=reason,
                      interrupt_signal=self.interrupt_signal, failures=list(self.failures),
                      processes=dict(self.processes), theory=None if self.theory is None else dict(self.theory),
                      theory_reason=self.theory_reason, wall_time_s=self.wall_time_s,
                      load_average_end=None if self.host is None else self.host.load_average_end,
                      cpu_busy_fraction=None if self.host is None else self.host.cpu_busy_fraction)


@dataclass(frozen=True)
class RunRecord:
    """A run as its events describe it: the resolved scenario, the plan and the facts."""

    scenario: Scenario
    plan: RunPlan
    facts: RunFacts


def _last(data: RunData, kind: EventKind) -> Event | None:
    found = [m for m in data.of_type(Event) if m.node == Role.ORCHESTRATOR and m.kind == kind]
    return found[-1] if found else None


def start_time(data: RunData) -> int | None:
    """The orchestrator's ``start`` event time (None: the run never started)."""
    ev = _last(data, EventKind.START)
    return ev.t_sample_ns if ev is not None else None


def record_from_events(data: RunData) -> RunRecord:
    """Scenario, plan and facts from the ``run_info`` and ``run_end`` events (RecordingError-free:
    raises ValueError naming what is missing, so the caller can say which file lacks it)."""
    info_ev = _last(data, EventKind.RUN_INFO)
    if info_ev is None or info_ev.run is None:
        raise ValueError("no run_info event from the orchestrator (not a tarc-hil run recording?)")
    info: RunInfo = info_ev.run
    end_ev = _last(data, EventKind.RUN_END)
    end: RunEnd | None = end_ev.end if end_ev is not None else None
    scenario = scenario_from_dict(dict(info.scenario))
    plan = RunPlan.model_validate(info.plan) if info.plan else standard_plan(scenario.rig)
    host = info.host
    if end is not None:
        host = host.model_copy(update={k: v for k, v in (("load_average_end", end.load_average_end),
                                                         ("cpu_busy_fraction", end.cpu_busy_fraction))
                                       if v is not None})
    if end is None:  # the run did not end cleanly (the recorder was killed?): what the events say
        facts = RunFacts(run_id=info.run_id, t_start_ns=start_time(data), t_stop_ns=None,
                         failures=[m.detail for m in data.of_type(Event)
                                   if m.node == Role.ORCHESTRATOR and m.kind == EventKind.FAILURE],
                         topology=info.topology, theory_reason="the run_end event is missing", host=host)
    else:
        facts = RunFacts(run_id=end.run_id, t_start_ns=end.t_start_ns, t_stop_ns=end.t_stop_ns,
                         processes=end.processes, failures=end.failures,
                         # a signal names an interrupt even where stop_reason says not_started (recordings before 2026-12-25)
                         interrupted=end.stop_reason == "interrupted" or end.interrupt_signal is not None,
                         interrupt_signal=end.interrupt_signal,
                         topology=info.topology, theory=end.theory, theory_reason=end.theory_reason,
                         wall_time_s=end.wall_time_s, host=host)
    return RunRecord(scenario=scenario, plan=plan, facts=facts)
