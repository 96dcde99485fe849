"""harness.evaluate on synthetic message lists: percentiles, message accounting, timing, tracking, verdict."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from harness.wire import CommandApplied, ControllerTelemetry, Event, NodeStats, PlantTruth, TorqueCommand, WheelSensors
from harness.scenario import Scenario
from harness.evaluate.accounting import message_accounting as _accounting
from harness.evaluate.data import RunData
from harness.evaluate.facts import RunFacts
from harness.evaluate.source import Received
from harness.evaluate.stats import percentiles
from harness.evaluate.summary import run_tracking, summarize
from harness.evaluate.timing import LOOP_STAGES, LOOP_STAGES_PRECOMPUTED, loop_stages, timing_metrics
from harness.report.text import summary_table
from harness.wire.messages import CanFrameMessage, ProcessInfo
from harness.wire.plan import standard_plan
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


def stats(node: str, seq: int, final: bool = False, t_ns: int = T0, **kw) -> NodeStats:
    return NodeStats(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, node=node, final=final, **kw)


def trajectory(reference, *, dq=(0.0, 0.0), normal_offset_m: float = 0.0, dt_ms: int = 10, t_end_s: float = 6.0,
               latency_ms: float = 2.0, eff_delay_ms: float = 7.0):
    """Truth samples on (or offset from) the reference, and one applied command per sample."""
    msgs = []
    k = 0
    for i, t_ns in enumerate(range(T0, T0 + int(t_end_s * S) + 1, dt_ms * MS)):
        t = (t_ns - T0) / S
        x, y, phi = reference.pose(t)
        x -= normal_offset_m * math.sin(phi)
        y += normal_offset_m * math.cos(phi)
        q = reference.sample(t).q + np.asarray(dq)
        msgs.append(("plant/truth", truth(i, t_ns, q, (x, y, phi), held_seq=i, held_meas_ns=t_ns - int(eff_delay_ms * MS))))
        msgs.append(("plant/applied", applied(k, t_ns, t_ns - int(latency_ms * MS))))
        k += 1
    return msgs


def Collected(msgs, collector_rejected=None) -> RunData:
    """The messages as a run's evaluation sees them (received at their publication time)."""
    return RunData("unit", [Received(s, m, m.t_pub_ns) for s, m in msgs], collector_rejected)


PLAN = standard_plan("unit")


def message_accounting(data: RunData, rig: str, t_start_ns: int | None = None):
    return _accounting(data, standard_plan(rig), t_start_ns)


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
        ("events", Event(seq=i, t_sample_ns=T0, t_pub_ns=T0, node="orchestrator", kind="start")) for i in range(2)]
    acc = message_accounting(Collected(msgs), "unit")
    assert acc["events"].sent == 3 + 2 and acc["events"].lost == 3  # the plant's 3 were not collected


def test_lost_is_never_negative():
    plant = stats("plant", 0, final=True, sent={"sensors/wheels": 10})
    ctrl = stats("controller", 0, final=True, received={"sensors/wheels": 13}, rejected={"sensors/wheels": {"x": 1}})
    acc = message_accounting(Collected([("stats/plant", plant), ("stats/controller", ctrl)]), "unit")
    assert acc["sensors/wheels"].lost == 0


def test_missing_consumer_stats_make_the_counts_unknown():
    """Regression (issue 7): a consumer with no final NodeStats has no true end counts: unknown, not 0."""
    plant = stats("plant", 0, final=True, sent={"sensors/wheels": 10})
    acc = message_accounting(Collected([("stats/plant", plant)]), "unit")
    wh = acc["sensors/wheels"]
    assert (wh.sent, wh.received, wh.rejected, wh.lost) == (10, None, None, None)
    assert "controller" in wh.note


def test_a_killed_node_never_shows_received_above_sent():
    """Regression (issue 7): after the controller was killed, its last heartbeat undercounted what it
    sent (cmd sent < received) and invented lost sensors. Now its sent counts come from the sequence
    numbers the collector saw, and what it received is unknown."""
    first = T0 + 10 * MS
    cmds = [("cmd/wheel_torque", TorqueCommand(seq=i, t_sample_ns=first + i * 10 * MS, t_pub_ns=first + i * 10 * MS,
                                               tau_nm=[0.0, 0.0], meas_seq=i, meas_t_sample_ns=first))
            for i in range(50)]
    sensors = [("sensors/wheels", WheelSensors(seq=i, t_sample_ns=first + i * 5 * MS, t_pub_ns=first + i * 5 * MS,
                                               q_rad=[0, 0], ticks=[0, 0])) for i in range(120)]
    ctrl_hb = stats("controller", 3, t_ns=first + 200 * MS, sent={"cmd/wheel_torque": 20},
                    received={"sensors/wheels": 40})  # its last heartbeat before SIGKILL
    plant_final = stats("plant", 9, final=True, t_ns=first + 700 * MS, sent={"sensors/wheels": 120},
                        received={"cmd/wheel_torque": 50})
    acc = message_accounting(Collected([*cmds, *sensors, ("stats/controller", ctrl_hb),
                                        ("stats/plant", plant_final)]), "unit", t_start_ns=T0)
    cmd, wh = acc["cmd/wheel_torque"], acc["sensors/wheels"]
    assert (cmd.sent, cmd.received, cmd.lost) == (50, 50, 0)
    assert "died" in cmd.note
    assert (wh.sent, wh.received, wh.lost) == (120, None, None) and "controller" in wh.note


