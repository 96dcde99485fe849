"""The clock exchange between the real controller and plant nodes, in lockstep (simulated time).

One node's clock is shifted (``run_lockstep(clock_shift_ns=…)``: that node reads simulated time +
shift, as a node on another host reads its own CLOCK_MONOTONIC); the in-memory link delays the
probes and the echoes by known amounts. Deterministic, so the estimate is checked exactly.
"""

from __future__ import annotations

import pytest

from harness.evaluate.data import RunData
from harness.run.lockstep import run_lockstep
from harness.scenario import load_scenario
from harness.wire import ClockProbe, CommandApplied, Event, EventKind

SHIFT_NS = 5_000_000_000
PROBE_NS, ECHO_NS, OTHER_NS = 100_000, 300_000, 200_000


def delays(origin: str, key: str, t_ns: int, size: int) -> list[int]:
    """Asymmetric clock traffic (probe 0.1 ms, echo 0.3 ms); everything else 0.2 ms."""
    if "/clock/probe/" in key:
        return [t_ns + PROBE_NS]
    if "/clock/echo/" in key:
        return [t_ns + ECHO_NS]
    return [t_ns + OTHER_NS]


def symmetric(origin: str, key: str, t_ns: int, size: int) -> list[int]:
    return [t_ns + OTHER_NS]


def scenario(**overrides: object):  # type: ignore[no-untyped-def]
    return load_scenario(None, {"duration_s": 3.0, **overrides})


def t0_events(result) -> dict[str, Event]:  # type: ignore[no-untyped-def]
    return {m.node: m for m in RunData.of(result.source).of_type(Event) if m.kind == EventKind.T0}


def test_the_measured_offset_recovers_a_shifted_plant_clock_within_half_the_round_trip() -> None:
    r = run_lockstep(scenario(**{"transport.clock_offset_ns": "auto"}), delay=delays, clock_shift_ns={"plant": SHIFT_NS})
    sync = r.summary.clock_sync
    assert sync is not None and sync.used and sync.rounds == 8 and sync.discarded == 0
    assert sync.round_trip_ns == PROBE_NS + ECHO_NS
    assert sync.offset_ns == -SHIFT_NS + (ECHO_NS - PROBE_NS) // 2  # Δ + (d2 − d1)/2, exactly
    assert abs(sync.offset_ns - (-SHIFT_NS)) <= sync.round_trip_ns // 2
    assert sync.applied_offset_ns == sync.offset_ns == sync.mapped_by_ns
    assert r.summary.verdict == "pass", r.summary.reasons
    # the controller became ready only after the exchange: its ready event follows the 8th answer
    events = RunData.of(r.source).of_type(Event)
    ready = next(e for e in events if e.node == "controller" and e.kind == EventKind.READY)
    probes = [m for m in RunData.of(r.source).of_type(ClockProbe)]
    assert probes[-1].final and ready.t_sample_ns >= probes[-1].t_pub_ns
    # the controller's t0 is reported on the plant's (shifted) clock
    t0 = t0_events(r)
    assert t0["controller"].t0_ns - t0["controller"].t_sample_ns == -sync.applied_offset_ns


def test_with_an_exact_estimate_a_shifted_run_is_the_unshifted_run() -> None:
    """Symmetric delays make the estimate exact: the loop and every figure of the summary (mapped
    into the controller's clock) equal those of the run without a shift."""
    plain = run_lockstep(scenario(), delay=symmetric).summary
    shifted = run_lockstep(scenario(**{"transport.clock_offset_ns": "auto"}), delay=symmetric,
                           clock_shift_ns={"plant": SHIFT_NS}).summary
    assert shifted.clock_sync is not None and shifted.clock_sync.offset_ns == -SHIFT_NS
    assert plain.clock_sync is not None and plain.clock_sync.offset_ns == 0 and not plain.clock_sync.used
    for name in ("verdict", "rms_tracking_error_rad", "max_tracking_error_rad", "max_cross_track_m", "commands_applied",
                 "loop_latency_s", "effective_delay_s", "measurement_age_s", "command_path_s", "sampling_interval_s",
                 "t0_ns", "final_c_hat", "messages", "rejections"):
        assert getattr(shifted, name) == getattr(plain, name), name
    assert [(e.kind, e.node, e.t_ns) for e in shifted.events if e.kind != "ready"] == \
           [(e.kind, e.node, e.t_ns) for e in plain.events if e.kind != "ready"]


