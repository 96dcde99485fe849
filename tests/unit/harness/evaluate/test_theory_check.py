"""harness.evaluate.theory_check and .stall on synthetic message sources: the exact effective delay
(hand-computed), the four checks (inside, outside, cannot be made), the verdict bounds (UUB, RMS,
saturation, require_within_theory) and the stall named in a load-caused failure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.evaluate.data import RunData
from harness.evaluate.facts import RunFacts
from harness.evaluate.source import Received
from harness.evaluate.summary import summarize
from harness.evaluate.theory_check import effective_delay, measured_timing, theory_check, time_quantile
from harness.report.text import summary_table
from harness.scenario import Scenario
from harness.scenario.build import build_reference
from harness.wire import CommandApplied, Event, NodeStats, PlantTruth, TorqueCommand
from harness.wire.messages import HostInfo, ProcessInfo
from harness.wire.plan import standard_plan

MS = 1_000_000
S = 1_000_000_000
T0 = 5 * S


def applied(seq: int, t_ns: int, meas_ns: int) -> CommandApplied:
    return CommandApplied(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, cmd_seq=seq, meas_seq=seq, meas_t_sample_ns=meas_ns,
                          cmd_t_pub_ns=t_ns)


def command(seq: int, t_ns: int, meas_ns: int) -> TorqueCommand:
    return TorqueCommand(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, tau_nm=[0.0, 0.0], meas_seq=seq, meas_t_sample_ns=meas_ns)


def data_of(msgs: list[tuple[str, object]]) -> RunData:
    return RunData("unit", [Received(s, m, m.t_pub_ns) for s, m in msgs])  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------ the exact effective delay
def test_effective_delay_matches_the_hand_computed_case() -> None:
    """Window [0, 30] ms; measurements at 0, 10, 20 ms applied at 2, 12, 25 ms: holds [2, 12) with
    age 2→12, [12, 25) with 2→15, [25, 30) with 5→10 ms; [0, 2) holds nothing. Measure of
    {age <= x}: at x = 7 ms 5 + 5 + 2 = 12 ms, at 8 ms 15 ms (slope 3): the median (14 of 28 ms) is
    7 + 2/3 ms. Above 12 ms only the second hold is left: 25 ms of measure at x = 12, so the p99
    (27.72 ms) is 14.72 ms. Max 15 ms; mean (10·7 + 13·8.5 + 5·7.5)/28 = 7.7857 ms; the peaks of the
    holds that ended by a new application: 12 and 15 ms."""
    ap = [applied(0, 2 * MS, 0), applied(1, 12 * MS, 10 * MS), applied(2, 25 * MS, 20 * MS)]
    d = effective_delay(ap, 0, 30 * MS)
    assert d is not None
    assert d.p50 == pytest.approx((7 + 2 / 3) * 1e-3, abs=1e-12)
    assert d.p99 == pytest.approx(14.72e-3, abs=1e-12)
    assert d.max == pytest.approx(15e-3) and d.mean_s == pytest.approx(218 / 28 * 1e-3)
    assert d.holds == 3 and d.covered_s == pytest.approx(28e-3) and d.uncovered_s == pytest.approx(2e-3)
    assert d.peak_s is not None and d.peak_s.n == 2 and d.peak_s.max == pytest.approx(15e-3)
    assert d.peak_s.p50 == pytest.approx(13.5e-3)
    # a re-sent command (same measurement) continues the same ramp: nothing changes
    resent = sorted([*ap, applied(3, 7 * MS, 0)], key=lambda m: m.t_sample_ns)
    d2 = effective_delay(resent, 0, 30 * MS)
    assert d2 is not None and (d2.p50, d2.p99, d2.max) == pytest.approx((d.p50, d.p99, d.max), abs=1e-15)
    # the command held at the window's start (applied before it) counts from the start
    d3 = effective_delay(ap, 5 * MS, 30 * MS)
    assert d3 is not None and d3.uncovered_s == 0.0 and d3.covered_s == pytest.approx(25e-3)
    assert effective_delay([], 0, 30 * MS) is None


def test_time_quantile_equals_a_dense_sampling_of_the_ramps() -> None:
    rng = np.random.default_rng(3)
    lo = rng.uniform(0.0, 5.0, 40)
    hi = lo + rng.uniform(0.5, 12.0, 40)
    dt = 1e-4
    ages = np.concatenate([np.arange(a, b, dt) for a, b in zip(lo, hi)])  # age sampled uniformly in time
    for q in (0.01, 0.25, 0.5, 0.9, 0.99):
        assert time_quantile(lo, hi, q) == pytest.approx(np.quantile(ages, q), abs=2e-3)
    with pytest.raises(ValueError):
        time_quantile(np.zeros(0), np.zeros(0), 0.5)


# ------------------------------------------------------------------------------ synthetic runs
def run_msgs(sc: Scenario, *, h_ms: float, latency_ms: float, dur_s: float, error=lambda t: 0.0,
             saturate=lambda t: False) -> list[tuple[str, object]]:
    """A run of the scenario's reference: truth every 5 ms (error(t) rad added to both wheels),
    the law sampling every h_ms at measurement times, each command applied latency_ms later."""
    ref = build_reference(sc)
    msgs: list[tuple[str, object]] = []
    for i, t_ns in enumerate(range(T0, T0 + int(dur_s * S) + 1, 5 * MS)):
        t = (t_ns - T0) / S
        q = ref.sample(t).q + error(t)
        msgs.append(("plant/truth", PlantTruth(seq=i, t_sample_ns=t_ns, t_pub_ns=t_ns, q_rad=list(q), qdot_rad_s=[0, 0],
                                               pose=list(ref.pose(t)), tau_applied_nm=[0, 0],
                                               saturated=[bool(saturate(t)), False], held_cmd_seq=0,
                                               held_meas_t_sample_ns=max(T0, t_ns - int(h_ms * MS)))))
    k = 0
    while (meas := T0 + int(round(k * h_ms * MS))) <= T0 + int(dur_s * S) - int(latency_ms * MS):
        msgs.append(("cmd/wheel_torque", command(k, meas + MS // 2, meas)))
        msgs.append(("plant/applied", applied(k, meas + int(latency_ms * MS), meas)))
        k += 1
    return msgs


def facts(dur_s: float, **kw) -> RunFacts:
    base = dict(run_id="r", t_start_ns=T0, t_stop_ns=T0 + int(dur_s * S),
                processes={"plant": ProcessInfo(pid=10, exit_code=0), "controller": ProcessInfo(pid=11, exit_code=0)})
    base.update(kw)
    return RunFacts(**base)


THEORY = {"theorem1_h_max_s": 0.05393, "theorem2_h_max_s": 0.0}


def test_the_default_run_is_inside_and_every_field_is_reported() -> None:
    sc = Scenario(duration_s=6.0, rig="unit")
    s = summarize(data_of(run_msgs(sc, h_ms=10, latency_ms=2, dur_s=6.0)), scenario=sc, plan=standard_plan("unit"),
                  facts=facts(6.0, theory=THEORY))
    assert s.verdict == "pass", s.reasons
    tc = s.theory_check
    assert tc is not None and tc.controller == "tarc"
    assert tc.within_sampled_region is True and tc.margin_ratio is not None and 0.0 < tc.margin_ratio < 1.0
    assert tc.uub is True and tc.uub_check.growth == pytest.approx(1.0)  # zero error: 0/0 counts as not growing
    assert tc.within_paper_bound is None and "Theorem 2" in (tc.paper_bound.reason or "")
    assert tc.timing.interval_s is not None and tc.timing.interval_s.p99 == pytest.approx(0.010)
    assert tc.timing.latency_s is not None and tc.timing.latency_s.max == pytest.approx(0.002)
    eff = tc.timing.effective_delay_s
    assert eff is not None and eff.max == pytest.approx(0.012) and eff.p50 == pytest.approx(0.007, abs=1e-5)
    d = s.to_json()["theory_check"]
    for key in ("within_paper_bound", "within_sampled_region", "margin_ratio", "uub"):
        assert key in d
    text = summary_table(s)
    assert "within sampled region      yes" in text and "eff. delay over time" in text and "paper bound: Theorem 2" in text


def test_tdc_against_theorem_1() -> None:
    sc = Scenario(duration_s=4.0, rig="unit").with_overrides({"controller.kind": "tdc"})
    data = data_of(run_msgs(sc, h_ms=10, latency_ms=3, dur_s=4.0))
    ref = build_reference(sc)
    ok = theory_check(sc, data, T0, T0 + 4 * S, T0, ref, THEORY)
    assert ok.within_paper_bound is True and ok.paper_bound.sum_s == pytest.approx(0.013)
    tight = theory_check(sc, data, T0, T0 + 4 * S, T0, ref, {"theorem1_h_max_s": 0.012})
    assert tight.within_paper_bound is False
    missing = theory_check(sc, data, T0, T0 + 4 * S, T0, ref, None, "not computed (theory off)")
    assert missing.within_paper_bound is None and "theory off" in (missing.paper_bound.reason or "")
    asmc = theory_check(sc.with_overrides({"controller.kind": "asmc"}), data, T0, T0 + 4 * S, T0, ref, THEORY, c_hat=0.1)
    assert asmc.within_paper_bound is None and "ASMC" in (asmc.paper_bound.reason or "")
    assert asmc.within_sampled_region is not None and asmc.sampled is not None and asmc.sampled["c_hat"] == 0.1


def test_the_review_case_is_outside_with_a_margin_ratio_above_one() -> None:
    """TDC, payload 0, M̂/M = 1.6 at h = 30 ms: the configured h is itself beyond the boundary, so the
    margin is taken to the nearest stable interval below (at zero latency [≤ 0.5, 23.3] ms)."""
    sc = Scenario(duration_s=4.0, rig="unit").with_overrides({"controller.kind": "tdc", "pioneer3dx.payload_kg": 0.0,
                                                              "controller.m_hat_scale": 1.6, "h_s": 0.03})
    tc = theory_check(sc, data_of(run_msgs(sc, h_ms=30, latency_ms=0, dur_s=4.0)), T0, T0 + 4 * S, T0,
                      build_reference(sc), THEORY)
    assert tc.within_sampled_region is False and tc.sampled is not None and tc.sampled["spectral_radius"] > 1.0
    assert tc.margin_ratio == pytest.approx(0.030 / 0.02328, rel=1e-3)
    assert "nearest below it" in tc.sampled["margin_basis"]
    assert tc.within_paper_bound is True  # 30 ms <= 53.9 ms: Theorem 1 "certifies" a loop that breaks down
    # with 2 ms of latency no h at all is stable for this loop: no boundary, no ratio
    late = theory_check(sc, data_of(run_msgs(sc, h_ms=30, latency_ms=2, dur_s=4.0)), T0, T0 + 4 * S, T0,
                        build_reference(sc), THEORY)
    assert late.within_sampled_region is False and late.margin_ratio is None


def test_checks_that_cannot_be_made_are_none_with_a_reason() -> None:
    sc = Scenario(duration_s=4.0, rig="unit")
    truth_only = [m for m in run_msgs(sc, h_ms=10, latency_ms=2, dur_s=4.0) if m[0] == "plant/truth"]
    tc = theory_check(sc, data_of(truth_only), T0, T0 + 4 * S, T0, build_reference(sc), THEORY)
    assert tc.within_sampled_region is None and "fewer than two commands" in (tc.sampled_reason or "")
    assert tc.margin_ratio is None and tc.timing.effective_delay_s is None
    short = theory_check(sc, data_of(truth_only), T0, T0 + 4 * S, T0 + 3 * S, build_reference(sc))
    assert short.uub is None and "fewer than 3" in (short.uub_check.reason or "")  # t >= 2 s holds nothing
    strict = sc.with_overrides({"verdict.require_within_theory": True})
    s = summarize(data_of(truth_only + [("plant/applied", applied(0, T0 + 2 * MS, T0))]), scenario=strict,
                  plan=standard_plan("unit"), facts=facts(4.0))
    assert any("require_within_theory = true but the sampled check could not be made" in r for r in s.reasons), s.reasons


# ------------------------------------------------------------------------------ verdict bounds
def test_growing_error_fails_uub_naming_the_peaks() -> None:
    sc = Scenario(duration_s=8.0, rig="unit")
    msgs = run_msgs(sc, h_ms=10, latency_ms=2, dur_s=8.0, error=lambda t: 1e-4 * math.exp(0.8 * t))
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(8.0))
    tc = s.theory_check
    assert tc is not None and tc.uub is False and tc.uub_check.growth == pytest.approx(math.exp(0.8 * 2.0), rel=0.01)
    assert any("not ultimately bounded" in r and "verdict.uub_max_growth = 2.5" in r for r in s.reasons), s.reasons
    bounded = run_msgs(sc, h_ms=10, latency_ms=2, dur_s=8.0, error=lambda t: 0.005 * math.sin(3 * t))
    ok = summarize(data_of(bounded), scenario=sc, plan=standard_plan("unit"), facts=facts(8.0))
    assert ok.theory_check is not None and ok.theory_check.uub is True and ok.verdict == "pass", ok.reasons


def test_a_saturated_limit_cycle_is_bounded_but_fails_rms_and_saturation() -> None:
    sc = Scenario(duration_s=8.0, rig="unit")
    msgs = run_msgs(sc, h_ms=10, latency_ms=2, dur_s=8.0, error=lambda t: 0.1 * math.sin(40 * t),
                    saturate=lambda t: math.sin(40 * t) > 0.7)
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(8.0))
    tc = s.theory_check
    assert tc is not None and tc.uub is True
    assert tc.tracking.saturated_fraction == pytest.approx(0.25, abs=0.02)
    assert any("RMS tracking error 0.1" in r and "verdict.max_rms_error_rad = 0.03 rad" in r for r in s.reasons)
    assert any("torque saturated in 2" in r and "verdict.max_saturated_fraction = 0.05" in r for r in s.reasons)
    loose = sc.with_overrides({"verdict.max_rms_error_rad": 0.2, "verdict.max_saturated_fraction": 0.3})
    assert summarize(data_of(msgs), scenario=loose, plan=standard_plan("unit"), facts=facts(8.0)).verdict == "pass"


def test_require_within_theory_makes_leaving_the_region_a_failure() -> None:
    sc = Scenario(duration_s=4.0, rig="unit").with_overrides({"controller.kind": "tdc", "pioneer3dx.payload_kg": 0.0,
                                                              "controller.m_hat_scale": 1.6, "h_s": 0.03})
    msgs = run_msgs(sc, h_ms=30, latency_ms=2, dur_s=4.0)
    loose = sc.with_overrides({"verdict.max_rms_error_rad": 1.0})
    s = summarize(data_of(msgs), scenario=loose, plan=standard_plan("unit"), facts=facts(4.0))
    assert s.theory_check is not None and s.theory_check.within_sampled_region is False and s.verdict == "pass"
    strict = loose.with_overrides({"verdict.require_within_theory": True})
    s2 = summarize(data_of(msgs), scenario=strict, plan=standard_plan("unit"), facts=facts(4.0))
    assert s2.verdict == "fail"
    assert any("outside the exact sampled stability region of tdc" in r and "interval p99 30 ms" in r
               and "latency p99 2 ms" in r for r in s2.reasons), s2.reasons


# ------------------------------------------------------------------------------ failures say why
def stats(seq: int, t_ns: int, start: bool = False, final: bool = False, **counters: int) -> NodeStats:
    return NodeStats(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, node="plant", counters=counters, start=start, final=final)


def stalled_run(sc: Scenario, error=lambda t: 0.0) -> list[tuple[str, object]]:
    """A run whose plant loop stalled 162 ms at t = 3 s (no truth, no application), then caught
    up 50 ms and dropped 112 ms; its watchdog tripped."""
    msgs = [m for m in run_msgs(sc, h_ms=10, latency_ms=2, dur_s=6.0, error=error)
            if not (T0 + 3 * S < m[1].t_sample_ns < T0 + 3 * S + 162 * MS)]  # type: ignore[attr-defined]
    msgs += [("stats/plant", stats(0, T0, start=True)),
             ("stats/plant", stats(1, T0 + 4 * S, catch_up_overruns=1, dropped_ns=112 * MS, overruns=31,
                                   watchdog_trips=1)),
             ("stats/plant", stats(2, T0 + 7 * S, final=True, catch_up_overruns=1, dropped_ns=112 * MS, overruns=31,
                                   watchdog_trips=1)),
             ("events", Event(seq=3, t_sample_ns=T0 + 3 * S + 162 * MS, t_pub_ns=T0 + 3 * S + 162 * MS, node="plant",
                              kind="watchdog"))]
    return msgs


def test_a_load_caused_failure_names_the_stall() -> None:
    sc = Scenario(duration_s=6.0, rig="unit")
    s = summarize(data_of(stalled_run(sc)), scenario=sc, plan=standard_plan("unit"), facts=facts(6.0))
    assert s.verdict == "fail"
    wd = [r for r in s.reasons if "watchdog tripped 1 time(s)" in r]
    assert wd and "cause: plant loop stalled 165 ms" in wd[0] and "catch_up_overruns=1, dropped 112 ms" in wd[0], s.reasons
    assert "busy" not in wd[0] and s.stalls is not None and s.stalls.cpu_use == {}  # nothing said how busy the CPUs were
    assert any(r.startswith("the plant skipped 112 ms of physics time (dropped_ns = 112000000") for r in s.reasons)
    assert s.stalls is not None and s.stalls.plant_stalled and not s.stalls.controller_stalled
    # dropped time as a warning: still not silent
    warn = sc.with_overrides({"verdict.fail_on_dropped_time": False, "verdict.fail_on_watchdog_trip": False,
                              "verdict.max_effective_delay_s": 0.2})  # the stall made the data 172 ms old
    s2 = summarize(data_of(stalled_run(sc)), scenario=warn, plan=standard_plan("unit"), facts=facts(6.0))
    assert s2.verdict == "pass" and s2.reasons == []
    assert len(s2.warnings) == 1 and "skipped 112 ms" in s2.warnings[0] and "fail_on_dropped_time = false" in s2.warnings[0]
    assert "warning: the plant skipped 112 ms" in summary_table(s2)


def test_a_stall_says_how_busy_the_cpus_were_and_what_each_node_used() -> None:
    """Machine busy 97 % over the window (the orchestrator's readings of the CPUs' idle time); the plant's process
    used 0.75 CPU-s in the 4 s between its start snapshot and its last NodeStats in the window (the
    final one, at 7 s, is after the stop: not used), the controller 1.2 CPU-s in 3 s; a node whose
    NodeStats carry no cpu_us (lockstep) is left out, and one whose NodeStats span under half the window; one
    whose start snapshot was lost counts from its first NodeStats after the start."""
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = stalled_run(sc)
    msgs = [m for m in msgs if not m[0].startswith("stats/")]
    msgs += [("stats/plant", stats(0, T0, start=True, cpu_us=0)),
             ("stats/plant", stats(1, T0 + 4 * S, catch_up_overruns=1, dropped_ns=112 * MS, overruns=31, watchdog_trips=1,
                                   cpu_us=750_000)),
             ("stats/plant", stats(2, T0 + 7 * S, final=True, catch_up_overruns=1, dropped_ns=112 * MS, overruns=31,
                                   watchdog_trips=1, cpu_us=2_000_000)),
             ("stats/controller", NodeStats(seq=0, t_sample_ns=T0 + S, t_pub_ns=T0 + S, node="controller", start=True,
                                            counters={"cpu_us": 100_000})),
             ("stats/controller", NodeStats(seq=1, t_sample_ns=T0 + 4 * S, t_pub_ns=T0 + 4 * S, node="controller",
                                            counters={"cpu_us": 1_300_000})),
             ("stats/bridge", NodeStats(seq=0, t_sample_ns=T0, t_pub_ns=T0, node="bridge", start=True)),
             ("stats/bridge", NodeStats(seq=1, t_sample_ns=T0 + 4 * S, t_pub_ns=T0 + 4 * S, node="bridge")),
             # its start snapshot lost: from its first NodeStats after the start on, 1.2 CPU-s in 4 s
             ("stats/link", NodeStats(seq=1, t_sample_ns=T0 + S, t_pub_ns=T0 + S, node="link",
                                      counters={"cpu_us": 200_000})),
             ("stats/link", NodeStats(seq=2, t_sample_ns=T0 + 5 * S, t_pub_ns=T0 + 5 * S, node="link",
                                      counters={"cpu_us": 1_400_000})),
             # figures no process shows (NodeStats come from the network): a counter gone back, 50 CPUs, a
             # number of 400 digits — left out, nothing raised
             *[(f"stats/{n}", NodeStats(seq=i, t_sample_ns=T0 + i * 4 * S, t_pub_ns=T0 + i * 4 * S, node=n, start=i == 0,
                                        counters={"cpu_us": v}))
               for n, values in (("back", (900_000, 100)), ("many", (0, 200_000_000)), ("huge", (0, 10**400)))
               for i, v in enumerate(values)],
             # started 5 s late, one heartbeat 0.5 s on: under half the 6 s window, its share says nothing of it
             ("stats/recorder", NodeStats(seq=0, t_sample_ns=T0 + 5 * S, t_pub_ns=T0 + 5 * S, node="recorder", start=True,
                                          counters={"cpu_us": 0})),
             ("stats/recorder", NodeStats(seq=1, t_sample_ns=T0 + 5 * S + 500 * MS, t_pub_ns=T0 + 5 * S + 500 * MS,
                                          node="recorder", counters={"cpu_us": 450_000}))]
    host = HostInfo(hostname="h", cpus=2, python="3", platform="p", load_average_end=[0.9, 0.5, 0.2],
                    cpu_busy_fraction=0.97)
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(6.0, host=host))
    assert s.stalls is not None and s.stalls.cpu_use == {"controller": 0.4, "link": 0.3, "plant": 0.188}
    assert s.stalls.cpu_busy_fraction == 0.97
    cause = s.stalls.cause or ""
    assert "CPUs 97 % busy over the run (2 CPU(s)): the nodes used controller 0.40, link 0.30, plant 0.19 CPU; " \
           "load average 0.90 on 2 CPU(s)" in cause, cause
    table = summary_table(s)
    assert "CPU: the machine's 2 CPU(s) were 97 % busy over the run window" in table
    row = next(line for line in table.splitlines() if line.startswith("plant ") and "exit code" not in line)
    assert row.split()[-1] == "0.19", row


def test_counters_of_any_size_from_the_network_do_not_break_the_stall_report() -> None:
    """A NodeStats counter may hold any integer (the schema bounds none): a dropped_ns of 400 digits is
    clamped, not a float overflow in the cause's arithmetic."""
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = [m for m in stalled_run(sc) if not m[0].startswith("stats/")]
    msgs += [("stats/plant", stats(0, T0, start=True)), ("stats/plant", stats(1, T0 + 4 * S, dropped_ns=10**400))]
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(6.0))
    assert s.stalls is not None and s.stalls.plant_stalled and s.stalls.dropped_ns == 2**63 - 1