def test_a_dead_publisher_of_a_stream_the_collector_does_not_hold_has_unknown_sent():
    """Regression (CI, stop 13): the plant was killed; the collector held none of its messages on
    a stream the controller received (the clock echo), so "sent = 0 from the sequence numbers seen"
    was false (received 1 > sent 0). Sent, and so lost, are unknown there."""
    plant_hb = stats("plant", 2, t_ns=T0 + 100 * MS, sent={"sensors/wheels": 10})  # last heartbeat before SIGKILL
    ctrl_final = stats("controller", 9, final=True, t_ns=T0 + 700 * MS, received={"sensors/wheels": 1})
    acc = message_accounting(Collected([("stats/plant", plant_hb), ("stats/controller", ctrl_final)]), "unit",
                             t_start_ns=T0)
    wh = acc["sensors/wheels"]
    assert (wh.sent, wh.received, wh.lost) == (None, 1, None)
    assert "plant died" in wh.note and "unknown" in wh.note


def test_a_dead_publishers_sent_count_starts_at_the_consumers_baseline():
    """The window of a dead publisher's seq count is the consumer's: an echo the controller got
    between its last heartbeat before start and start is inside both (received 1, sent 1)."""
    def sensor(i: int, t_ns: int) -> tuple[str, WheelSensors]:
        return ("sensors/wheels", WheelSensors(seq=i, t_sample_ns=t_ns, t_pub_ns=t_ns, q_rad=[0, 0], ticks=[0, 0]))
    msgs = [sensor(i, T0 - (50 - 10 * i) * MS) for i in range(5)]  # seqs 0..4, all before start
    ctrl_base = stats("controller", 1, t_ns=T0 - 15 * MS, received={"sensors/wheels": 4},
                      last_seq={"cmd/wheel_torque": 0}, last_received_seq={"sensors/wheels": 3})
    ctrl_final = stats("controller", 9, final=True, t_ns=T0 + 700 * MS, received={"sensors/wheels": 5},
                       last_seq={"cmd/wheel_torque": 0}, last_received_seq={"sensors/wheels": 4})
    plant_hb = stats("plant", 2, t_ns=T0 - 40 * MS, sent={"sensors/wheels": 2})
    acc = message_accounting(Collected([*msgs, ("stats/plant", plant_hb), ("stats/controller", ctrl_base),
                                        ("stats/controller", ctrl_final)]), "unit", t_start_ns=T0)
    wh = acc["sensors/wheels"]
    assert (wh.sent, wh.received, wh.lost) == (1, 1, 0), wh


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


US = 1_000


def _loop_messages(i: int, t_ns: int, law: int, sample: int, cmd_pub: int) -> list:
    """One measured loop with every stage time: the measurement sensed at t_ns, published, received,
    woken and decoded 10 µs apart (decoded at t_ns + 40 µs); the law's 20 µs from ``law``; the
    sampling instant ``sample``; the command built at ``cmd_pub``, then 10 µs per stage to the plant."""
    meas = WheelSensors(seq=i, t_sample_ns=t_ns, t_pub_ns=t_ns + 10 * US, q_rad=[0.0, 0.0], ticks=[0, 0])
    cmd = TorqueCommand(seq=100 + i, t_sample_ns=sample, t_pub_ns=cmd_pub, tau_nm=[0.0, 0.0], meas_seq=i,
                        meas_t_sample_ns=t_ns)
    tel = ControllerTelemetry(seq=i, t_sample_ns=sample, t_pub_ns=cmd_pub + 40 * US, meas_seq=i, q_ref_rad=[0, 0],
                              compute_time_ns=20 * US, deadline_misses=0, cmd_seq=100 + i,
                              meas_t_recv_ns=t_ns + 20 * US, meas_t_wake_ns=t_ns + 30 * US,
                              meas_t_decoded_ns=t_ns + 40 * US, law_t_start_ns=law, cmd_t_pub_ns=cmd_pub,
                              cmd_t_encoded_ns=cmd_pub + 10 * US, cmd_t_put_ns=cmd_pub + 20 * US)
    app = CommandApplied(seq=i, t_sample_ns=cmd_pub + 40 * US, t_pub_ns=cmd_pub + 60 * US, cmd_seq=100 + i, meas_seq=i,
                         meas_t_sample_ns=t_ns, cmd_t_pub_ns=cmd_pub, cmd_t_recv_ns=cmd_pub + 30 * US,
                         t_integrated_ns=cmd_pub + 50 * US)
    return [("sensors/wheels", meas), ("cmd/wheel_torque", cmd), ("controller/telemetry", tel), ("plant/applied", app)]


