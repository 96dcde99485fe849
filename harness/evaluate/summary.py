"""The RunSummary of a run (DIR/summary.json), from a MessageSource and the run's facts.

``summarize`` is the one path: the orchestrator calls it on its collector at the end of a run,
a lockstep run on its in-memory copy, ``tarc-hil report`` on a recording. Scenario, plan and facts
default to what the orchestrator's ``run_info``/``run_end`` events say (``harness.evaluate.facts``).
Tracking uses the definitions of ``harness.evaluate.tracking`` (shared with ``sim``), with the
reference evaluated at t = (t_sample_ns − t0_ns)/1e9 and t0 from ``harness.evaluate.origin``: the
controller's own origin, so the error is the one the loop actually regulated.
"""

from __future__ import annotations

import math
from typing import Any, Literal, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from harness.evaluate.accounting import MessageCounts, message_accounting, rejections
from harness.evaluate.can import NO_EMULATOR_NOTE, CanSummary, can_command_path, can_summary, no_emulator_reasons
from harness.evaluate.clocks import ClockSyncSummary, evaluation_clock
from harness.evaluate.data import RunData, in_window
from harness.evaluate.facts import RunFacts, record_from_events
from harness.evaluate.links import LinkSummary, link_summaries
from harness.evaluate.origin import time_origin
from harness.evaluate.safety import SafeStop, safety_facts
from harness.evaluate.source import MessageSource
from harness.evaluate.stall import StallReport, dropped_time_text, stall_report
from harness.evaluate.stats import Percentiles
from harness.evaluate.theory_check import TheoryCheck, theory_check, theory_reasons, theory_warnings
from harness.evaluate.timing import (commands_fate, deadline_misses, final_c_hat, loop_stages, node_counters,
                                    timing_metrics)
from harness.evaluate.tracking import NO_TRACKING, Tracking, tracking_metrics
from harness.evaluate.verdict import non_finite_samples, verdict_reasons, watchdog_trips_in_window
from harness.scenario import Scenario, build_reference
from harness.wire.messages import CommandApplied, Event, HostInfo, PlantTruth, ProcessInfo
from harness.wire.plan import RunPlan


class EventRecord(BaseModel):
    """One event of the run: kind, node, time (ns, and s since start) and its text."""

    model_config = ConfigDict(frozen=True)
    kind: str
    node: str
    t_ns: int
    t_s: float | None
    detail: str = ""