def test_a_watchdog_trip_without_a_stall_says_so() -> None:
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = run_msgs(sc, h_ms=10, latency_ms=2, dur_s=6.0)
    msgs.append(("events", Event(seq=1, t_sample_ns=T0 + 2 * S, t_pub_ns=T0 + 2 * S, node="plant", kind="watchdog")))
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(6.0))
    assert any("watchdog tripped 1 time(s)" in r and "no stall of the plant, the controller or the command path" in r
               for r in s.reasons), s.reasons


def test_measured_timing_uses_the_laws_measurement_times() -> None:
    """A late sensor message makes the law use the previous instant's measurement: 15 + 5 ms."""
    meas = [0, 10, 25, 30, 40]
    msgs = [("cmd/wheel_torque", command(i, T0 + (m + 1) * MS, T0 + m * MS)) for i, m in enumerate(meas)]
    msgs += [("plant/applied", applied(i, T0 + (m + 2) * MS, T0 + m * MS)) for i, m in enumerate(meas)]
    t = measured_timing(data_of(msgs), T0, T0 + S)
    assert t.interval_s is not None and t.interval_s.max == pytest.approx(0.015) and t.interval_s.n == 4
    assert t.interval_source == "TorqueCommand.meas_t_sample_ns"
    only_applied = measured_timing(data_of([m for m in msgs if m[0] == "plant/applied"]), T0, T0 + S)
    assert only_applied.interval_source == "CommandApplied.meas_t_sample_ns" and only_applied.interval_s == t.interval_s


