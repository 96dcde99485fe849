"""`tarc-hil bench transport` end to end (behaviour only: rows and keys, never speed)."""

from __future__ import annotations

import os

import pytest

pytestmark = pytest.mark.process


def test_bench_transport_measures_every_row() -> None:
    from harness.bench.transport import bench_transport

    res = bench_transport(samples=1000, loop_duration_s=1.5)
    rows = {r["name"]: r for r in res["rows"]}
    # what each loop row's run did, for the message of any check of it below
    runs = "; ".join(f"{n}: {r.get('verdict')} n={r.get('n')} applied={r.get('commands_applied')} "
                     f"reasons={r.get('reasons', [])[:2]}" for n, r in rows.items() if n.startswith("loop_"))
    assert {"zenoh_rtt", "udp_rtt", "loop_latency_100hz", "loop_latency_100hz_can", "loop_latency_1khz"} <= set(rows)
    for name in ("zenoh_rtt", "zenoh_rtt_inline", "udp_rtt"):
        assert rows[name]["n"] + rows[name]["lost"] == 1000 and 0 < rows[name]["p50_us"] <= rows[name]["p99_us"]
    for name in ("loop_latency_100hz", "loop_latency_100hz_queue", "loop_latency_100hz_can", "loop_latency_1khz",
                 "loop_latency_1khz_recorder_can", "loop_latency_100hz_on_sensor"):
        assert rows[name]["n"] > 0 and rows[name]["commands_applied"] > 0, (name, runs)
    assert rows["loop_latency_100hz"]["delivery"] == "inline" and rows["loop_latency_100hz_queue"]["delivery"] == "queue"
    assert rows["loop_latency_100hz"]["bus"] is None and rows["loop_latency_100hz_can"]["bus"]
    # the loop stage by stage (issue 12), in loop order; over CAN the frames carry no stage times
    from harness.evaluate.timing import LOOP_STAGES

    for name in ("loop_latency_100hz", "loop_latency_100hz_queue", "loop_latency_1khz"):
        stages = rows[name]["stages_us"]
        assert list(stages) == [s for s, _, _ in LOOP_STAGES], stages
        assert all(v["n"] > 0 and v["p50"] <= v["p99"] for v in stages.values())
    assert rows["loop_latency_100hz_can"]["stages_us"] == {}
    assert res["zenoh_over_udp_p50"] > 0
    # the controller sampling on each arriving measurement (transport.sampling = "on_sensor")
    assert rows["loop_latency_100hz_on_sensor"]["sampling"] == "on_sensor"
    assert rows["loop_latency_100hz_on_sensor"].get("measurement_age_p50_us", 0) > 0, runs
    # on_sensor runs the law on the arriving measurement: nothing runs ahead (timer mode's run ahead depends on
    # when the measurements arrive here: tests/process/test_run_ahead.py gives it the time)
    assert rows["loop_latency_100hz_on_sensor"]["precomputed"] == 0
    # issue 12's targets judged on this run's figures (met or not: behaviour, not speed)
    targets = {t["name"]: t for t in res["targets"]}
    assert rows["loop_latency_1khz_recorder_can"]["recorder"] and rows["loop_latency_1khz_recorder_can"]["bus"]
    # where the CPU went in each loop run: the machine's busy share and each node's use (in CPUs); a
    # node whose NodeStats did not get through a saturated run (dropped under congestion) is left out
    khz = rows["loop_latency_1khz_recorder_can"]
    assert 0.0 < khz["cpu_busy_fraction"] <= 1.0
    assert set(khz["cpu_use"]) <= {"plant", "bridge", "controller", "recorder"}
    assert set(rows["loop_latency_100hz"]["cpu_use"]) == {"plant", "controller"}
    assert all(0.0 < v <= 1.05 * (os.cpu_count() or 1) for v in rows["loop_latency_100hz"]["cpu_use"].values())
    assert len(targets) == 11 and all(isinstance(t["met"], bool) for t in targets.values()), targets
    assert targets["100 Hz command path p50"]["limit"] == pytest.approx(1.5 * rows["zenoh_rtt"]["p50_us"])
    assert targets["100 Hz command path p50 (inline round trip)"]["limit"] == pytest.approx(
        1.5 * rows["zenoh_rtt_inline"]["p50_us"])
    # transport.cpu_latency_us = 0 where the limit can be held (root, a PM QoS device): the nodes report
    # holding it, and the comparison line sets the rows beside the default ones
    from harness.transport.realtime import CpuLatencyRequest

    with CpuLatencyRequest(0) as probe:
        can_hold = probe.held
    extra = {"zenoh_rtt_cpu_latency0", "loop_latency_100hz_cpu_latency0", "loop_latency_100hz_on_sensor_cpu_latency0"}
    if can_hold:
        assert extra <= set(rows)
        assert rows["loop_latency_100hz_cpu_latency0"]["cpu_latency_us"] == 0
        assert rows["loop_latency_100hz_on_sensor_cpu_latency0"]["cpu_latency_us"] == 0
        assert rows["loop_latency_100hz"]["cpu_latency_us"] is None  # the default holds nothing
        assert res["cpu_latency"] is not None and res["cpu_latency"]["held"]
        assert "(held by the loop nodes;" in res["cpu_latency"]["text"]
    else:
        assert not extra & set(rows) and res["cpu_latency"] is None