def test_a_controller_ahead_of_the_plant_is_measured_and_the_plant_learns_the_offset() -> None:
    """The controller's clock 5 s ahead: without the offset the plant would reject every command as
    from the future (> 1 s ahead of its clock); with "auto" it learns the offset from the final probe.

    The loop is judged from the raw messages: the summary's run window is on the orchestrator's clock,
    which the evaluation takes to be the controller's (same host) — not so in this test."""
    def applied_and_rejections(offset: object) -> tuple[int, dict[str, int]]:
        r = run_lockstep(scenario(**{"transport.clock_offset_ns": offset}), delay=delays,
                         clock_shift_ns={"controller": SHIFT_NS})
        data = RunData.of(r.source)
        return len(data.of_type(CommandApplied)), r.summary.rejections.get("cmd/wheel_torque", {})

    applied, rejected = applied_and_rejections("auto")
    assert applied >= 290 and rejected == {}  # 3 s at h = 10 ms
    applied, rejected = applied_and_rejections(0)  # the plant does not know the offset: nothing is applied
    assert applied == 0 and rejected.get("future_timestamp", 0) >= 290


def test_a_configured_offset_that_the_measurement_contradicts_is_noted_and_the_run_fails() -> None:
    r = run_lockstep(scenario(), delay=symmetric, clock_shift_ns={"plant": SHIFT_NS})
    sync = r.summary.clock_sync
    assert sync is not None and not sync.used and sync.applied_offset_ns == 0 and sync.offset_ns == -SHIFT_NS
    assert sync.note is not None and "measured -5000000000 ns" in sync.note
    assert r.summary.verdict == "fail"  # the plant's data looks 5 s old to the controller: nothing useful applied


def test_duplicated_echoes_are_rejected_and_do_not_move_the_estimate() -> None:
    def dup(origin: str, key: str, t_ns: int, size: int) -> list[int]:
        times = delays(origin, key, t_ns, size)
        return times + [times[0] + 7_000] if "/clock/echo/" in key else times

    r = run_lockstep(scenario(**{"transport.clock_offset_ns": "auto"}), delay=dup, clock_shift_ns={"plant": SHIFT_NS})
    sync = r.summary.clock_sync
    assert sync is not None and sync.offset_ns == -SHIFT_NS + (ECHO_NS - PROBE_NS) // 2
    assert r.summary.rejections["clock/echo/controller"] == {"unknown_probe": sync.rounds}


def test_no_answer_before_start_falls_back_to_zero_and_says_so() -> None:
    def lose_echoes(origin: str, key: str, t_ns: int, size: int) -> list[int]:
        return [] if "/clock/echo/" in key else [t_ns + OTHER_NS]

    r = run_lockstep(scenario(**{"transport.clock_offset_ns": "auto"}), delay=lose_echoes)
    sync = r.summary.clock_sync
    assert sync is not None and sync.rounds == 0 and sync.offset_ns is None and not sync.used
    assert sync.applied_offset_ns == 0 and sync.probes >= 8
    assert r.summary.node_counters["controller"]["clock_sync_missing"] == 1
    assert not any(e.node == "controller" and e.kind == "ready" for e in r.summary.events)  # never ready


@pytest.mark.parametrize("rounds", [0, 3])
def test_the_number_of_rounds_is_the_scenarios(rounds: int) -> None:
    r = run_lockstep(scenario(**{"transport.clock_sync_rounds": rounds}), delay=symmetric)
    if rounds == 0:
        assert r.summary.clock_sync is None
        assert not any(s.startswith("clock/") for s in r.summary.rejections)
    else:
        assert r.summary.clock_sync is not None and r.summary.clock_sync.rounds == 3


def test_a_late_server_answering_a_burst_gives_the_wanted_rounds_and_the_reported_estimate() -> None:
    """The server hears nothing for 15 ms, then answers every outstanding probe at once (10 of them):
    the client takes its 8 rounds, reports that estimate in its final probe, and does not use the 2
    echoes after (counted ``clock_echoes_late``, not as rounds): controller and plant use one offset."""
    first: list[int] = []

    def late_server(origin: str, key: str, t_ns: int, size: int) -> list[int]:
        if "/clock/probe/" in key:
            first[:] = first or [t_ns]
            return [max(t_ns + PROBE_NS, first[0] + 15_000_000)]  # held, then all at once (in order)
        return delays(origin, key, t_ns, size)

    sc = scenario(**{"transport.clock_offset_ns": "auto", "transport.clock_sync_interval_s": 0.001})
    r = run_lockstep(sc, delay=late_server, clock_shift_ns={"plant": SHIFT_NS})
    sync = r.summary.clock_sync
    probes = RunData.of(r.source).of_type(ClockProbe)
    assert sync is not None and sync.rounds == 8 and sync.probes > 8 and sync.used
    final = [p for p in probes if p.final]
    assert len(final) == 1 and final[0].offset_ns == sync.offset_ns == sync.applied_offset_ns
    late = r.summary.node_counters["controller"].get("clock_echoes_late", 0)
    assert late == sync.probes - 8 > 0
    assert r.summary.verdict == "pass", r.summary.reasons