def test_inside_although_the_configured_h_is_unstable_at_the_measured_latency() -> None:
    """A loaded run (seen on this machine): law intervals p99 15 ms, latency p99 9 ms. The default
    law's h = 10 ms is unstable at 9 ms of latency, 15 ms is stable: the margin is to the upper end
    of the interval holding 15 ms."""
    sc = Scenario(duration_s=4.0, rig="unit")
    tc = theory_check(sc, data_of(run_msgs(sc, h_ms=15, latency_ms=9, dur_s=4.0)), T0, T0 + 4 * S, T0,
                      build_reference(sc), THEORY)
    assert tc.within_sampled_region is True and tc.sampled is not None and tc.sampled["boundary_high_s"] is None
    assert tc.margin_ratio is not None and 0.0 < tc.margin_ratio < 1.0
    assert "holding the measured interval" in tc.sampled["margin_basis"]


def test_a_run_too_short_is_not_judged_on_uub_and_says_so() -> None:
    sc = Scenario(duration_s=4.0, rig="unit")  # 2 s after the transient < verdict.uub_min_window_s = 3 s
    msgs = run_msgs(sc, h_ms=10, latency_ms=2, dur_s=4.0, error=lambda t: 1e-4 * math.exp(2.0 * t))
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(4.0))
    assert s.theory_check is not None and s.theory_check.uub is None
    assert s.warnings and s.warnings[0].startswith("UUB not judged: only 2 s after the transient")
    assert "verdict.uub_min_window_s = 3 s" in s.warnings[0]
    judged = sc.with_overrides({"verdict.uub_min_window_s": 1.0})
    s2 = summarize(data_of(msgs), scenario=judged, plan=standard_plan("unit"), facts=facts(4.0))
    assert s2.theory_check is not None and s2.theory_check.uub is False