def _one_loop(i: int, t_ns: int, sampling_wait_us: int) -> list:
    """One measured loop with every stage time, 10 µs per stage plus the given wait before sampling."""
    decoded = t_ns + 40 * US
    sample = decoded + sampling_wait_us * US if sampling_wait_us >= 0 else t_ns + 30 * US  # on_sensor: at the wake-up
    law = max(sample, decoded) + 10 * US
    return _loop_messages(i, t_ns, law, sample, law + 30 * US)


@pytest.mark.parametrize("wait_us", [500, -1])  # timer mode (a wait for the sampling instant), on_sensor (none)
def test_loop_stages_name_every_part_of_the_loop(wait_us: int) -> None:
    msgs = [m for i in range(20) for m in _one_loop(i, T0 + i * 10 * MS, wait_us)]
    stages = loop_stages(Collected(msgs), T0, T0 + S)
    assert list(stages) == [name for name, _, _ in LOOP_STAGES]
    want = {name: 10e-6 for name in stages}
    want["law"] = 20e-6
    want["sample_wait"] = wait_us * 1e-6 if wait_us >= 0 else 0.0
    for name, p in stages.items():
        assert p.n == 20 and p.p50 == pytest.approx(want[name], abs=1e-12), name
    tm = timing_metrics(Collected(msgs), T0, T0 + S)  # the stages add up to the loop
    assert sum(p.p50 for p in stages.values()) - stages["plant_integrate"].p50 - stages["plant_apply"].p50 == \
        pytest.approx(tm["loop_latency_s"].p50)


def _precomputed_loop(i: int, t_ns: int, wait_us: int) -> list:
    """One loop whose law ran as the measurement arrived (timer mode's precompute): decoded, 10 µs to
    the law, its 20 µs, ``wait_us`` until the sampling instant, then 10 µs per stage."""
    law = t_ns + 50 * US
    sample = law + 20 * US + wait_us * US
    return _loop_messages(i, t_ns, law, sample, sample + 10 * US)


def test_loop_stages_of_a_precomputed_sample_put_the_law_before_the_wait() -> None:
    msgs = [m for i in range(20) for m in _precomputed_loop(i, T0 + i * 10 * MS, 700)]
    stages = loop_stages(Collected(msgs), T0, T0 + S)
    assert list(stages) == [name for name, _, _ in LOOP_STAGES]  # the same stages, every one measured
    assert [n for n, _, _ in LOOP_STAGES_PRECOMPUTED] == [  # in the order they happen
        "sensor_publish", "sensor_transport", "controller_wakeup", "sensor_decode", "law_prepare", "law", "sample_wait",
        "command_build", "command_encode", "command_put", "command_transport", "plant_wakeup", "plant_integrate",
        "plant_apply"]
    want = {name: 10e-6 for name in stages}
    want["law"] = 20e-6
    want["sample_wait"] = 700e-6
    for name, p in stages.items():
        assert p.n == 20 and p.p50 == pytest.approx(want[name], abs=1e-12), name
    tm = timing_metrics(Collected(msgs), T0, T0 + S)
    assert sum(p.p50 for p in stages.values()) - stages["plant_integrate"].p50 - stages["plant_apply"].p50 == \
        pytest.approx(tm["loop_latency_s"].p50)
    path = sum(stages[n].p50 for n in ("command_build", "command_encode", "command_put", "command_transport",
                                         "plant_wakeup"))
    assert path == pytest.approx(tm["command_path_s"].p50)  # the law is not on the command path


def test_loop_stages_skip_what_was_not_stamped() -> None:
    msgs = [("plant/applied", applied(i, T0 + i * 10 * MS, T0 + i * 10 * MS - MS)) for i in range(5)]
    assert loop_stages(Collected(msgs), T0, T0 + S) == {}


# ------------------------------------------------------------------------------ tracking / verdict
def test_perfect_tracking_passes(scenario, reference):
    msgs = trajectory(reference)
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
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
    assert "CAN bus" not in summary_table(s)
    from harness.evaluate.can import CanSummary
    can = CanSummary(interface="udp_multicast", channel="239.74.163.2", bus="udp_multicast:239.74.163.2:43816",
                     frames_tx=601, frames_rx=2476, malformed=3, watchdog_trips=0, estops=1)
    text = summary_table(s.model_copy(update={"can": can}))
    assert "CAN bus" in text and "udp_multicast:239.74.163.2:43816" in text
    assert [ln.split()[-1] for ln in text.splitlines() if ln.startswith(("frames sent", "malformed", "e-stops"))] \
        == ["601", "3", "1"]


def test_rms_error_is_euclidean_norm_over_axes_after_transient(scenario, reference):
    msgs = trajectory(reference, dq=(0.03, 0.04))
    # a huge error inside the transient window must not count in the RMS
    msgs.append(("plant/truth", truth(10_000, T0 + 1 * S, reference.sample(1.0).q + 5.0)))
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert s.rms_tracking_error_rad == pytest.approx(0.05, rel=1e-9)
    # 0.05 rad is above the RMS bound (issue 8: verdict.max_rms_error_rad = 0.03 rad)
    assert s.verdict == "fail" and any("verdict.max_rms_error_rad = 0.03 rad" in r for r in s.reasons), s.reasons
    loose = scenario.with_overrides({"verdict.max_rms_error_rad": 0.1})
    assert summarize(Collected(msgs), scenario=loose, plan=PLAN, facts=facts(), reference=reference).verdict == "pass"


