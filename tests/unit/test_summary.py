"""harness.summary on synthetic message lists: percentiles, message accounting, timing, tracking, verdict."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harness.messages import CommandApplied, ControllerTelemetry, Event, NodeStats, PlantTruth
from harness.scenario import Scenario
from harness.summary import (
    Collected,
    ProcessInfo,
    RunFacts,
    message_accounting,
    percentiles,
    summarize,
    summary_table,
    timing_metrics,
    tracking_metrics,
)
from plant_emulator.reference import make_reference

MS = 1_000_000
S = 1_000_000_000
T0 = 5 * S  # start event, monotonic ns


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return Scenario(duration_s=6.0, rig="unit")


@pytest.fixture(scope="module")
def reference(scenario: Scenario):
    return make_reference(scenario.plant, scenario.plant_config, scenario.reference_config)


def truth(seq: int, t_ns: int, q, pose=None, held_seq: int = -1, held_meas_ns: int = -1) -> PlantTruth:
    return PlantTruth(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, q_rad=list(q), qdot_rad_s=[0.0, 0.0],
                      pose=None if pose is None else list(pose), tau_applied_nm=[0.0, 0.0], saturated=[False, False],
                      held_cmd_seq=held_seq, held_meas_t_sample_ns=held_meas_ns)


def applied(seq: int, t_ns: int, meas_ns: int) -> CommandApplied:
    return CommandApplied(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, cmd_seq=seq, meas_seq=seq,
                          meas_t_sample_ns=meas_ns, cmd_t_pub_ns=t_ns)


def stats(node: str, seq: int, final: bool = False, **kw) -> NodeStats:
    return NodeStats(seq=seq, t_sample_ns=T0, t_pub_ns=T0, node=node, final=final, **kw)


def trajectory(reference, *, dq=(0.0, 0.0), normal_offset_m: float = 0.0, dt_ms: int = 10, t_end_s: float = 6.0,
               latency_ms: float = 2.0):
    """Truth samples on (or offset from) the reference, and one applied command per sample."""
    msgs = []
    k = 0
    for i, t_ns in enumerate(range(T0, T0 + int(t_end_s * S) + 1, dt_ms * MS)):
        t = (t_ns - T0) / S
        x, y, phi = reference.pose(t)
        x -= normal_offset_m * math.sin(phi)
        y += normal_offset_m * math.cos(phi)
        q = reference.sample(t).q + np.asarray(dq)
        msgs.append(("plant/truth", truth(i, t_ns, q, (x, y, phi), held_seq=i, held_meas_ns=t_ns - 7 * MS)))
        msgs.append(("plant/applied", applied(k, t_ns, t_ns - int(latency_ms * MS))))
        k += 1
    return msgs


def facts(**kw) -> RunFacts:
    base = dict(run_id="r", t_start_ns=T0, t_stop_ns=T0 + 6 * S,
                processes={"plant": ProcessInfo(pid=10, exit_code=0), "controller": ProcessInfo(pid=11, exit_code=0)})
    base.update(kw)
    return RunFacts(**base)


# ------------------------------------------------------------------------------ percentiles
def test_percentiles_of_known_values():
    p = percentiles(range(1, 101))
    assert p is not None
    assert p.p50 == pytest.approx(50.5)
    assert p.p99 == pytest.approx(99.01)
    assert p.max == 100.0
    assert p.n == 100


def test_percentiles_empty_and_non_finite():
    assert percentiles([]) is None
    assert percentiles([math.nan, math.inf]) is None
    p = percentiles([1.0, math.nan, 3.0])
    assert p is not None and p.n == 2 and p.max == 3.0


# ------------------------------------------------------------------------------ messages
def test_message_accounting_uses_publisher_and_consumer_stats():
    plant_final = stats("plant", 9, final=True,
                        sent={"sensors/wheels": 200, "plant/truth": 200, "plant/applied": 95},
                        received={"cmd/wheel_torque": 95}, rejected={"cmd/wheel_torque": {"stale_seq": 3, "schema": 2}})
    plant_early = stats("plant", 3, sent={"sensors/wheels": 50}, received={"cmd/wheel_torque": 20})
    ctrl_final = stats("controller", 7, final=True, sent={"hil/unit/cmd/wheel_torque": 100},
                       received={"hil/unit/sensors/wheels": 99}, rejected={})
    msgs = [("stats/plant", plant_early), ("stats/plant", plant_final), ("stats/controller", ctrl_final)]
    msgs += [("plant/truth", truth(i, T0 + i * MS, [0.0, 0.0])) for i in range(198)]  # 2 never arrived
    msgs += [("events", Event(seq=0, t_sample_ns=T0, t_pub_ns=T0, node="orchestrator", kind="start")),
             ("events", Event(seq=0, t_sample_ns=T0, t_pub_ns=T0, node="plant", kind="ready")),
             ("events", Event(seq=1, t_sample_ns=T0, t_pub_ns=T0, node="plant", kind="stopping"))]
    acc = message_accounting(Collected(msgs, collector_rejected={"plant/truth": 1}), "unit")
    cmd = acc["cmd/wheel_torque"]
    assert (cmd.sent, cmd.received, cmd.rejected, cmd.lost, cmd.consumer) == (100, 90, 5, 5, "plant")
    wh = acc["sensors/wheels"]
    assert (wh.sent, wh.received, wh.rejected, wh.lost, wh.consumer) == (200, 99, 0, 101, "controller")
    tr = acc["plant/truth"]
    assert (tr.sent, tr.received, tr.rejected, tr.lost, tr.consumer) == (200, 198, 1, 1, "orchestrator")
    # no node counts its own stats, nor here its events: max(seq)+1 per publisher
    assert acc["stats/plant"].sent == 10 and acc["stats/plant"].received == 2
    assert acc["events"].sent == 1 + 2 and acc["events"].received == 3


def test_events_sent_mixes_node_counts_and_orchestrator_seq():
    plant = stats("plant", 4, final=True, sent={"events": 3})
    msgs = [("stats/plant", plant)] + [
        ("events", Event(seq=i, t_sample_ns=T0, t_pub_ns=T0, node="orchestrator", kind="x")) for i in range(2)]
    acc = message_accounting(Collected(msgs), "unit")
    assert acc["events"].sent == 3 + 2 and acc["events"].lost == 3  # the plant's 3 were not collected


def test_lost_is_never_negative():
    plant = stats("plant", 0, final=True, sent={"sensors/wheels": 10})
    ctrl = stats("controller", 0, final=True, received={"sensors/wheels": 13}, rejected={"sensors/wheels": {"x": 1}})
    acc = message_accounting(Collected([("stats/plant", plant), ("stats/controller", ctrl)]), "unit")
    assert acc["sensors/wheels"].lost == 0


def test_missing_consumer_stats_count_zero_received():
    plant = stats("plant", 0, final=True, sent={"sensors/wheels": 10})
    acc = message_accounting(Collected([("stats/plant", plant)]), "unit")
    assert (acc["sensors/wheels"].received, acc["sensors/wheels"].lost) == (0, 10)


# ------------------------------------------------------------------------------ timing
def test_timing_from_recorded_timestamps_only():
    msgs = [("plant/applied", applied(i, T0 + i * 10 * MS, T0 + i * 10 * MS - (1 + i % 3) * MS)) for i in range(100)]
    msgs.append(("plant/applied", applied(100, T0 - 1 * S, T0 - 2 * S)))  # before start: ignored
    msgs += [("plant/truth", truth(i, T0 + i * 5 * MS, [0, 0], held_seq=i if i else -1,
                                   held_meas_ns=T0 + i * 5 * MS - 12 * MS if i else -1)) for i in range(50)]
    msgs += [("controller/telemetry", ControllerTelemetry(
        seq=i, t_sample_ns=T0 + i * 10 * MS + (MS if i == 5 else 0), t_pub_ns=T0, meas_seq=i, q_ref_rad=[0, 0],
        e_rad=[0, 0], edot_hat_rad_s=[0, 0], qdot_hat_rad_s=[0, 0], qddot_hat_rad_s2=[0, 0], tau_nm=[0, 0],
        compute_time_ns=1000, deadline_misses=min(i, 4))) for i in range(20)]
    tm = timing_metrics(Collected(msgs), T0, T0 + 10 * S)
    lat = tm["loop_latency_s"]
    assert lat is not None and lat.n == 100 and lat.max == pytest.approx(0.003) and lat.p50 == pytest.approx(0.002)
    eff = tm["effective_delay_s"]
    assert eff is not None and eff.n == 49 and eff.p50 == pytest.approx(0.012)  # sample 0 holds no command
    si = tm["sampling_interval_s"]
    assert si is not None and si.n == 19 and si.max == pytest.approx(0.011) and si.p50 == pytest.approx(0.010)


# ------------------------------------------------------------------------------ tracking / verdict
def test_perfect_tracking_passes(scenario, reference):
    msgs = trajectory(reference)
    s = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert s.verdict == "pass", s.reasons
    assert s.rms_tracking_error_rad == pytest.approx(0.0, abs=1e-9)
    assert s.max_cross_track_m is not None and s.max_cross_track_m < 1e-3
    assert s.commands_applied == len(msgs) // 2
    assert s.loop_latency_s is not None and s.loop_latency_s.p50 == pytest.approx(0.002)
    assert s.effective_delay_s is not None and s.effective_delay_s.p50 == pytest.approx(0.007)
    d = s.to_json()
    for k in ("verdict", "reasons", "scenario", "controller", "h_s", "duration_s", "processes", "sampling_interval_s",
              "loop_latency_s", "effective_delay_s", "messages", "deadline_misses", "rms_tracking_error_rad",
              "rms_cross_track_m", "max_cross_track_m", "theory", "artifacts"):
        assert k in d
    assert d["duration_s"] == pytest.approx(6.0)
    assert d["artifacts"] == {"mcap": None, "report": None}
    assert "verdict: PASS" in summary_table(s)


def test_rms_error_is_euclidean_norm_over_axes_after_transient(scenario, reference):
    msgs = trajectory(reference, dq=(0.03, 0.04))
    # a huge error inside the transient window must not count in the RMS
    msgs.append(("plant/truth", truth(10_000, T0 + 1 * S, reference.sample(1.0).q + 5.0)))
    s = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert s.rms_tracking_error_rad == pytest.approx(0.05, rel=1e-9)
    assert s.verdict == "pass"


def test_divergence_fails_naming_value_and_limit(scenario, reference):
    msgs = trajectory(reference, dq=(25.0, 0.0))
    s = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert s.verdict == "fail" and s.diverged
    assert any("diverged" in r and "25" in r and "20 rad" in r for r in s.reasons), s.reasons


def test_cross_track_beyond_limit_fails(scenario, reference):
    msgs = trajectory(reference, normal_offset_m=0.2)
    s = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert s.max_cross_track_m is not None and s.max_cross_track_m > scenario.verdict.max_cross_track_m
    assert s.verdict == "fail"
    assert any("cross-track" in r and "verdict.max_cross_track_m = 0.05 m" in r for r in s.reasons), s.reasons


def test_no_commands_applied_fails(scenario, reference):
    msgs = [m for m in trajectory(reference) if m[0] != "plant/applied"]
    s = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert s.verdict == "fail" and any("no commands" in r for r in s.reasons)


def test_supervision_failures_and_interrupt_are_reasons(scenario, reference):
    msgs = trajectory(reference)
    s = summarize(scenario, Collected(msgs), facts(failures=["node plant (pid 10) died: killed by SIGKILL"],
                                                  interrupted=True, interrupt_signal="SIGINT"), reference=reference)
    assert s.verdict == "fail"
    assert s.reasons[0].startswith("node plant")
    assert "interrupted by SIGINT" in s.reasons


def test_never_started_run_fails_without_metrics(scenario):
    f = facts(t_start_ns=None, t_stop_ns=None, failures=["node controller not ready within ..."])
    s = summarize(scenario, Collected([]), f)
    assert s.verdict == "fail" and s.rms_tracking_error_rad is None and s.duration_s is None
    assert s.commands_applied == 0


def test_reference_time_uses_the_plants_own_t0_when_reported(scenario, reference):
    late = 3 * MS  # the plant took t0 3 ms after the orchestrator's start event
    msgs = [(t, m.model_copy(update={"t_sample_ns": m.t_sample_ns + late})) for t, m in trajectory(reference)]
    biased = summarize(scenario, Collected(msgs), facts(), reference=reference)
    assert biased.rms_tracking_error_rad > 1e-3
    ev = Event(seq=0, t_sample_ns=T0, t_pub_ns=T0, node="plant", kind="started", detail=f'{{"t0_ns": {T0 + late}}}')
    exact = summarize(scenario, Collected([("events", ev), *msgs]), facts(), reference=reference)
    assert exact.rms_tracking_error_rad == pytest.approx(0.0, abs=1e-9)


def test_controller_t0_recovered_from_its_telemetry(scenario, reference):
    from harness.messages import WheelSensors
    from harness.summary import controller_t0_ns, time_origin

    t0c = T0 + 1_234_567  # the controller took t0 1.23 ms after the start event
    msgs = []
    for i in range(300):
        meas_ns = T0 + 3 * MS + i * 10 * MS
        msgs.append(("sensors/wheels", WheelSensors(seq=i, t_sample_ns=meas_ns, t_pub_ns=meas_ns, q_rad=[0, 0],
                                                    ticks=[0, 0])))
        q_ref = reference.sample(max((meas_ns - t0c) / 1e9, 0.0)).q.tolist()
        msgs.append(("controller/telemetry", ControllerTelemetry(
            seq=i, t_sample_ns=meas_ns, t_pub_ns=meas_ns, meas_seq=i, q_ref_rad=q_ref, e_rad=[0, 0],
            edot_hat_rad_s=[0, 0], qdot_hat_rad_s=[0, 0], qddot_hat_rad_s2=[0, 0], tau_nm=[0, 0],
            compute_time_ns=1, deadline_misses=0)))
    got = controller_t0_ns(Collected(msgs), reference, T0)
    assert got is not None and abs(got - t0c) < 1_000  # ns
    t0, source = time_origin(Collected(msgs), reference, T0)
    assert t0 == got and "telemetry" in source
    assert time_origin(Collected([]), reference, T0) == (T0, "orchestrator start event")


def test_truth_after_stop_is_ignored(scenario, reference):
    msgs = trajectory(reference, t_end_s=6.0)
    t_late = T0 + 7 * S
    msgs.append(("plant/truth", truth(99_999, t_late, reference.sample(7.0).q + 30.0)))  # watchdog after stop
    tr = tracking_metrics(scenario, [m for t, m in msgs if t == "plant/truth"], T0, T0 + 6 * S, reference)
    assert not tr.diverged


# ------------------------------------------------------------------------------ helpers of the orchestrator
def test_scenario_toml_round_trip(tmp_path):
    from harness.orchestrator import write_scenario

    sc = Scenario(rig="rt", h_s=0.005, duration_s=3.0).with_overrides(
        {"controller.k1": [[30.0, 0.0], [0.0, 30.0]], "name": 'quote"d', "controller.estimator.window_s": 0.04})
    p = write_scenario(sc, tmp_path / "s.toml")
    assert p.read_text().count("[controller.estimator]") == 1


def test_extract_theory_reads_theory_report():
    from harness.orchestrator import extract_theory

    rep = {"gains": {}, "theorem1": {"h_max_s": 0.012, "certificate": {}}, "theorem2": {"h_max_s": 0.004}}
    t = extract_theory(rep)
    assert t["theorem1_h_max_s"] == 0.012 and t["theorem2_h_max_s"] == 0.004


def test_cli_and_orchestrator_agree_on_node_roles():
    from harness import cli_run, orchestrator

    assert cli_run.NODE_ROLES == orchestrator.NODE_ROLES
    assert cli_run.AVAILABLE_ROLES == orchestrator.AVAILABLE_ROLES
