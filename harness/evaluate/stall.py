"""Why a loop missed its deadlines (issue 8, item 6): the stalls of the plant and the controller.

A run on a loaded machine fails for a reason that is not the controller's: the plant's loop wakes
late and skips physics time (``dropped_ns``), or the controller wakes late, or commands stop
arriving. The verdict must say which, with numbers, instead of only "watchdog tripped". Every
figure here is over the run window [t_start_ns, t_stop_ns]:

- plant: the longest gap between consecutive PlantTruth samples (the plant publishes one at every
  sensing instant it runs: a gap is its loop not running), and the increase of its counters
  ``catch_up_overruns`` (wake-ups later than ``transport.max_catch_up_s``), ``dropped_ns`` (late
  time it did not integrate: the physics skipped) and ``overruns`` (sensing instants missed),
  from its start snapshot to its last NodeStats sampled by t_stop_ns;
- controller: the longest gap between its consecutive samples (ControllerTelemetry), and its
  ``deadline_misses`` and ``skipped_samples``; ``grid_late_start`` (instants over before its
  sampling grid's anchor arrived) and ``anchor_fallback`` (no anchor: the grid anchored on start);
- command path: the longest gap between consecutive applications at the plant (CommandApplied).

A component counts as stalled when its own counters say so (plant: a catch-up overrun, dropped time
or a missed sensing instant; controller: a skipped sample, a start more than three instants late
or on the fallback anchor), or — for the last heartbeat's blind
spot — when its longest gap is beyond what lost messages explain (plant: longer than
``transport.max_catch_up_s``; controller and command path: more than three periods: a message
lost in transit only leaves a gap of two). ``cause`` names every stalled one, e.g. "plant loop
stalled 162 ms: catch_up_overruns=1, dropped 112 ms, 31 sensing instants missed", then how busy the
machine's CPUs were over the run window (``cpu_busy_fraction``: the CPUs' idle time, read by the
orchestrator) with each node's share (``cpu_use``, CPUs, from its counter ``cpu_us``), and the load
average at the end. The load average alone misleads here: it decays over a minute, so a run of a few
seconds barely moves it. And where real-time tasks keep a CPU busy, Linux still gives that CPU's
ordinary tasks (the recorder, the orchestrator) a stretch of it (RT throttling, or the fair server of
kernels from 6.12: by default 50 ms in each second), and the real-time ones wait meanwhile.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict

from harness.evaluate.data import RunData, in_window
from harness.scenario import Scenario
from harness.wire.enums import Counter, Role
from harness.wire.messages import CommandApplied, ControllerTelemetry, HostInfo, NodeStats, PlantTruth


class StallReport(BaseModel):
    """The stall figures of the module docstring (None: not observed); ``cause``: the text."""

    model_config = ConfigDict(frozen=True)
    plant_max_gap_s: float | None
    plant_period_s: float
    catch_up_overruns: int
    dropped_ns: int
    overruns: int
    controller_max_gap_s: float | None
    controller_period_s: float
    deadline_misses: int
    skipped_samples: int
    grid_late_start: int = 0
    anchor_fallback: int = 0
    applied_max_gap_s: float | None
    load_average_end: list[float] | None = None
    cpus: int | None = None
    cpu_busy_fraction: float | None = None
    cpu_use: dict[str, float] = {}
    plant_stalled: bool
    controller_stalled: bool
    commands_stalled: bool
    cause: str | None


def _max_gap_s(times_ns: Sequence[int]) -> float | None:
    t = np.unique(np.asarray(times_ns, dtype=np.int64))
    return float(np.max(np.diff(t))) / 1e9 if t.size >= 2 else None


def _per_node(data: RunData, keep: Callable[[NodeStats], bool], latest: bool) -> dict[str, NodeStats]:
    """Per node, its latest (``latest``; else its earliest) NodeStats that ``keep`` takes, by (t_sample_ns, seq)."""
    out: dict[str, NodeStats] = {}
    for m in data.of_type(NodeStats):
        if keep(m):
            cur = out.get(m.node)
            if cur is None or ((m.t_sample_ns, m.seq) >= (cur.t_sample_ns, cur.seq)) == latest:
                out[m.node] = m
    return out


def _window_end(data: RunData, t_stop_ns: int | None) -> dict[str, NodeStats]:
    """Per node, its last NodeStats sampled by t_stop_ns."""
    return _per_node(data, lambda m: in_window(m.t_sample_ns, None, t_stop_ns), latest=True)


def window_counters(data: RunData, node: str, t_start_ns: int | None, t_stop_ns: int | None) -> dict[str, int]:
    """A node's counters gained inside the run window: its last NodeStats sampled by t_stop_ns
    minus its baseline at t_start_ns (its start snapshot; zero counters when none)."""
    if t_start_ns is None:
        return {}
    base = data.baseline_stats(t_start_ns).get(node)
    end = _window_end(data, t_stop_ns).get(node)
    if end is None:
        return {}
    b = base.counters if base is not None else {}
    return {k: min(COUNTER_MAX, max(0, int(v) - int(b.get(k, 0)))) for k, v in end.counters.items()}


COUNTER_MAX = 2**63 - 1
"""Counter gains are clamped to it: NodeStats come from the network, and a bigger integer (the schema
allows any) would overflow the float arithmetic of the figures here."""


def cpu_use(data: RunData, t_start_ns: int | None, t_stop_ns: int | None,
            cpus: int | None = None) -> dict[str, float]:
    """Each node's CPU use over the run window, in CPUs (1.0: one CPU the whole time): the gain of its
    counter ``cpu_us`` (its process's CPU time, every thread of it, counted from its activation) from
    its start snapshot to its last NodeStats sampled by t_stop_ns, over the time between the two —
    or, its start snapshot lost in transit (NodeStats are dropped, never waited for, under
    congestion), from its first NodeStats after the start (both stamps of the node's own clock).
    Left out: a node without the counter (lockstep, where the nodes share one process); one whose
    span is under half the window (a node the loop left without CPU — the recorder under a 1 kHz
    loop on two CPUs — took its start late and sent no heartbeat until the stop: its share over the
    moment it did run would say nothing of the window); and figures no process can show (a counter
    that went back, or more CPUs than ``cpus``, the machine's, with 5 % for the stamps)."""
    if t_start_ns is None or t_stop_ns is None:
        return {}
    bases = data.baseline_stats(t_start_ns)
    firsts = _per_node(data, lambda m: Counter.CPU_US in m.counters and in_window(m.t_sample_ns, t_start_ns, t_stop_ns),
                       latest=False)
    out = {}
    for node, end in sorted(_window_end(data, t_stop_ns).items()):
        base = bases.get(node)
        base = base if base is not None and base.start else firsts.get(node)
        if base is None or Counter.CPU_US not in end.counters:
            continue
        span_ns = end.t_sample_ns - base.t_sample_ns
        gain_us = end.counters[Counter.CPU_US] - base.counters.get(Counter.CPU_US, 0)
        if span_ns <= 0 or span_ns < (t_stop_ns - t_start_ns) / 2 or not 0 <= gain_us <= COUNTER_MAX:
            continue
        share = gain_us / (span_ns / 1000)
        if cpus is None or share <= 1.05 * cpus:
            out[node] = round(share, 3)
    return out


def stall_report(data: RunData, scenario: Scenario, t_start_ns: int | None, t_stop_ns: int | None,
                 host: HostInfo | None = None) -> StallReport:
    """The stalls of the run window (module docstring)."""
    sc = scenario.resolved()
    period = 1.0 / sc.transport.sensing_rate_hz
    plant = window_counters(data, Role.PLANT, t_start_ns, t_stop_ns)
    ctrl = window_counters(data, Role.CONTROLLER, t_start_ns, t_stop_ns)
    p_gap = _max_gap_s([m.t_sample_ns for m in data.of_type(PlantTruth) if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)])
    c_gap = _max_gap_s([m.t_sample_ns for m in data.of_type(ControllerTelemetry)
                        if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)])
    a_gap = _max_gap_s([m.t_sample_ns for m in data.of_type(CommandApplied) if in_window(m.t_sample_ns, t_start_ns, t_stop_ns)])
    cu = plant.get(Counter.CATCH_UP_OVERRUNS, 0)
    dropped = plant.get(Counter.DROPPED_NS, 0)
    over = plant.get(Counter.OVERRUNS, 0)
    dm = ctrl.get(Counter.DEADLINE_MISSES, 0)
    sk = ctrl.get(Counter.SKIPPED_SAMPLES, 0)
    late = ctrl.get(Counter.GRID_LATE_START, 0)
    fallback = ctrl.get(Counter.ANCHOR_FALLBACK, 0)
    h = sc.h_s
    plant_stalled = bool(dropped > 0 or cu > 0 or over > 0 or (p_gap is not None and p_gap > sc.transport.max_catch_up_s))
    late_start = bool(late > 3 or fallback > 0)
    ctrl_late = bool(sk > 0 or (c_gap is not None and c_gap > 3.0 * h))
    ctrl_stalled = ctrl_late or late_start
    cmd_stalled = bool(a_gap is not None and a_gap > 3.0 * h)
    parts = []
    if plant_stalled:
        parts.append(f"plant loop stalled {_ms(p_gap)} (longest gap between its samples, period {period * 1e3:g} ms): "
                     f"catch_up_overruns={cu}, dropped {dropped / 1e6:.4g} ms, {over} sensing instant(s) missed")
    if ctrl_late:
        parts.append(f"controller stalled {_ms(c_gap)} (longest gap between its samples, h = {h * 1e3:g} ms): "
                     f"deadline_misses={dm}, skipped_samples={sk}")
    if late_start:
        parts.append(f"controller's sampling grid started {late} instant(s) ({late * h * 1e3:.4g} ms) late: its "
                     f"anchor (the plant's or bridge's t0) arrived after them" + (
                         f" (anchor_fallback={fallback}: none in time, the grid anchored on the start event)"
                         if fallback else ""))
    if cmd_stalled and not ctrl_stalled and not plant_stalled:
        parts.append(f"no command applied for {_ms(a_gap)} (longest gap between applications) while both loops ran "
                     "on time: the command path (transport) stalled")
    load = host.load_average_end if host is not None else None
    cpus = host.cpus if host is not None else None
    busy = host.cpu_busy_fraction if host is not None else None
    use = cpu_use(data, t_start_ns, t_stop_ns, cpus)
    if parts and (busy is not None or use):
        nodes = "the nodes used " + ", ".join(f"{n} {v:.2f}" for n, v in use.items()) + " CPU" if use else ""
        parts.append(nodes if busy is None else f"CPUs {busy * 100:.0f} % busy over the run ({cpus or '?'} CPU(s))"
                     + (": " + nodes if nodes else ""))
    if parts and load:
        parts.append(f"load average {load[0]:.2f} on {cpus or '?'} CPU(s) at the end of the run")
    return StallReport(
        plant_max_gap_s=p_gap, plant_period_s=period, catch_up_overruns=cu, dropped_ns=dropped, overruns=over,
        controller_max_gap_s=c_gap, controller_period_s=h, deadline_misses=dm, skipped_samples=sk,
        grid_late_start=late, anchor_fallback=fallback,
        applied_max_gap_s=a_gap, load_average_end=load, cpus=cpus, cpu_busy_fraction=busy, cpu_use=use,
        plant_stalled=plant_stalled,
        controller_stalled=ctrl_stalled, commands_stalled=cmd_stalled, cause="; ".join(parts) or None)


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.4g} ms"


def dropped_time_text(r: StallReport, scenario: Scenario) -> str | None:
    """The reason (or warning) for skipped physics time, None when the plant dropped none."""
    if r.dropped_ns <= 0:
        return None
    sc = scenario.resolved()
    return (f"the plant skipped {r.dropped_ns / 1e6:.4g} ms of physics time (dropped_ns = {r.dropped_ns}, "
            f"catch_up_overruns = {r.catch_up_overruns}: wake-ups later than transport.max_catch_up_s = "
            f"{sc.transport.max_catch_up_s:g} s): the emulated robot did not run in real time, so this run does not "
            f"judge the controller" + (f"; {r.cause}" if r.cause else ""))