def test_divergence_fails_naming_value_and_limit(scenario, reference):
    msgs = trajectory(reference, dq=(25.0, 0.0))
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert s.verdict == "fail" and s.diverged
    assert any("diverged" in r and "25" in r and "20 rad" in r for r in s.reasons), s.reasons


def test_cross_track_beyond_limit_fails(scenario, reference):
    msgs = trajectory(reference, normal_offset_m=0.2)
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert s.max_cross_track_m is not None and s.max_cross_track_m > scenario.verdict.max_cross_track_m
    assert s.verdict == "fail"
    assert any("cross-track" in r and "verdict.max_cross_track_m = 0.05 m" in r for r in s.reasons), s.reasons


def test_no_commands_applied_fails(scenario, reference):
    msgs = [m for m in trajectory(reference) if m[0] != "plant/applied"]
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert s.verdict == "fail" and any("no commands" in r for r in s.reasons)


def test_supervision_failures_and_interrupt_are_reasons(scenario, reference):
    msgs = trajectory(reference)
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(failures=["node plant (pid 10) died: killed by SIGKILL"],
                                                  interrupted=True, interrupt_signal="SIGINT"), reference=reference)
    assert s.verdict == "fail"
    assert s.reasons[0].startswith("node plant")
    assert "interrupted by SIGINT" in s.reasons


def test_never_started_run_fails_without_metrics(scenario):
    f = facts(t_start_ns=None, t_stop_ns=None, failures=["node controller not ready within ..."])
    s = summarize(Collected([]), scenario=scenario, plan=PLAN, facts=f)
    assert s.verdict == "fail" and s.rms_tracking_error_rad is None and s.duration_s is None
    assert s.commands_applied == 0


def t0_event(node: str, t0_ns: int, kind: str = "t0", seq: int = 1) -> Event:
    return Event(seq=seq, t_sample_ns=t0_ns, t_pub_ns=t0_ns, node=node, kind=kind, t0_ns=t0_ns)


def test_reference_time_uses_the_controllers_reported_t0(scenario, reference):
    from harness.evaluate.origin import time_origin

    late = 3 * MS  # the controller took t0 3 ms after the orchestrator's start event
    msgs = [(t, m.model_copy(update={"t_sample_ns": m.t_sample_ns + late})) for t, m in trajectory(reference)]
    biased = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert biased.rms_tracking_error_rad > 1e-3
    # exactly the controller's contract: Event(node="controller", kind="t0", t0_ns=N)
    exact = summarize(Collected([("events", t0_event("controller", T0 + late)), *msgs]), scenario=scenario, plan=PLAN, facts=facts(),
                      reference=reference)
    assert exact.rms_tracking_error_rad == pytest.approx(0.0, abs=1e-9)
    assert exact.t0_ns == T0 + late and exact.t0_source == "reported by the controller"
    # not the origin of the reference the controller tracks: ignored
    for ev in (t0_event("plant", T0 + late), t0_event("controller", T0 + late, kind="ready"),
               Event(seq=1, t_sample_ns=T0, t_pub_ns=T0, node="controller", kind="t0", detail="no t0_ns field")):
        t0, source = time_origin(Collected([("events", ev)]), reference, T0)
        assert (t0, source) == (T0, "orchestrator start event"), ev


def test_live_progress_line_uses_the_controllers_t0(scenario, reference):
    from harness.run.progress import LiveMetrics

    late = 3 * MS
    live = LiveMetrics(scenario)
    live.t0_ns = T0  # what the orchestrator sets at `start`
    live.feed(Collected([("events", t0_event("plant", T0 + 50 * MS))]).items)  # a plant event is not the reference's origin
    assert live.t0_ns == T0
    live.feed(Collected([("events", t0_event("controller", T0 + late))]).items)
    assert live.t0_ns == T0 + late
    t = 4.0
    q = reference.sample(t).q
    live.feed(Collected([("plant/truth", truth(0, T0 + late + int(t * S), q))]).items)
    assert "‖e1‖=0.0000 rad" in live.line(t, 6.0, 0, "run")


def test_controller_t0_recovered_from_its_telemetry(scenario, reference):
    from harness.wire import WheelSensors
    from harness.evaluate.origin import controller_t0_ns, time_origin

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
    tr = run_tracking(scenario, Collected(msgs), T0, T0 + 6 * S, reference)
    assert not tr.diverged


# ------------------------------------------------------------------------------ helpers of the orchestrator
def test_scenario_toml_round_trip(tmp_path):
    from harness.scenario import write_scenario

    sc = Scenario(rig="rt", h_s=0.005, duration_s=3.0).with_overrides(
        {"controller.k1": [[30.0, 0.0], [0.0, 30.0]], "name": 'quote"d', "controller.estimator.window_s": 0.04})
    p = write_scenario(sc, tmp_path / "s.toml")
    assert p.read_text().count("[controller.estimator]") == 1