def test_lost_messages_are_not_called_a_stall() -> None:
    """Two PlantTruth messages lost in transit leave a 10 ms gap: the plant's counters show no stall."""
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = [m for m in run_msgs(sc, h_ms=10, latency_ms=2, dur_s=6.0)
            if not (m[0] == "plant/truth" and m[1].seq == 400)]  # type: ignore[attr-defined]
    msgs += [("stats/plant", stats(0, T0, start=True)), ("stats/plant", stats(1, T0 + 5 * S))]
    s = summarize(data_of(msgs), scenario=sc, plan=standard_plan("unit"), facts=facts(6.0))
    assert s.stalls is not None and s.stalls.plant_max_gap_s == pytest.approx(0.010)
    assert not s.stalls.plant_stalled and s.stalls.cause is None


def test_a_spike_below_the_floor_is_not_growth_and_a_failure_names_the_stall() -> None:
    """Seen on this machine at load 5: one stall-induced spike (0.0143 rad) in the last third of a
    6 s run, 2.57x a quiet middle third. Below verdict.uub_floor_rad it is bounded; above it, the
    reason fails UUB and names the stall."""
    sc = Scenario(duration_s=6.0, rig="unit")
    spike = lambda t: 0.0143 if 5.0 < t < 5.05 else 0.005  # noqa: E731
    s = summarize(data_of(run_msgs(sc, h_ms=10, latency_ms=2, dur_s=6.0, error=lambda t: spike(t) / math.sqrt(2))),
                  scenario=sc, plan=standard_plan("unit"), facts=facts(6.0))
    tc = s.theory_check
    assert tc is not None and tc.uub_check.growth == pytest.approx(2.86, rel=0.01) and tc.uub is True
    assert s.verdict == "pass", s.reasons
    low = sc.with_overrides({"verdict.uub_floor_rad": 0.01})
    msgs = stalled_run(sc, error=lambda t: spike(t) / math.sqrt(2))
    s2 = summarize(data_of(msgs), scenario=low.with_overrides({"verdict.fail_on_dropped_time": False}),
                   plan=standard_plan("unit"), facts=facts(6.0))
    r = [x for x in s2.reasons if x.startswith("tracking error not ultimately bounded")]
    assert r and "verdict.uub_floor_rad = 0.01 rad" in r[0] and "stalls seen: plant loop stalled" in r[0], s2.reasons