class RunSummary(BaseModel):
    """DIR/summary.json of ``tarc-hil run``. Times in s, errors in rad, distances in m.

    duration_s is measured (t_stop_ns − t_start_ns); h_s is the configured sampling interval (the
    measured one is sampling_interval_s); t0_ns/t0_source: the origin of run time for the
    tracking metrics. scenario: the resolved scenario (every auto value written out). processes:
    spawned nodes' pid and exit code (−N: killed by signal N); external nodes' pid from their
    NodeStats; each node's scheduling (``scheduling``: policy, priority, mlocked, the CPU latency limit it
    held, why less than asked) from its NodeStats. node_counters: each node's last NodeStats counters (cumulative since the node
    started: they include what happened outside the run window, unlike watchdog_trips).
    messages: per-stream accounting over the run window (``harness.evaluate.accounting``).
    watchdog_trips: plant watchdog trips inside the run window. rejections: stream → reason →
    count. events: every event of the run. host: the machine, with the load average at start
    and end and how busy its CPUs were over the run window (``cpu_busy_fraction``). links: what each impaired link did (``harness.evaluate.links``: measured delays,
    sent / delivered / lost / duplicated / reordered). safe_stop: the first watchdog trip and a
    divergence stop, with their times, and the torque at the plant's last truth sample
    (``harness.evaluate.safety``). can: the CAN link's
    figures (``harness.evaluate.can``; None for a direct run); over CAN, command_path_s joins the
    robot's applied frames to the controller's commands through the bridge's frame records, and
    without an emulator (a real robot) the verdict judges only what the bus shows (``can.note``).
    loop_stages_s: the loop cut at the nodes' stage times, stage → duration (``harness.evaluate.timing``:
    sensor publish, transport, wake-up, decode, law, encode, put, plant wake-up, apply; empty over CAN).
    effective_delay_s: the held command's data age read at the PlantTruth samples; the
    exact distribution over time is ``theory_check.timing.effective_delay_s``.
    theory_check: the run against Theorem 1, the exact sampled region and UUB, with the tracking
    bounds (``harness.evaluate.theory_check``); stalls: what stalled in the plant, the controller
    or the command path, with each node's CPU use (``cpu_use``, in CPUs) (``harness.evaluate.stall``); warnings: what did not fail the run but must
    not pass silently (e.g. skipped physics time with verdict.fail_on_dropped_time = false).
    """

    model_config = ConfigDict(frozen=True)
    verdict: Literal["pass", "fail"]
    reasons: list[str]
    run_id: str
    rig: str
    scenario: dict[str, Any]
    controller: str
    plant: str
    h_s: float
    duration_s: float | None
    t_start_ns: int | None
    t_stop_ns: int | None
    t0_ns: int | None
    t0_source: str
    processes: dict[str, ProcessInfo]
    topology: str
    sampling_interval_s: Percentiles | None
    loop_latency_s: Percentiles | None
    effective_delay_s: Percentiles | None
    measurement_age_s: Percentiles | None = None
    command_path_s: Percentiles | None = None
    loop_stages_s: dict[str, Percentiles] = {}
    messages: dict[str, MessageCounts]
    rejections: dict[str, dict[str, int]] = {}
    deadline_misses: int | None
    final_c_hat: float | None = None
    node_counters: dict[str, dict[str, int]] = {}
    commands_applied: int
    commands_sampled: int | None = Field(None, description="the controller's commands sampled in the run window "
                                         "(``harness.evaluate.timing.commands_fate``)")
    commands_not_applied: int | None = Field(None, description="of those, the ones the plant never applied (at any "
                                             "time: one still on its way when the window closed is not counted)")
    watchdog_trips: int
    diverged: bool
    rms_tracking_error_rad: float | None
    max_tracking_error_rad: float | None
    rms_cross_track_m: float | None
    max_cross_track_m: float | None
    theory: dict[str, Any] | None
    theory_reason: str | None = None
    events: list[EventRecord] = []
    host: HostInfo | None = None
    artifacts: dict[str, str | None]
    wall_time_s: float | None = None
    links: dict[str, LinkSummary] = {}
    safe_stop: SafeStop | None = None
    clock_sync: ClockSyncSummary | None = None
    theory_check: TheoryCheck | None = None
    stalls: StallReport | None = None
    warnings: list[str] = []
    can: CanSummary | None = None

    def to_json(self) -> dict[str, Any]:
        return _clean(self.model_dump(mode="json"))