def test_extract_theory_reads_theory_report():
    from harness.theory import extract_theory

    rep = {"gains": {}, "theorem1": {"h_max_s": 0.012, "certificate": {}}, "theorem2": {"h_max_s": 0.004}}
    t = extract_theory(rep)
    assert t["theorem1_h_max_s"] == 0.012 and t["theorem2_h_max_s"] == 0.004


def test_roles_have_one_list():
    from harness.nodes.registry import NODE_CLASSES, available_roles
    from harness.wire.enums import Role

    assert set(NODE_CLASSES) == set(Role) - {Role.ORCHESTRATOR}
    assert available_roles() == [Role.PLANT, Role.CONTROLLER, Role.BRIDGE, Role.LINK, Role.RECORDER]


def test_watchdog_trip_in_the_window_fails_naming_the_count(reference):
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = trajectory(reference)
    wd = [Event(seq=i, t_sample_ns=T0 + (2 + i) * S, t_pub_ns=T0 + (2 + i) * S, node="plant", kind="watchdog")
          for i in range(2)]
    late = Event(seq=5, t_sample_ns=T0 + 7 * S, t_pub_ns=T0 + 7 * S, node="plant", kind="watchdog")  # after stop
    msgs += [("events", e) for e in (*wd, late)]
    s = summarize(Collected(msgs), scenario=sc, plan=PLAN, facts=facts(), reference=reference)
    assert s.watchdog_trips == 2 and s.verdict == "fail"
    assert any("watchdog tripped 2 time(s)" in r and "0.1 s" in r for r in s.reasons), s.reasons
    off = sc.with_overrides({"verdict.fail_on_watchdog_trip": False}) if hasattr(sc, "with_overrides") else \
        Scenario(duration_s=6.0, rig="unit", verdict={"fail_on_watchdog_trip": False})
    s2 = summarize(Collected(msgs), scenario=off, plan=PLAN, facts=facts(), reference=reference)
    assert s2.watchdog_trips == 2 and s2.verdict == "pass", s2.reasons


def test_an_estop_the_robot_latched_in_the_window_fails_naming_when_and_what(scenario, reference):
    """The emulator's robot latching an e-stop mid-run (here an Estop frame with a bad CRC) is named in
    the verdict; one latched after the stop (the bridge's at shutdown) and the bridge's own report are not."""
    msgs = trajectory(reference)
    latched = Event(seq=0, t_sample_ns=T0 + 2 * S + 500 * MS, t_pub_ns=T0 + 2 * S + 500 * MS, node="plant",
                    kind="estop", detail="robot e-stop latched: Estop frame with a bad CRC")
    after = Event(seq=1, t_sample_ns=T0 + 7 * S, t_pub_ns=T0 + 7 * S, node="plant", kind="estop",
                  detail="robot e-stop latched: e-stop STOP")
    bridge = Event(seq=0, t_sample_ns=T0 + S, t_pub_ns=T0 + S, node="bridge", kind="estop",
                   detail="robot e-stop latched before the run: CLEAR sent")
    s = summarize(Collected(msgs + [("events", after), ("events", bridge)]), scenario=scenario, plan=PLAN,
                  facts=facts(), reference=reference)
    assert s.verdict == "pass" and s.safe_stop.first_estop_s is None, s.reasons
    s = summarize(Collected(msgs + [("events", latched), ("events", after)]), scenario=scenario, plan=PLAN,
                  facts=facts(), reference=reference)
    assert s.verdict == "fail" and s.safe_stop.first_estop_s == pytest.approx(2.5)
    assert ("the robot's e-stop latched at t = 2.500 s after start (zero torque, commands refused until a valid "
            "CLEAR): robot e-stop latched: Estop frame with a bad CRC") in s.reasons, s.reasons


def test_watchdog_counter_counts_only_trips_inside_the_window(scenario, reference):
    from harness.evaluate.verdict import watchdog_trips_in_window

    msgs = trajectory(reference)
    msgs += [("stats/plant", stats("plant", 1, t_ns=T0 - 100 * MS, counters={"watchdog_trips": 1})),  # before start
             ("stats/plant", stats("plant", 2, t_ns=T0 + 3 * S, counters={"watchdog_trips": 3})),
             ("stats/plant", stats("plant", 3, t_ns=T0 + 6 * S + 50 * MS, final=True, counters={"watchdog_trips": 9}))]
    assert watchdog_trips_in_window(Collected(msgs), T0, T0 + 6 * S) == 2  # 3 − 1; the final one is after stop
    s = summarize(Collected(msgs), scenario=scenario, plan=PLAN, facts=facts(), reference=reference)
    assert s.watchdog_trips == 2 and any("watchdog tripped 2 time(s)" in r for r in s.reasons), s.reasons
    # rising edges of PlantTruth.watchdog_tripped count too
    edges = [("plant/truth", truth(i, T0 + i * 10 * MS, [0.0, 0.0]).model_copy(update={"watchdog_tripped": i in (3, 4, 8)}))
             for i in range(10)]
    assert watchdog_trips_in_window(Collected(edges), T0, T0 + 6 * S) == 2
    assert watchdog_trips_in_window(Collected(edges), None, None) == 0  # never started