def test_the_p50_interval_is_reported_beside_the_p99_pair() -> None:
    """Seen in a default distributed run: interval p99 15 ms with latency p99 9 ms is inside, the
    p50 interval 10 ms with the same latency is not (the region narrows from below)."""
    sc = Scenario(duration_s=4.0, rig="unit")
    msgs = run_msgs(sc, h_ms=10, latency_ms=9, dur_s=4.0)
    # 2 % of the intervals 15 ms (then 5 ms): the p99 interval becomes 15 ms
    meas = sorted({m[1].meas_t_sample_ns for m in msgs if m[0] == "cmd/wheel_torque"})  # type: ignore[attr-defined]
    shifted = {t: t + 5 * MS for t in meas[10::50]}
    msgs = [(k, m.model_copy(update={"meas_t_sample_ns": shifted.get(m.meas_t_sample_ns, m.meas_t_sample_ns)}))
            if k in ("cmd/wheel_torque", "plant/applied") else (k, m) for k, m in msgs]
    tc = theory_check(sc, data_of(msgs), T0, T0 + 4 * S, T0, build_reference(sc), THEORY)
    assert tc.timing.interval_s is not None and tc.timing.interval_s.p99 == pytest.approx(0.015, abs=2e-4)
    assert tc.within_sampled_region is True
    p50 = tc.sampled["at_p50_interval"]  # type: ignore[index]
    assert p50["interval_s"] == pytest.approx(0.010) and p50["within_sampled_region"] is False
    assert p50["spectral_radius"] > 1.0
