"""Lockstep: the real node classes on simulated time over the in-memory transport.

The acceptance test of the in-memory twin (issue 7): with zero transport delay and the controller
sampling at the sensing instant, a lockstep run reproduces ``harness.sim.run_sim`` — every law, same
h, same seed — to 1e-9 rad at every sample.
"""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import BaseModel

from harness.run.lockstep import run_lockstep
from harness.scenario import Scenario, build_reference
from harness.sim import run_sim
from harness.wire import PlantTruth


def truth_by_time(result) -> dict[int, PlantTruth]:
    return {r.msg.t_sample_ns: r.msg for r in result.source.messages() if isinstance(r.msg, PlantTruth)}


@pytest.mark.parametrize("sampling", ["timer", "on_sensor"])
@pytest.mark.parametrize("law", ["tarc", "ftdc", "tdc", "asmc"])
def test_lockstep_with_zero_delay_reproduces_the_sim(law: str, sampling: str) -> None:
    sc = Scenario(duration_s=3.0, seed=3, controller={"kind": law},
                  transport={"controller_phase_s": 0.0, "sampling": sampling})
    lk = run_lockstep(sc)
    sim = run_sim(sc, keep_trace=True)
    assert sim.trace is not None and lk.node_errors == {}
    ref = build_reference(sc)
    truths = truth_by_time(lk)
    t0 = lk.summary.t_start_ns
    h_ns = int(round(sc.h_s * 1e9))
    worst = 0.0
    for k, t_s in enumerate(sim.trace.t_s):
        m = truths[t0 + k * h_ns]  # the plant's truth at the controller's k-th sampling instant
        q_sim = sim.trace.e_rad[k] + ref.sample(float(t_s)).q
        worst = max(worst, float(np.max(np.abs(np.asarray(m.q_rad) - q_sim))))
    assert len(sim.trace.t_s) == int(round(sc.duration_s / sc.h_s))
    assert worst < 1e-9, worst


def test_lockstep_is_deterministic_and_passes_the_default_scenario() -> None:
    sc = Scenario(duration_s=2.5)
    a, b = run_lockstep(sc), run_lockstep(sc)

    def simulated(result) -> list[tuple[str, str, int]]:
        """Every message but the run facts of the machine (host load, wall time)."""
        return [(r.stream, r.msg.model_dump_json(), r.t_recv_ns) for r in result.source.messages()
                if not (r.stream == "events" and r.msg.kind in ("run_info", "run_end"))]

    assert simulated(a) == simulated(b) and len(simulated(a)) > 1500
    s = a.summary
    assert s.verdict == "pass", s.reasons
    assert s.commands_applied == 250 and s.watchdog_trips == 0
    assert all(c.lost == 0 for c in s.messages.values()), s.messages  # zero delay loses nothing
    assert s.sampling_interval_s is not None and s.sampling_interval_s.max == pytest.approx(sc.h_s)
    assert s.loop_latency_s is not None and s.loop_latency_s.max == pytest.approx(0.001)  # φ, nothing else


def test_a_failing_node_in_lockstep_fails_the_run_naming_it(monkeypatch) -> None:
    from harness.nodes import controller as ctl

    def broken(self, *a, **k):
        raise RuntimeError("law exploded")

    monkeypatch.setattr(ctl.ControllerNode, "_sample", broken)
    r = run_lockstep(Scenario(duration_s=1.0))
    assert "controller" in r.node_errors
    assert any(reason.startswith("node controller failed") for reason in r.summary.reasons)
    assert r.summary.verdict == "fail"


@pytest.mark.parametrize("law", ["tdc", "tarc"])
def test_lockstep_with_the_default_phase_equals_the_sim_with_that_input_latency(law: str) -> None:
    """The controller samples φ = min(1 ms, h/4) after the sensing instant and its command acts from
    then: the loop of ``sim`` with ``sim.latency_s = φ`` (two independent implementations agree)."""
    sc = Scenario(duration_s=3.0, controller={"kind": law})
    phase = sc.resolved().transport.controller_phase_s
    lk = run_lockstep(sc)
    sim = run_sim(sc.with_overrides({"sim.latency_s": phase}), keep_trace=True)
    ref = build_reference(sc)
    truths = truth_by_time(lk)
    t0, h_ns = lk.summary.t_start_ns, int(round(sc.h_s * 1e9))
    worst = max(float(np.max(np.abs(np.asarray(truths[t0 + k * h_ns].q_rad) - (sim.trace.e_rad[k] + ref.sample(float(t)).q))))
                for k, t in enumerate(sim.trace.t_s))
    assert worst < 1e-9, worst