def test_effective_delay_beyond_limit_fails_naming_value_and_limit(reference):
    sc = Scenario(duration_s=6.0, rig="unit")
    msgs = trajectory(reference, eff_delay_ms=150.0)
    s = summarize(Collected(msgs), scenario=sc, plan=PLAN, facts=facts(), reference=reference)
    assert s.effective_delay_s is not None and s.effective_delay_s.max == pytest.approx(0.15)
    assert s.verdict == "fail"
    assert any("max effective delay 150 ms" in r and "verdict.max_effective_delay_s = 0.1 s" in r
               for r in s.reasons), s.reasons
    # default limit max(0.1 s, 10·h): h = 20 ms -> 0.2 s, so 150 ms passes
    s_h = summarize(Collected(msgs), scenario=Scenario(duration_s=6.0, rig="unit", h_s=0.02), plan=PLAN, facts=facts(), reference=reference)
    assert not any("effective delay" in r for r in s_h.reasons), s_h.reasons
    # an explicit limit
    strict = Scenario(duration_s=6.0, rig="unit", verdict={"max_effective_delay_s": 0.005})
    s_strict = summarize(Collected(trajectory(reference)), scenario=strict, plan=PLAN, facts=facts(), reference=reference)
    # the exact delay from the applied commands (2 ms latency + a 10 ms hold) is above the truth samples' 7 ms
    assert any("max effective delay 12 ms > verdict.max_effective_delay_s = 0.005 s" in r for r in s_strict.reasons)
    assert Scenario(h_s=0.001).resolved().verdict.max_effective_delay_s == 0.1
    assert Scenario(h_s=0.05).resolved().verdict.max_effective_delay_s == 0.5


def test_verdict_section_rejects_a_non_positive_delay_limit():
    with pytest.raises(Exception, match="max_effective_delay_s"):
        Scenario(verdict={"max_effective_delay_s": 0.0})


# ------------------------------------------------------------------------------ accounting over the run window
def test_message_accounting_counts_only_the_run_window():
    """The plant publishes sensors (and truth) every 5 ms from 1 s before `start` on; the controller
    lost 10 sensors before start (start-up routing) and 3 inside the window. Heartbeats are not
    synchronised: the plant's baseline is 150 ms before start, the controller's 20 ms."""
    first = T0 - 1 * S
    t_of = [first + i * 5 * MS for i in range(800)]  # seq i published at t_of[i]; up to T0 + 3 s
    tp, tc = T0 - 150 * MS, T0 - 20 * MS
    n_by = lambda t: sum(1 for x in t_of if x <= t)  # messages published by t
    assert (n_by(tp), n_by(tc), n_by(T0)) == (171, 197, 201)
    msgs = []
    for i, t in enumerate(t_of):
        msgs.append(("sensors/wheels", WheelSensors(seq=i, t_sample_ns=t, t_pub_ns=t, q_rad=[0, 0], ticks=[0, 0])))
        if i not in (400, 401):  # two truths never reached the collector
            msgs.append(("plant/truth", truth(i, t, [0.0, 0.0])))
    pre_lost, win_lost, pre_rej, win_rej = 10, 3, 1, 2
    msgs += [
        ("stats/plant", stats("plant", 0, t_ns=T0 - 350 * MS, sent={"sensors/wheels": 131, "plant/truth": 131})),
        ("stats/plant", stats("plant", 1, t_ns=tp, sent={"sensors/wheels": 171, "plant/truth": 171})),
        ("stats/plant", stats("plant", 2, t_ns=T0 + 50 * MS, sent={"sensors/wheels": 211, "plant/truth": 211})),
        ("stats/plant", stats("plant", 9, t_ns=T0 + 3 * S + 10 * MS, final=True,
                              sent={"sensors/wheels": 800, "plant/truth": 800})),
        ("stats/controller", stats("controller", 0, t_ns=tc, received={"sensors/wheels": 197 - pre_lost},
                                   rejected={"sensors/wheels": {"schema": pre_rej}})),
        ("stats/controller", stats("controller", 5, t_ns=T0 + 3 * S + 5 * MS, final=True,
                                   received={"sensors/wheels": 800 - pre_lost - win_lost},
                                   rejected={"sensors/wheels": {"schema": pre_rej + win_rej}})),
        ("events", Event(seq=0, t_sample_ns=T0 - 2 * S, t_pub_ns=T0 - 2 * S, node="plant", kind="ready")),
        ("events", Event(seq=0, t_sample_ns=T0, t_pub_ns=T0, node="orchestrator", kind="start")),
        ("events", Event(seq=1, t_sample_ns=T0 + 3 * S, t_pub_ns=T0 + 3 * S, node="plant", kind="stopping")),
    ]
    col = Collected(msgs)
    acc = message_accounting(col, "unit", t_start_ns=T0)
    wh = acc["sensors/wheels"]  # counted from the controller's baseline instant tc: 800 − 197 = 603 sent
    assert (wh.sent, wh.received, wh.rejected, wh.lost) == (603, 603 - win_lost - win_rej, win_rej, win_lost)
    tr = acc["plant/truth"]  # collector: sent after the plant's baseline tp = 800 − 171, 2 missing
    assert (tr.sent, tr.received, tr.rejected, tr.lost) == (629, 627, 0, 2)
    ev = acc["events"]  # the pre-start `ready` is outside; start and stopping inside
    assert (ev.sent, ev.received, ev.lost) == (2, 2, 0)
    # the old, whole-run accounting blames the pre-start losses on the run
    whole = message_accounting(col, "unit")["sensors/wheels"]
    assert whole.lost == pre_lost + win_lost and whole.sent == 800
    # summarize uses the window
    s = summarize(col, scenario=Scenario(duration_s=3.0, rig="unit"), plan=PLAN, facts=facts(t_stop_ns=T0 + 3 * S))
    assert s.messages["sensors/wheels"].lost == win_lost