def _clean(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def run_tracking(scenario: Scenario, data: RunData, t0_ns: int, t_stop_ns: int | None, reference: Any) -> Tracking:
    """Tracking figures from the PlantTruth samples in [t0_ns, t_stop_ns] (duplicates counted once)."""
    by_seq: dict[int, PlantTruth] = {}
    for m in data.of_type(PlantTruth):
        if in_window(m.t_sample_ns, t0_ns, t_stop_ns):
            by_seq.setdefault(m.seq, m)
    rows = sorted(by_seq.values(), key=lambda m: m.t_sample_ns)
    if not rows:
        return NO_TRACKING
    t = np.array([(m.t_sample_ns - t0_ns) / 1e9 for m in rows])
    q = np.array([m.q_rad for m in rows], dtype=float)
    qd = np.array([reference.sample(float(ti)).q for ti in t], dtype=float)
    e = np.linalg.norm(q - qd, axis=1)
    poses = [m.pose for m in rows]
    pose = np.array(poses, dtype=float) if all(p is not None for p in poses) else None
    return tracking_metrics(scenario, t, e, pose, reference)


def _with_stats_pids(processes: Mapping[str, ProcessInfo], data: RunData) -> dict[str, ProcessInfo]:
    """External nodes get the pid they report in NodeStats; every node the scheduling it reports there."""
    stats = data.last_stats()
    out = {}
    for name, p in processes.items():
        st = stats.get(name)
        if p.pid is None and st is not None and st.pid is not None:
            p = p.model_copy(update={"pid": st.pid})
        if p.scheduling is None and st is not None and st.scheduling is not None:
            p = p.model_copy(update={"scheduling": st.scheduling})
        out[name] = p
    return out


def _events(data: RunData, t_start_ns: int | None) -> list[EventRecord]:
    out = []
    for m in data.of_type(Event):
        t_s = None if t_start_ns is None else (m.t_sample_ns - t_start_ns) / 1e9
        out.append(EventRecord(kind=str(m.kind), node=m.node, t_ns=m.t_sample_ns, t_s=t_s, detail=m.detail[:300]))
    return sorted(out, key=lambda e: (e.t_ns, e.node, e.kind))


def summarize(source: MessageSource | RunData, scenario: Scenario | None = None, plan: RunPlan | None = None,
              facts: RunFacts | None = None, reference: Any = None,
              artifacts: Mapping[str, str | None] | None = None) -> RunSummary:
    """The whole RunSummary of one run: metrics from the messages, verdict from the rules.

    Missing scenario / plan / facts are read from the orchestrator's events in the source
    (``record_from_events``; ValueError when they are absent)."""
    data = source if isinstance(source, RunData) else RunData.of(source)
    if scenario is None or plan is None or facts is None:
        record = record_from_events(data)
        scenario = scenario or record.scenario
        plan = plan or record.plan
        facts = facts or record.facts
    scenario = scenario.resolved()
    data, clock_sync = evaluation_clock(data, plan, scenario.transport.clock_offset_ns)  # one clock
    if reference is None:
        reference = build_reference(scenario)
    timing = timing_metrics(data, facts.t_start_ns, facts.t_stop_ns)
    applied = [m for m in data.of_type(CommandApplied) if in_window(m.t_sample_ns, facts.t_start_ns, facts.t_stop_ns)]
    commands_applied = len({m.seq for m in applied}) if facts.t_start_ns is not None else 0
    real_robot = plan.can is not None and not plan.can.emulator  # a real robot: no plant/applied to match against
    fate = None if real_robot else commands_fate(data, facts.t_start_ns, facts.t_stop_ns, plan.can is not None)
    if facts.t_start_ns is not None:
        t0, t0_source = time_origin(data, reference, facts.t_start_ns)
        tracking = run_tracking(scenario, data, t0, facts.t_stop_ns, reference)
    else:
        t0, t0_source = None, "never started"
        tracking = NO_TRACKING
    watchdog = watchdog_trips_in_window(data, facts.t_start_ns, facts.t_stop_ns)
    non_finite = non_finite_samples(data, facts.t_start_ns, facts.t_stop_ns)
    c_hat = final_c_hat(data)
    check = theory_check(scenario, data, facts.t_start_ns, facts.t_stop_ns, t0, reference, facts.theory,
                         facts.theory_reason, c_hat) if facts.t_start_ns is not None else None
    stalls = stall_report(data, scenario, facts.t_start_ns, facts.t_stop_ns, facts.host)
    exact = check.timing.effective_delay_s if check is not None else None
    can = can_summary(data, plan)
    if plan.can is not None:
        timing["command_path_s"] = can_command_path(data, facts.t_start_ns, facts.t_stop_ns)
    # a real robot has no plant/applied: that rule gives way to what the bus shows (no_emulator_reasons)
    reasons = verdict_reasons(scenario, facts, tracking, 1 if real_robot else commands_applied, watchdog,
                              timing["effective_delay_s"], non_finite, stall_cause=stalls.cause,
                              exact_delay_max_s=exact.max if exact else None)
    if real_robot:
        reasons += no_emulator_reasons(can, float(scenario.transport.watchdog_s or 0.0),
                                       scenario.verdict.fail_on_watchdog_trip)
        if can is not None:
            can = can.model_copy(update={"note": "; ".join(x for x in (can.note, NO_EMULATOR_NOTE) if x)})
    safe = safety_facts(data, facts.t_start_ns, facts.t_stop_ns, facts.failures)
    if watchdog > 0 and scenario.verdict.fail_on_watchdog_trip and safe.first_watchdog_trip_s is not None:
        reasons.append(f"plant watchdog first tripped at t = {safe.first_watchdog_trip_s:.3f} s after start "
                       f"(zero torque from then until a fresh command): {safe.first_watchdog_trip}")
    if safe.first_estop_s is not None:
        reasons.append(f"the robot's e-stop latched at t = {safe.first_estop_s:.3f} s after start (zero torque, "
                       f"commands refused until a valid CLEAR): {safe.first_estop}")
    warnings: list[str] = []
    if not real_robot and commands_applied > 0 and tracking.rms_tracking_error_rad is None:
        window_s = None if facts.t_start_ns is None or facts.t_stop_ns is None else (facts.t_stop_ns - facts.t_start_ns) / 1e9
        transient_s = scenario.sim.transient_s
        if window_s is not None and window_s <= transient_s:
            why = (f"the run window ({window_s:.3g} s) ended before t = sim.transient_s = {transient_s:g} s: run longer "
                   "than the transient or lower sim.transient_s")
        else:
            why = f"no plant truth at t >= sim.transient_s = {transient_s:g} s reached the evaluation (lost or not recorded)"
        warnings.append(f"tracking not judged: {why}; the error, cross-track and saturation limits were not checked")
    dropped = dropped_time_text(stalls, scenario)
    if dropped is not None:
        (reasons if scenario.verdict.fail_on_dropped_time else warnings).append(
            dropped + ("" if scenario.verdict.fail_on_dropped_time else " (verdict.fail_on_dropped_time = false)"))
    if check is not None and commands_applied > 0:
        reasons += theory_reasons(check, scenario, stalls.cause)
        warnings += theory_warnings(check)
    duration = None
    if facts.t_start_ns is not None and facts.t_stop_ns is not None:
        duration = (facts.t_stop_ns - facts.t_start_ns) / 1e9
    return RunSummary(
        verdict="fail" if reasons else "pass",
        reasons=reasons,
        run_id=facts.run_id,
        rig=scenario.rig,
        scenario=scenario.model_dump(mode="json"),
        controller=scenario.controller.kind,
        plant=scenario.plant,
        h_s=scenario.h_s,
        duration_s=duration,
        t_start_ns=facts.t_start_ns,
        t_stop_ns=facts.t_stop_ns,
        t0_ns=t0,
        t0_source=t0_source,
        processes=_with_stats_pids(facts.processes, data),
        topology=facts.topology,
        messages=message_accounting(data, plan, facts.t_start_ns, facts.t_stop_ns),
        rejections=rejections(data),
        deadline_misses=deadline_misses(data),
        final_c_hat=c_hat,
        node_counters=node_counters(data),
        commands_applied=commands_applied,
        commands_sampled=None if fate is None else fate[0], commands_not_applied=None if fate is None else fate[1],
        watchdog_trips=watchdog,
        diverged=tracking.diverged or non_finite > 0,
        rms_tracking_error_rad=tracking.rms_tracking_error_rad,
        max_tracking_error_rad=tracking.max_tracking_error_rad,
        rms_cross_track_m=tracking.rms_cross_track_m,
        max_cross_track_m=tracking.max_cross_track_m,
        theory=dict(facts.theory) if facts.theory is not None else None,
        theory_reason=facts.theory_reason,
        events=_events(data, facts.t_start_ns),
        host=facts.host,
        artifacts=dict(artifacts) if artifacts is not None else {"mcap": None, "report": None},
        wall_time_s=facts.wall_time_s,
        links=link_summaries(data),
        safe_stop=safe,
        clock_sync=clock_sync,
        theory_check=check,
        stalls=stalls,
        warnings=warnings,
        can=can,
        loop_stages_s=loop_stages(data, facts.t_start_ns, facts.t_stop_ns) if plan.can is None else {},
        **timing,
    )