def test_the_cyclic_collector_is_off_during_a_lockstep_run_and_restored_after(monkeypatch) -> None:
    """Off while the nodes run (nested runs too), back to what it was after, even when the run raises."""
    import gc

    from harness.nodes import controller as ctl
    from harness.run.lockstep import cyclic_gc_paused

    seen: list[bool] = []
    on_timer = ctl.ControllerNode._on_timer

    def spy(self, now):
        seen.append(gc.isenabled())
        return on_timer(self, now)

    monkeypatch.setattr(ctl.ControllerNode, "_on_timer", spy)
    assert gc.isenabled()
    run_lockstep(Scenario(duration_s=0.2))
    assert seen and not any(seen) and gc.isenabled()
    with cyclic_gc_paused():
        with cyclic_gc_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()
    gc.disable()
    try:
        with cyclic_gc_paused():
            pass
        assert not gc.isenabled()  # it was off: it stays off
    finally:
        gc.enable()
    with pytest.raises(RuntimeError):
        with cyclic_gc_paused():
            raise RuntimeError("a run that fails")
    assert gc.isenabled()


def test_a_lockstep_run_that_ends_beside_another_collects_its_garbage(monkeypatch) -> None:
    """Runs in threads may keep the collector off for a whole sweep: one that ends while another still
    runs collects once on its way out (its objects are cyclic garbage then)."""
    import gc

    from harness.run import lockstep as ls

    collected: list[bool] = []
    monkeypatch.setattr(ls.gc, "collect", lambda *a: collected.append(gc.isenabled()) or 0)
    with ls.cyclic_gc_paused():
        with ls.cyclic_gc_paused():
            pass
        assert collected == [False]  # the inner run ended beside the outer one
    assert collected == [False] and gc.isenabled()  # the last one re-enables, no forced collection


def _typed(v: object) -> object:
    """A value with the type of every part kept (1 and 1.0 differ, a list of np.float64 is no list of float)."""
    if isinstance(v, BaseModel):
        return (type(v), tuple((name, _typed(getattr(v, name))) for name in type(v).model_fields))
    if isinstance(v, dict):
        return (dict, tuple(sorted((k, _typed(x)) for k, x in v.items())))
    if isinstance(v, (list, tuple)):
        return (type(v), tuple(_typed(x) for x in v))
    return (type(v), v)


@pytest.mark.parametrize("variant", ["default", "arm2-asmc", "links", "can"])
def test_every_message_a_lockstep_node_puts_validates_back_from_its_json_to_itself(monkeypatch, variant: str) -> None:
    """The in-memory bus hands the receivers the sender's message for its bytes
    (``codec.encode(keep=True)``) where its model round-trips: sound only if parsing those bytes,
    as taken at the put, gives an equal message with the same types in every field, still at the
    end of the run (nothing mutated after the put). Every such message of four kinds of run (the
    nodes' and the run's own events) is held to it."""
    from harness.nodes import base
    from harness.run import lockstep
    from harness.run.plan import build_plan
    from harness.wire import codec

    sent: list[tuple[BaseModel, bytes]] = []

    def encode(msg: BaseModel, keep: bool = False) -> bytes:
        raw = codec.encode(msg, keep)
        sent.append((msg, raw))
        return raw

    monkeypatch.setattr(base, "encode", encode)
    monkeypatch.setattr(lockstep, "encode", encode)
    links = [{"name": "l", "direction": "both", "delay_s": 0.004, "jitter_s": 0.002, "jitter_dist": "pareto",
              "loss_pct": 2, "duplicate_pct": 5, "reorder_pct": 5}]
    sc = {"default": Scenario(duration_s=1.0),
          "arm2-asmc": Scenario(duration_s=1.0, plant="arm2", controller={"kind": "asmc"}),
          "links": Scenario(duration_s=1.0, links=links),
          "can": Scenario(duration_s=1.0)}[variant]
    r = run_lockstep(sc, plan=build_plan(sc, "virtual", in_process=True) if variant == "can" else None)
    assert r.node_errors == {} and len(sent) > 300
    kinds = set()
    for msg, raw in sent:
        if codec.round_trips(type(msg)):
            assert _typed(type(msg).model_validate_json(raw)) == _typed(msg), (type(msg).__name__, raw[:200])
            kinds.add(type(msg).__name__)
    assert {"NodeStats", "WheelSensors", "PlantTruth", "TorqueCommand", "ControllerTelemetry"} <= kinds, kinds
    assert any(type(m).__name__ == "Event" for m, _ in sent)


def test_a_message_whose_json_does_not_round_trip_reaches_the_receivers_parsed() -> None:
    """A NaN in the scenario's delay trace (a lost message) is null in the run_info event's JSON: the
    collector gets the parsed event, as a recording would, so the scenario rebuilt from the events
    is refused the same way (an Event carries free-form JSON: never handed over unparsed)."""
    import math

    from controller.errors import ConfigError
    from harness.evaluate.summary import summarize
    from harness.wire import codec
    from harness.wire.messages import Event, RunInfo

    assert not codec.round_trips(Event) and not codec.round_trips(RunInfo) and codec.round_trips(PlantTruth)
    links = [{"name": "l", "direction": "commands", "trace": {"delays_s": [0.002, math.nan, 0.003]}}]
    r = run_lockstep(Scenario(duration_s=0.5, links=links))
    info = [m.msg for m in r.source.items if m.stream == "events" and m.msg.kind == "run_info"]
    assert len(info) == 1 and None in info[0].run.scenario["links"][0]["trace"]["delays_s"]
    with pytest.raises(ConfigError):
        summarize(r.source)