def test_final_c_hat_is_the_last_telemetry_value() -> None:
    from harness.evaluate.timing import final_c_hat
    from harness.wire import ControllerTelemetry

    def tel(seq: int, c: float | None) -> ControllerTelemetry:
        z = [0.0, 0.0]
        return ControllerTelemetry(seq=seq, t_sample_ns=seq, t_pub_ns=seq, meas_seq=seq, q_ref_rad=z, e_rad=z,
                                   edot_hat_rad_s=z, qdot_hat_rad_s=z, qddot_hat_rad_s2=z, tau_nm=z, c_hat=c,
                                   compute_time_ns=0, deadline_misses=0)

    msgs = [("controller/telemetry", tel(0, 0.01)), ("controller/telemetry", tel(2, 0.5)), ("controller/telemetry", tel(1, 0.2))]
    assert final_c_hat(Collected(msgs)) == 0.5
    assert final_c_hat(Collected([])) is None


def _command(seq: int, t_ns: int, meas_seq: int) -> TorqueCommand:
    return TorqueCommand(seq=seq, t_sample_ns=t_ns, t_pub_ns=t_ns, tau_nm=[0.0, 0.0], meas_seq=meas_seq,
                         meas_t_sample_ns=t_ns - MS)


def test_each_command_sampled_in_the_window_is_matched_to_its_application() -> None:
    from harness.evaluate.timing import commands_fate

    stop = T0 + S
    msgs = [("cmd/wheel_torque", _command(i, T0 + i * 10 * MS, 100 + i)) for i in range(101)]  # the last at stop
    msgs.append(("cmd/wheel_torque", _command(101, stop + 3 * MS, 201)))  # after the window: not in the population
    for i in range(101):
        if i in (7, 50):
            continue  # never applied
        t_app = T0 + i * 10 * MS + 2 * MS  # the last one is applied 2 ms after the window closed
        msgs.append(("plant/applied", CommandApplied(seq=i, t_sample_ns=t_app, t_pub_ns=t_app, cmd_seq=i,
                                                     meas_seq=100 + i, meas_t_sample_ns=t_app - 3 * MS,
                                                     cmd_t_pub_ns=t_app - 2 * MS)))
    data = Collected(msgs)
    assert commands_fate(data, T0, stop, over_can=False) == (101, 2)
    # over CAN the robot's cmd_seq is a frame index: matched by the measurement answered
    can = Collected([(s, m.model_copy(update={"cmd_seq": m.cmd_seq + 1000}) if isinstance(m, CommandApplied) else m)
                     for s, m in msgs])
    assert commands_fate(can, T0, stop, over_can=True) == (101, 2)
    assert commands_fate(can, T0, stop, over_can=False) == (101, 101)  # frame indices match no seq
    assert commands_fate(data, None, stop, over_can=False) is None
    assert commands_fate(Collected([]), T0, stop, over_can=False) is None


def _frame(index: int, cmd_seq: int | None, t: int) -> CanFrameMessage:
    """A TorqueCmd frame the bridge sent: its index and the command it carried (None: zero torque)."""
    return CanFrameMessage(seq=index, t_sample_ns=t, t_pub_ns=t, node="bridge", direction="tx", arbitration_id=0x110,
                           dlc=8, data="00" * 8, outcome="sent", frame_index=index, cmd_seq=cmd_seq)


def _applied_frame(k: int, frame_index: int, meas_seq: int, t: int) -> CommandApplied:
    """The robot's application of TorqueCmd frame ``frame_index`` (over CAN cmd_seq is the frame index)."""
    return CommandApplied(seq=k, t_sample_ns=t, t_pub_ns=t, cmd_seq=frame_index, meas_seq=meas_seq,
                          meas_t_sample_ns=t - 3 * MS, cmd_t_pub_ns=t - MS)


def test_over_can_the_bridges_frames_say_which_command_each_application_carried() -> None:
    """Commands 1 and 2 answer the same (held) measurement; only command 1 went out (frame 1), the
    re-send 2 did not. With the bridge's can/frames map command 2 counts as not applied and frame
    1's command path is command 1's; with no map (an old recording) both count as applied by the
    measurement they answer, and the path is taken from the latest of them; a frame the map does not
    know falls back to the measurement for that application alone."""
    from harness.evaluate.data import RunData
    from harness.evaluate.source import Received
    from harness.evaluate.timing import commands_fate
    cmds = [_command(0, T0, 10), _command(1, T0 + 10 * MS, 11), _command(2, T0 + 20 * MS, 11), _command(3, T0 + 30 * MS, 12)]
    items = [("cmd/wheel_torque", c) for c in cmds] + [
        ("can/frames", _frame(0, 0, T0 + MS)), ("can/frames", _frame(1, 1, T0 + 11 * MS)), ("can/frames", _frame(2, 3, T0 + 31 * MS)),
        ("plant/applied", _applied_frame(0, 0, 10, T0 + 2 * MS)), ("plant/applied", _applied_frame(1, 1, 11, T0 + 22 * MS)),
        ("plant/applied", _applied_frame(2, 2, 12, T0 + 32 * MS))]
    received = [Received(s, m, i) for i, (s, m) in enumerate(items)]
    stop = T0 + S
    live = RunData("r", received)
    assert live.frame_commands == {0: 0, 1: 1, 2: 3}
    assert commands_fate(live, T0, stop, over_can=True) == (4, 1)  # command 2 never left the bridge
    no_frames = RunData("r", [r for r in received if r.stream != "can/frames"])
    assert no_frames.frame_commands == {} and commands_fate(no_frames, T0, stop, over_can=True) == (4, 0)
    partial = RunData("r", [r for r in received if r.stream != "can/frames"], frame_commands={0: 0, 2: 3})
    assert commands_fate(partial, T0, stop, over_can=True) == (4, 0)  # frame 1 unknown: measurement 11 answered
    from harness.evaluate.can import can_command_path

    path = can_command_path(live, None, None)
    assert path is not None and path.n == 3 and path.max == pytest.approx(12e-3)  # frame 1: command 1, 12 ms before
    guessed = can_command_path(no_frames, None, None)
    assert guessed is not None and guessed.max == pytest.approx(2e-3)  # the latest answer to measurement 11
    # the robot's index 16 frames off (16 lost in a row: a 4-bit counter): the map names commands that
    # answer other measurements, so each application falls back to its measurement
    shifted = RunData("r", [r for r in received if r.stream != "can/frames"], frame_commands={16: 0, 17: 1, 18: 3})
    moved = [("plant/applied", _applied_frame(k, k + 16, meas, t)) for k, meas, t in ((0, 11, T0 + 22 * MS), (1, 12, T0 + 32 * MS))]
    off = RunData("r", [r for r in received if r.stream == "cmd/wheel_torque"] + [Received(s_, m, 100 + i) for i, (s_, m)
                                                                                  in enumerate(moved)],
                  frame_commands=shifted.frame_commands)
    assert commands_fate(off, T0, stop, over_can=True) == (4, 1)  # command 0 (measurement 10): no application


def test_over_can_a_zero_torque_frame_of_the_bridge_applies_no_command() -> None:
    """After an e-stop the bridge drops the controller's command for the last sample and sends its own
    zero-torque frame answering that sample: the robot's application of it applies no command."""
    from harness.evaluate.can import can_command_path
    from harness.evaluate.data import RunData
    from harness.evaluate.source import Received
    from harness.evaluate.timing import commands_fate
    items = [("cmd/wheel_torque", _command(0, T0, 10)), ("cmd/wheel_torque", _command(1, T0 + 10 * MS, 11)),
             ("can/frames", _frame(0, 0, T0 + MS)), ("can/frames", _frame(1, None, T0 + 9 * MS)),
             ("plant/applied", _applied_frame(0, 0, 10, T0 + 2 * MS)), ("plant/applied", _applied_frame(1, 1, 11, T0 + 9 * MS))]
    d = RunData("r", [Received(s, m, i) for i, (s, m) in enumerate(items)])
    assert d.frame_commands == {0: 0, 1: None}
    assert commands_fate(d, T0, T0 + S, over_can=True) == (2, 1)
    path = can_command_path(d, None, None)
    assert path is not None and path.n == 1  # the zero-torque frame answers no command


def test_a_run_that_ends_within_the_transient_warns_that_tracking_was_not_judged() -> None:
    from harness.run.lockstep import run_lockstep
    from harness.scenario import Scenario

    short = run_lockstep(Scenario(duration_s=1.0)).summary  # sim.transient_s = 2 s by default
    assert short.rms_tracking_error_rad is None
    assert any(w.startswith("tracking not judged: the run window (1 s) ended before t = sim.transient_s = 2 s")
               for w in short.warnings), short.warnings
    from harness.report.text import summary_table

    assert "tracking not judged" in summary_table(short)
    for n in range(40, 80):  # run ids of every length that wraps the header near its units
        head = summary_table(short.model_copy(update={"run_id": "r" * n})).split("topology:")[0]
        assert re.search(r"h=0\.01 s\s+duration=[0-9.]+ s", head), head  # a value keeps its unit on its line
    judged = run_lockstep(Scenario(duration_s=1.0, sim={"transient_s": 0.5})).summary
    assert judged.rms_tracking_error_rad is not None
    assert not any(w.startswith("tracking not judged") for w in judged.warnings)