@pytest.mark.parametrize("late_ms, skipped", [(0.0, 0), (0.5, 0), (2.5, 2)])
def test_the_sampling_grid_starts_at_the_instant_in_progress_when_the_anchor_arrives(late_ms: float,
                                                                                     skipped: int) -> None:
    """The plant's t0 (the grid's anchor) reaching the controller late at h = 1 ms, φ = 0.25 ms: 0.5 ms
    late, instant 0 (+0.25 ms) is sampled at once, its deadline (+1.25 ms) ahead; 2.5 ms late, the
    deadlines of instants 0 and 1 had passed: they count as grid_late_start, instant 2 (+2.25 ms) is
    sampled at once on the anchor's arrival, and nothing is a deadline miss."""
    from harness.wire import Event, TorqueCommand

    def late_t0(origin: str, key: str, now: int, size: int) -> list[int]:
        return [now + int(late_ms * 1e6)] if origin == "plant" and key.endswith("/events") else [now]

    sc = Scenario(duration_s=0.5, h_s=0.001, sim={"transient_s": 0.25}, transport={"sensing_rate_hz": 1000.0})
    r = run_lockstep(sc, delay=late_t0)
    anchor = next(m.msg.t0_ns for m in r.source.items
                  if isinstance(m.msg, Event) and m.msg.kind == "t0" and m.msg.node == "plant")
    first = min(m.msg.t_sample_ns for m in r.source.items if isinstance(m.msg, TorqueCommand))
    assert first == anchor + max(250_000, int(late_ms * 1e6))
    counters = r.summary.node_counters["controller"]
    assert counters.get("grid_late_start", 0) == skipped
    assert r.summary.deadline_misses == 0 and counters.get("skipped_samples", 0) == 0


def test_a_grid_started_late_or_on_the_fallback_anchor_is_named_in_the_stall_report() -> None:
    """The plant's t0 never reaching the controller: 50 ms without control until the fallback anchors
    the grid on the start event. The run's stall report (and so its failure reasons) says so."""
    def no_t0(origin: str, key: str, now: int, size: int) -> list[int]:
        return [] if origin == "plant" and key.endswith("/events") else [now]

    sc = Scenario(duration_s=0.5, h_s=0.001, sim={"transient_s": 0.25}, transport={"sensing_rate_hz": 1000.0})
    s = run_lockstep(sc, delay=no_t0).summary
    assert s.node_counters["controller"]["anchor_fallback"] == 1
    assert s.stalls is not None and s.stalls.controller_stalled and s.stalls.grid_late_start == 49
    assert s.stalls.cause is not None and "sampling grid started 49 instant(s)" in s.stalls.cause
    assert any("anchor_fallback=1" in r for r in s.reasons)


def _loop_messages(result) -> tuple[list, list]:
    """(TorqueCommands, ControllerTelemetry without its law start stamp) of a run, as JSON dicts."""
    from harness.wire import ControllerTelemetry, TorqueCommand

    cmds, tel = [], []
    for r in result.source.messages():
        if isinstance(r.msg, TorqueCommand):
            cmds.append(r.msg.model_dump(mode="json"))
        elif isinstance(r.msg, ControllerTelemetry):
            tel.append(r.msg.model_dump(mode="json", exclude={"law_t_start_ns"}))
    return cmds, tel


JITTERED_SENSORS = [{"name": "w", "direction": "sensors", "delay_s": 0.0002, "jitter_s": 0.006}]


@pytest.mark.parametrize("case", [
    {},  # every sample's law runs ahead
    {"transport": {"clock_offset_ns": 4_000_000}, "links": JITTERED_SENSORS},  # some steps taken back
    {"controller": {"estimator": {"lam": 3}, "tarc": {"variant": "sigma"}},
     "transport": {"clock_offset_ns": 4_000_000}, "links": JITTERED_SENSORS},  # the projected weights' cache
    {"controller": {"kind": "asmc", "asmc": {"derivative": "algebraic", "threshold": "sampling"}},
     "transport": {"clock_offset_ns": 4_000_000}, "links": JITTERED_SENSORS},
], ids=["default", "undone", "lam3_sigma", "asmc_algebraic"])
def test_running_the_law_ahead_changes_no_command(case: dict) -> None:
    """transport.run_ahead (on in real time, off by default in lockstep): the same commands and
    telemetry bit for bit, the law's start stamp apart, whether steps are kept or taken back."""
    runs = {}
    for ahead in (False, True):
        transport = {**case.get("transport", {}), "run_ahead": ahead}
        runs[ahead] = run_lockstep(Scenario(duration_s=3.0, **{**case, "transport": transport}))
    assert _loop_messages(runs[False]) == _loop_messages(runs[True])
    counters = {a: r.summary.node_counters["controller"] for a, r in runs.items()}
    assert counters[False].get("precomputed", 0) == 0 and counters[True]["precomputed"] > 0
    if case:
        assert counters[True]["precompute_undone"] > 0
